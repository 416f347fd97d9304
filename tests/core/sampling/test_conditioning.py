"""Action and style conditioning: vocabulary, the null path, CFG, mid-stream switches."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import cast

import pytest
import torch

from tedi_core.data.labels import NULL, LabelError, Vocabulary
from tedi_core.model.config import ModelConfig, read_config
from tedi_core.model.unet import Unet1D
from tedi_core.sampling.sampler import RollingSampler
from tests.helpers.models import RUN, VOCAB, WALK, K, conditioned_model, make_model
from tests.helpers.sampling import frames
from tests.helpers.tolerances import STREAM_FEATURES


def test_vocabulary_ids_names_and_mirroring() -> None:
    assert VOCAB.id("action", None) == NULL and VOCAB.id("action", "run") == 1
    assert VOCAB.name("style", VOCAB.id("style", "tired")) == "tired"
    with pytest.raises(LabelError, match="knows: run, walk"):
        VOCAB.id("action", "fly")
    labels = torch.tensor([[3, 4, 5, 2, 0], [1, 2, 0, 1, 2]])[None]  # (1, 2, 5)
    mirrored = VOCAB.mirror(labels)[0]
    # wave-left <-> wave-right; walk-turn-left has no right twin here and stays
    assert mirrored[0].tolist() == [4, 3, 5, 2, 0]
    assert torch.equal(mirrored[1], labels[0, 1])
    assert Vocabulary.from_dict(VOCAB.to_dict()) == VOCAB
    found = Vocabulary.from_clip_labels(
        [{"content": "walk", "style": "sad"}, {"content": "bow"}, {}]
    )
    assert found == Vocabulary(("bow", "walk"), ("sad",))


def test_config_takes_the_vocabulary_from_the_data(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[model]\nwindow = 16\nconditioned = true\n[unet]\nwidth = 16\n")
    model, _ = read_config(path, 55, VOCAB)
    assert model.vocabulary == VOCAB and (model.unet.num_actions, model.unet.num_styles) == (5, 2)
    assert ModelConfig.from_dict(model.to_dict()) == model
    with pytest.raises(ValueError, match="no action or style labels"):
        read_config(path, 55, Vocabulary())


def test_label_dropouts_null_label_is_the_unconditioned_path() -> None:
    """A stream started without labels equals one started with the null labels, bit for bit,
    and (null row zero) equals the same weights run as an unconditioned network."""
    model = conditioned_model()
    sampler = RollingSampler(model, smoothing=0)
    absent = frames(sampler, sampler.start(seed=3), 40)
    null = frames(sampler, sampler.start(seed=3, labels=torch.zeros(2, dtype=torch.long)), 40)
    assert torch.equal(absent, null)
    plain_unet = dataclasses.replace(model.config.unet, num_actions=0, num_styles=0)
    plain = Unet1D(plain_unet).eval()
    state = {k: v for k, v in model.network.state_dict().items() if "label_embeds" not in k}
    plain.load_state_dict(state)
    plain_model = dataclasses.replace(
        model,
        config=dataclasses.replace(model.config, unet=plain_unet, vocabulary=Vocabulary()),
        network=cast(Unet1D, plain),
    )
    plain_sampler = RollingSampler(plain_model, smoothing=0)
    assert torch.equal(frames(plain_sampler, plain_sampler.start(seed=3), 40), absent)
    labelled = frames(sampler, sampler.start(seed=3, labels=WALK), 40)
    assert not torch.allclose(labelled, absent, atol=1e-3)


def test_cfg_scale_zero_is_unconditioned_and_scale_one_the_conditional_model() -> None:
    sampler = RollingSampler(conditioned_model(), smoothing=0)
    uncond = frames(sampler, sampler.start(seed=5), 30)
    zero = frames(sampler, sampler.start(seed=5, labels=RUN, guidance=0.0), 30)
    assert torch.equal(zero, uncond)
    one = frames(sampler, sampler.start(seed=5, labels=RUN, guidance=1.0), 30)
    two = frames(sampler, sampler.start(seed=5, labels=RUN, guidance=2.0), 30)
    assert not torch.allclose(one, uncond, atol=1e-3)
    assert not torch.allclose(two, one, atol=1e-3)
    with pytest.raises(ValueError, match="guidance"):
        sampler.start(seed=5, guidance=float("nan"))


def test_cfg_combines_the_two_passes_of_one_step() -> None:
    """x0 = x0_none + w (x0_labels - x0_none), with both passes in the batch."""
    model = conditioned_model()
    sampler = RollingSampler(model, smoothing=0)
    streams = [sampler.start(seed=0, labels=RUN, guidance=w) for w in (0.0, 1.0, 2.5)]
    for st in streams:
        while not torch.equal(st.levels, sampler.stairs):
            sampler.step([st])
    x = torch.stack([st.buffer for st in streams])
    levels = torch.stack([st.levels for st in streams])
    with torch.inference_mode():
        got = sampler._guided(x, levels, streams, steady=True)
        labels = torch.stack([st.labels for st in streams])
        cond = sampler.denoiser(x, levels, labels=labels)
        none = sampler.denoiser(x, levels, labels=torch.zeros_like(labels))
    torch.testing.assert_close(got[0], none[0])
    torch.testing.assert_close(got[1], cond[1])
    torch.testing.assert_close(got[2], none[2] + 2.5 * (cond[2] - none[2]))


def test_a_stream_is_the_same_alone_and_in_a_mixed_batch() -> None:
    sampler = RollingSampler(conditioned_model(), smoothing=0)
    alone = frames(sampler, sampler.start(seed=9, labels=WALK, guidance=2.0), 24)
    mixed = [
        sampler.start(seed=9, labels=WALK, guidance=2.0),
        sampler.start(seed=1, labels=RUN),
        sampler.start(seed=2),
    ]
    out: list[torch.Tensor] = []
    while len(out) < 24:
        step = sampler.step(mixed)[0]
        if step.emitted:
            out.append(step.frames)
    # the same up to rounding: the batch's other rows change how the kernels order their sums
    torch.testing.assert_close(torch.cat(out)[:24], alone, **STREAM_FEATURES)


@pytest.mark.parametrize(("s", "smoothing"), [(1, 0), (2, 0), (1, 3)])
def test_a_switch_at_frame_n_changes_nothing_before_n_minus_k(s: int, smoothing: int) -> None:
    """Frame n - K + 1 is the first to share the buffer with frame n; output smoothing over w
    frames of lookahead reaches w frames further back."""
    sampler = RollingSampler(conditioned_model(), frames_per_step=s, smoothing=smoothing)
    n = 40
    plain = sampler.start(seed=4, labels=WALK)
    switched = sampler.start(seed=4, labels=WALK)
    assert sampler.set_labels(switched, RUN, frame=n) == n
    before, after = frames(sampler, plain, n + 8), frames(sampler, switched, n + 8)
    untouched = n - K + 1 - smoothing
    assert torch.equal(before[:untouched], after[:untouched])
    assert not torch.allclose(before[n:], after[n:], atol=1e-3)


def test_labels_follow_the_plan_frame_by_frame() -> None:
    sampler = RollingSampler(conditioned_model(), frames_per_step=2, smoothing=0)
    stream = sampler.start(seed=0, labels=WALK)
    frames(sampler, stream, 4)  # streaming, head = 4
    top = stream.head + K
    assert sampler.set_labels(stream, RUN) == top  # default: the next frame pushed
    assert sampler.set_labels(stream, WALK, frame=top + 5) == top + 5
    seen: dict[int, torch.Tensor] = {}
    while stream.head < top + 12:
        step = sampler.step([stream])[0]
        for i in range(step.frames.shape[0]):
            seen[step.first_frame + i] = step.labels[:, i]
    assert all(torch.equal(seen[f], WALK) for f in range(top - 3, top))
    assert all(torch.equal(seen[f], RUN) for f in range(top, top + 5))
    assert all(torch.equal(seen[f], WALK) for f in range(top + 5, top + 12))
    assert torch.equal(sampler.labels_in_force(stream, stream.head + 100), WALK)


def test_an_earlier_frame_relabels_the_buffer_and_drops_later_plans() -> None:
    sampler = RollingSampler(conditioned_model(), smoothing=0)
    stream = sampler.start(seed=0, labels=WALK)
    frames(sampler, stream, 3)
    sampler.set_labels(stream, WALK, frame=stream.head + K + 10)
    n = stream.head + 4
    assert sampler.set_labels(stream, RUN, frame=n) == n
    assert stream.label_plan == {}
    assert torch.equal(stream.labels[:, :4], WALK[:, None].expand(2, 4))
    assert torch.equal(stream.labels[:, 4:], RUN[:, None].expand(2, K - 4))
    assert torch.equal(sampler.labels_in_force(stream, stream.head + 5 * K), RUN)
    with pytest.raises(ValueError, match="already left"):
        sampler.set_labels(stream, RUN, frame=stream.head - 1)
    with pytest.raises(ValueError, match="not in"):
        sampler.set_labels(stream, torch.tensor([6, 0]))


def test_an_unconditioned_model_refuses_labels() -> None:
    sampler = RollingSampler(make_model())
    with pytest.raises(ValueError, match="without labels"):
        sampler.start(seed=0, labels=WALK)
