"""The exported graph is the whole x0 estimate (Denoiser) within one pass's float32 rounding,
and the sidecar holds what a port needs, consistent with the model."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch

from tedi_core.data.labels import NULL
from tedi_core.model.checkpoint import TediModel
from tedi_core.model.schedule import NoiseSchedule, staircase
from tedi_core.portable.export import FORMAT, GRAPH, SIDECAR, denoiser_of
from tedi_core.sampling.sampler import DEFAULT_MARGIN, smoothing_kernel
from tests.helpers.tolerances import ONE_PASS, STREAM_FEATURES

Exported = tuple[TediModel, Path]


def sidecar_of(folder: Path) -> dict:
    return json.loads((folder / SIDECAR).read_text())


def same_float32(values: list[float], tensor: torch.Tensor) -> bool:
    """The shortest decimals of the sidecar read back to the tensor's float32 values."""
    return np.array_equal(np.asarray(values, np.float32), tensor.float().numpy())


@pytest.mark.parametrize("name", ["plain", "labelled", "heading"])
@pytest.mark.parametrize("batch", [1, 3])
def test_the_graph_is_the_denoisers_x0_for_any_batch(
    name: str, batch: int, request: pytest.FixtureRequest
) -> None:
    model, folder = request.getfixturevalue(name)
    c, k = model.layout.channels, model.config.window
    session = ort.InferenceSession(str(folder / GRAPH), providers=["CPUExecutionProvider"])
    conditioned = model.config.unet.conditioned
    assert [i.name for i in session.get_inputs()] == ["x", "levels", *(["labels"] * conditioned)]
    denoiser = denoiser_of(model)
    gen = torch.Generator().manual_seed(batch)
    for _ in range(3):
        x = torch.randn(batch, c, k, generator=gen)
        levels = torch.randint(0, k, (batch, k), generator=gen)  # any level at any frame
        feed = {"x": x.numpy(), "levels": levels.numpy()}
        labels = None
        if conditioned:
            labels = torch.randint(0, 3, (batch, 2, k), generator=gen)
            feed["labels"] = labels.numpy()
        (x0,) = session.run(["x0"], feed)
        assert x0.dtype == np.float32 and x0.shape == (batch, c, k)
        with torch.inference_mode():
            want = denoiser(x, levels, labels=labels)
        got = torch.from_numpy(x0)
        torch.testing.assert_close(got[:, 2:], want[:, 2:], **ONE_PASS)
        # The heading frame turns the root displacement by the root's heading, divided by the
        # length of its horizontal axis: as short as 0.003 in this untrained model's x0 (about
        # 1 in a trained one), so the pass's rounding reaches those two channels multiplied.
        # Measured (80 batches): 0.77 of ONE_PASS with the heading, 0.12 without; the heading's
        # two channels get STREAM_FEATURES, ten times ONE_PASS.
        xz = STREAM_FEATURES if model.config.root_frame == "heading" else ONE_PASS
        torch.testing.assert_close(got[:, :2], want[:, :2], **xz)


def test_the_sidecar_describes_the_model(plain: Exported, labelled: Exported) -> None:
    for model, folder in (plain, labelled):
        data = sidecar_of(folder)
        config, layout, skeleton = model.config, model.layout, model.skeleton
        k, c = config.window, layout.channels
        assert data["format"] == FORMAT and data["graph"]["file"] == GRAPH
        assert (data["window"], data["channels"], data["fps"]) == (k, c, config.fps)
        assert data["frames_per_step"] == list(config.frames_per_step)
        assert data["staircase"] == {str(s): staircase(k, s).tolist() for s in (1, 2, 4)}
        assert same_float32(data["normalizer"]["mean"], model.normalizer.mean)
        assert same_float32(data["normalizer"]["std"], model.normalizer.std)
        lay = data["layout"]
        assert lay["num_joints"] == skeleton.num_joints
        for name in ("root_xz", "root_height", "rotations", "contacts"):
            sl = getattr(layout, name)
            assert lay[name] == [sl.start, sl.stop]
        assert lay["channel_names"] == layout.channel_names(skeleton)
        assert data["skeleton"]["names"] == list(skeleton.names)
        assert data["skeleton"]["parents"] == list(skeleton.parents)
        assert np.array_equal(data["skeleton"]["offsets"], skeleton.offsets)
        assert data["skeleton"]["root"] == skeleton.root
        advice = model.advice
        kernel = smoothing_kernel(advice.smoothing, advice.smoothing_cutoff, config.fps)
        assert same_float32(data["advice"]["smoothing_kernel"], kernel)
        assert len(data["advice"]["smoothing_kernel"]) == 2 * advice.smoothing + 1
        for key in ("temperature", "hot_from", "smoothing", "smoothing_cutoff", "guidance"):
            assert data["advice"][key] == getattr(advice, key)
        assert data["margin"] == DEFAULT_MARGIN
        vocabulary = config.vocabulary
        labels = data["labels"]
        assert labels["conditioned"] == config.unet.conditioned and labels["null"] == NULL
        assert labels["actions"] == {n: vocabulary.id("action", n) for n in vocabulary.actions}
        assert labels["styles"] == {n: vocabulary.id("style", n) for n in vocabulary.styles}
    assert sidecar_of(labelled[1])["labels"]["actions"]["walk"] == 2
    assert "labels" not in sidecar_of(plain[1])["graph"]["inputs"]


def test_the_posterior_tables_give_the_schedules_step(plain: Exported) -> None:
    model, folder = plain
    k = model.config.window
    sched = sidecar_of(folder)["schedule"]
    schedule = NoiseSchedule(k)
    assert sched["num_levels"] == k
    assert same_float32(sched["alphas_cumprod"], schedule.alphas_cumprod)
    tables = {n: np.asarray(sched[n], np.float32) for n in ("coef_x0", "coef_xa", "std")}
    assert all(t.shape == (k, k + 1) for t in tables.values())
    gen = torch.Generator().manual_seed(0)
    for jump in (1, 2, 4, 5):  # streaming jumps and a larger warm-up stride's, down to clean
        a = torch.randint(0, k, (1, k), generator=gen)
        b = (a - jump).clamp(min=-1)
        x0, x, noise = (torch.randn(1, model.layout.channels, k, generator=gen) for _ in range(3))
        ai, bi = a[0].numpy(), b[0].numpy() + 1
        mean = tables["coef_x0"][ai, bi] * x0[0].numpy() + tables["coef_xa"][ai, bi] * x[0].numpy()
        stepped = mean + tables["std"][ai, bi] * noise[0].numpy()
        # the tables are NoiseSchedule.posterior's own float32 coefficients, and the lookups
        # do its products and sums in its order: the same step bit for bit
        assert np.array_equal(stepped, schedule.step(x0, x, a, b, noise)[0].numpy())
