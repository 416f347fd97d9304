"""The reference sampler gives RollingSampler's frames from the same noise (cold and primed
starts, s = 1 and 2, with and without labels and guidance, with the advice's temperature and
smoothing), and it runs where torch cannot be imported."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from tedi_core.model.checkpoint import TediModel
from tedi_core.portable.sampler import Noise, ReferenceSampler
from tedi_core.sampling.sampler import RollingSampler
from tests.helpers.models import WALK
from tests.helpers.paths import REPO
from tests.helpers.sampling import frames
from tests.helpers.tolerances import STREAM_FEATURES

Exported = tuple[TediModel, Path]
FRAMES = 300


def torch_noise(seed: int) -> Noise:
    """RollingSampler's draws: a generator seeded as start() seeds it, one randn per call."""
    gen = torch.Generator().manual_seed(seed)
    return lambda shape: torch.randn(*shape, generator=gen).numpy()


def both_streams(
    exported: Exported,
    s: int,
    seed: int,
    count: int,
    labels: torch.Tensor | None = None,
    guidance: float | None = None,
    primer: torch.Tensor | None = None,
    stride: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(count, C) raw frames of RollingSampler and of the reference sampler, same start."""
    model, folder = exported
    rolling = RollingSampler(model, s)
    stream = rolling.start(seed, primer, stride, labels, guidance)
    want = model.normalizer.denormalize(frames(rolling, stream, count)).numpy()
    reference = ReferenceSampler(folder, s)
    mine = reference.start(
        seed,
        primer=None if primer is None else primer.numpy(),
        labels=None if labels is None else (int(labels[0]), int(labels[1])),
        guidance=guidance,
        warmup_stride=stride,
        noise=torch_noise(seed),
    )
    return reference.frames(mine, count), want


def assert_same_stream(got: np.ndarray, want: np.ndarray) -> None:
    # A frame has been through K passes, each differing from torch's in the last float32 bits
    # (ONNX Runtime's kernels against torch's): STREAM_FEATURES's budget. The buffer forgets a
    # frame once it pops, so the difference does not grow along the stream: measured over 300
    # frames, 7.6e-6 at a root height of 90 (one float32 ulp there), 1.1e-6 on normalised
    # channels, 1/100 of the bound; on the bundled model 2.3e-5, 1/12 of it.
    torch.testing.assert_close(torch.from_numpy(got), torch.from_numpy(want), **STREAM_FEATURES)


@pytest.mark.parametrize("s", [1, 2])
def test_an_unlabelled_stream_is_rolling_samplers(s: int, plain: Exported) -> None:
    model = plain[0]
    assert model.advice.temperature != 1 and model.advice.smoothing > 0  # both on
    got, want = both_streams(plain, s, seed=3, count=FRAMES)
    assert got.shape == (FRAMES, model.layout.channels)
    assert_same_stream(got, want)


def test_a_larger_warmup_stride_is_rolling_samplers(plain: Exported) -> None:
    got, want = both_streams(plain, 1, seed=3, count=60, stride=5)  # 3 warm-up steps, not 15
    assert_same_stream(got, want)


@pytest.mark.parametrize("s", [1, 2])
def test_a_guided_stream_is_rolling_samplers(s: int, labelled: Exported) -> None:
    assert labelled[0].advice.guidance == 3.0  # two rows a pass: labelled and unlabelled
    got, want = both_streams(labelled, s, seed=4, count=FRAMES, labels=WALK)
    assert_same_stream(got, want)


@pytest.mark.parametrize("guidance", [0.0, 1.0])
def test_guidance_zero_and_one_are_single_rows(guidance: float, labelled: Exported) -> None:
    got, want = both_streams(labelled, 1, seed=4, count=60, labels=WALK, guidance=guidance)
    assert_same_stream(got, want)
    unlabelled, _ = both_streams(labelled, 1, seed=4, count=60)
    assert np.array_equal(got, unlabelled) == (guidance == 0.0)  # w = 0 ignores the labels


def test_a_heading_frame_stream_is_rolling_samplers(heading: Exported) -> None:
    got, want = both_streams(heading, 2, seed=5, count=FRAMES, labels=WALK)
    assert_same_stream(got, want)


def test_a_primed_stream_is_rolling_samplers(plain: Exported) -> None:
    model = plain[0]
    gen = torch.Generator().manual_seed(9)
    primer = model.normalizer.denormalize(torch.randn(11, model.layout.channels, generator=gen))
    got, want = both_streams(plain, 2, seed=6, count=FRAMES, primer=primer)
    assert_same_stream(got, want)
    cold, _ = both_streams(plain, 2, seed=6, count=20)
    assert np.abs(got[:20] - cold).max() > 0.1  # the primer changed what follows it


def test_bad_starts_are_refused_with_the_reason(plain: Exported, labelled: Exported) -> None:
    model, folder = plain
    with pytest.raises(ValueError, match="frames_per_step=3 was not trained"):
        ReferenceSampler(folder, 3)
    reference = ReferenceSampler(folder, 2)
    with pytest.raises(ValueError, match="primer must be"):
        reference.start(primer=np.zeros((4, model.layout.channels + 1)))
    with pytest.raises(ValueError, match="at least 2 frames"):
        reference.start(primer=np.zeros((1, model.layout.channels)))
    with pytest.raises(ValueError, match="trained without labels"):
        reference.start(labels=(1, 0))
    with pytest.raises(ValueError, match="warmup_stride"):
        reference.start(warmup_stride=15)
    guided = ReferenceSampler(labelled[1])
    assert guided.sidecar.label_ids("walk", "tired") == (2, 2)
    with pytest.raises(ValueError, match="unknown action 'fly'"):
        guided.sidecar.label_ids("fly")
    with pytest.raises(ValueError, match=r"ids in \[0, 5\] and \[0, 2\]"):
        guided.start(labels=(6, 0))


NO_TORCH = """
import json, sys
import numpy as np

sys.modules["torch"] = None  # import torch now raises ImportError
folder, out, repo = sys.argv[1:4]
sys.path.insert(0, repo)

from tedi_core.portable import pose, sampler  # by name: tedi_core imports no torch up front

reference = sampler.ReferenceSampler(folder, 2)
features = reference.frames(reference.start(seed=8), 40)
decoded = pose.decode(features, reference.sidecar.data["layout"])
np.save(out, features)
loaded = sorted(m for m in sys.modules if m.split(".")[0] == "torch")
print(json.dumps({"loaded": loaded, "quaternions": list(decoded.rotations.shape)}))
"""


def test_the_reference_sampler_streams_without_torch(plain: Exported, tmp_path: Path) -> None:
    folder = plain[1]
    out = tmp_path / "frames.npy"
    run = subprocess.run(
        [sys.executable, "-c", NO_TORCH, str(folder), str(out), str(REPO)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    assert report == {"loaded": ["torch"], "quaternions": [40, 7, 4]}  # torch: the None entry
    reference = ReferenceSampler(folder, 2)
    assert np.array_equal(np.load(out), reference.frames(reference.start(seed=8), 40))
