from __future__ import annotations

import dataclasses
import math
from typing import Any

import pytest
import torch
from torch import Tensor

from tedi_core.model.advice import SamplingAdvice
from tedi_core.sampling.sampler import RollingSampler, smoothing_kernel
from tests.helpers.models import C, ConstantDenoiser, K, make_model
from tests.helpers.tolerances import STREAM_FEATURES


def run(sampler: RollingSampler, stream: Any, steps: int) -> list[Tensor]:
    out = []
    for _ in range(steps):
        step = sampler.step([stream])[0]
        if step.emitted:
            out.append(step.frames)
    return out


@pytest.mark.parametrize("s", [1, 2, 4])
def test_cold_start_warms_up_to_the_staircase_then_emits_from_frame_zero(s: int) -> None:
    sampler = RollingSampler(make_model(), frames_per_step=s)
    stream = sampler.start(seed=0)
    warm = sampler.warmup_steps(stream)
    assert warm == K // s - 1
    for _ in range(warm):
        assert not sampler.step([stream])[0].emitted
    assert torch.equal(stream.levels, sampler.stairs)
    first = sampler.step([stream])[0]
    assert first.emitted and first.first_frame == 0 and first.frames.shape == (s, C)
    assert sampler.step([stream])[0].first_frame == s


@pytest.mark.parametrize(("s", "stride"), [(1, 4), (1, 15), (2, 5), (4, 3)])
def test_a_larger_warmup_stride_reaches_the_staircase_in_fewer_steps(s: int, stride: int) -> None:
    sampler = RollingSampler(make_model(), frames_per_step=s)
    stream = sampler.start(seed=0, warmup_stride=stride)
    warm = sampler.warmup_steps(stream)
    assert warm == -(-(K - s) // stride)
    for _ in range(warm):
        assert not sampler.step([stream])[0].emitted
    assert torch.equal(stream.levels, sampler.stairs)
    first = sampler.step([stream])[0]
    assert first.emitted and first.first_frame == 0
    with pytest.raises(ValueError, match="warmup_stride"):
        sampler.start(seed=0, warmup_stride=K)


def test_primer_frames_are_pinned_and_never_re_emitted() -> None:
    target = torch.randn(C, K)
    sampler = RollingSampler(make_model(ConstantDenoiser(target)))
    primer = torch.randn(10, C)
    stream = sampler.start(seed=0, primer=primer)
    assert sampler.warmup_steps(stream) == K - 1 + 10
    silent = []
    for _ in range(K - 1 + 10):
        step = sampler.step([stream])
        assert not step[0].emitted
        if step[0].frames.numel():
            silent.append(step[0].frames)
    torch.testing.assert_close(torch.cat(silent), primer)  # the primer went out silently, intact
    nxt = sampler.step([stream])[0]
    assert nxt.emitted and nxt.first_frame == 0
    torch.testing.assert_close(nxt.frames[0], target[:, 0])  # then the model's own frames


def test_a_stream_is_reproducible_whatever_else_is_in_the_batch() -> None:
    sampler = RollingSampler(make_model())
    alone = sampler.start(seed=7)
    solo = run(sampler, alone, 30)
    a, b = sampler.start(seed=7), sampler.start(seed=8)
    mixed = []
    for i in range(30):
        batch = [a, b] if 5 <= i < 20 else [a]  # b joins and leaves between steps
        step = sampler.step(batch)[0]
        if step.emitted:
            mixed.append(step.frames)
    assert len(mixed) == len(solo) == 30 - (K - 1)
    # up to rounding: the batch's size changes how the kernels order their sums
    torch.testing.assert_close(torch.cat(mixed), torch.cat(solo), **STREAM_FEATURES)


def test_different_seeds_give_different_streams() -> None:
    sampler = RollingSampler(make_model())
    x = torch.cat(run(sampler, sampler.start(seed=1), 20))
    y = torch.cat(run(sampler, sampler.start(seed=2), 20))
    assert not torch.allclose(x, y)


def test_guides_overwrite_predictions_except_inside_the_margin() -> None:
    target = torch.zeros(C, K)
    sampler = RollingSampler(make_model(ConstantDenoiser(target)), margin=5)
    stream = sampler.start(seed=0)
    run(sampler, stream, K - 1)  # warm up: head is 0 now
    guide = torch.ones(C)
    sampler.pin(stream, 2, guide)  # inside the margin: left to the model
    sampler.pin(stream, 9, guide)
    sampler.pin(stream, K + 3, guide)  # not yet in the buffer: pending
    x0 = sampler._inpaint(target[None].clone(), [stream])[0]
    assert torch.all(x0[:, 2] == 0) and torch.all(x0[:, 9] == 1)
    assert (K + 3) in stream.pending
    for _ in range(4):
        sampler.step([stream])
    assert (K + 3) not in stream.pending and torch.all(stream.pin_mask[:, K - 1])


def test_untrained_frames_per_step_and_bad_primers_are_refused() -> None:
    with pytest.raises(ValueError, match="not trained"):
        RollingSampler(make_model(), frames_per_step=3)
    sampler = RollingSampler(make_model())
    with pytest.raises(ValueError, match="primer must be"):
        sampler.start(0, torch.zeros(5, C + 1))
    bad = torch.zeros(5, C)
    bad[2, 3] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        sampler.start(0, bad)


# Golden values: a tiny seeded Unet1D, stream seed 3, the first 6 emitted frames. They pin
# down the whole step (warm-up, posterior, shift, noise order) for each frames-per-step; a
# change of the sampler's numerics shows here first (regenerate only for an intended change).
GOLDEN = {
    1: ([0.0999, -0.0477, -0.162, 0.0713, 0.0556, -0.1053], 0.99),
    2: ([0.1629, 0.0202, -0.1786, 0.1221, -0.0591, -0.0803], -6.897),
    4: ([0.0526, 0.0458, -0.0253, -0.0304, -0.1612, -0.0651], -3.474),
}


@pytest.mark.parametrize("s", [1, 2, 4])
def test_golden_emitted_frames(s: int) -> None:
    sampler = RollingSampler(make_model(), frames_per_step=s)
    out = torch.cat(run(sampler, sampler.start(seed=3), K // s - 1 + 6 // s + 1))[:6]
    head, total = GOLDEN[s]
    torch.testing.assert_close(out[:, :3].flatten()[:6], torch.tensor(head), atol=1e-4, rtol=0)
    assert float(out.sum()) == pytest.approx(total, abs=2e-3)


@pytest.mark.parametrize("s", [1, 2, 4])
def test_a_stream_gives_the_same_frames_alone_and_in_a_batch_of_8(s: int) -> None:
    sampler = RollingSampler(make_model(), frames_per_step=s)
    solo = torch.cat(run(sampler, sampler.start(seed=3), 20))
    batch = [sampler.start(seed=seed) for seed in (3, 10, 11, 12, 13, 14, 15, 16)]
    frames = []
    for _ in range(20):
        step = sampler.step(batch)[0]
        if step.emitted:
            frames.append(step.frames)
    torch.testing.assert_close(torch.cat(frames), solo, **STREAM_FEATURES)  # up to rounding


def test_temperature_scales_the_posterior_noise_of_the_hot_levels_only() -> None:
    model = make_model(ConstantDenoiser(torch.randn(C, K)))
    base = RollingSampler(model)
    stream = base.start(seed=4)
    for _ in range(base.warmup_steps(stream) + 3):
        base.step([stream])
    out = {}
    for t in (1.0, 2.0, 3.0):  # one step from the same state and the same noise draw
        gen = torch.Generator().manual_seed(0)
        gen.set_state(stream.generator.get_state())
        copy = dataclasses.replace(stream, buffer=stream.buffer.clone(), generator=gen)
        RollingSampler(model, temperature=t, hot_from=8).step([copy])
        out[t] = copy.buffer
    cold, hot = slice(0, 8), slice(8, K - 1)  # after the shift, position i stepped into level i
    assert torch.equal(out[1.0][:, cold], out[3.0][:, cold])
    torch.testing.assert_close(
        out[3.0][:, hot] - out[2.0][:, hot], out[2.0][:, hot] - out[1.0][:, hot]
    )
    assert float((out[2.0][:, hot] - out[1.0][:, hot]).abs().max()) > 1e-3
    with pytest.raises(ValueError, match="temperature"):
        RollingSampler(model, temperature=0.0)


@pytest.mark.parametrize(("s", "cutoff"), [(1, None), (2, None), (2, 5.0)])
def test_smoothing_averages_each_popped_frame_with_its_history_and_lookahead(
    s: int, cutoff: float | None
) -> None:
    """x0 is the same buffer every step, so each popped frame's neighbours are known: the raw
    frames popped by earlier steps (at most w), then this step's predictions from the frame's
    own position up to w positions further."""
    target = torch.randn(C, K, generator=torch.Generator().manual_seed(3))
    model = make_model(ConstantDenoiser(target))
    w = 2
    sampler = RollingSampler(model, s, smoothing=w, smoothing_cutoff=cutoff)
    stream = sampler.start(0)
    steps = 6
    frames = torch.cat(run(sampler, stream, sampler.warmup_steps(stream) + steps))
    kernel = torch.exp(-0.5 * (torch.arange(-w, w + 1) / (w / 2)) ** 2)
    if cutoff is not None:
        kernel = smoothing_kernel(w, cutoff, model.config.fps)
    expected = []
    for step in range(steps):
        recent = target[:, :s].T.repeat(step, 1)[-w:]  # raw pops of the earlier steps
        seq = torch.cat([recent, target[:, : s + w].T])
        for j in range(s):
            centre = recent.shape[0] + j
            lo = max(0, centre - w)
            weights = kernel[lo - centre + w :]
            values = seq[lo : centre + w + 1]
            expected.append((values * weights[:, None]).sum(0) / weights.sum())
    torch.testing.assert_close(frames, torch.stack(expected))
    assert not torch.allclose(frames, target[:, :s].T.repeat(steps, 1))


def test_smoothing_is_off_by_default_and_read_from_the_checkpoint() -> None:
    target = torch.randn(C, K, generator=torch.Generator().manual_seed(3))
    model = make_model(ConstantDenoiser(target))
    assert RollingSampler(model, 1).smoothing == 0
    advised = dataclasses.replace(model, advice=SamplingAdvice(smoothing=3))
    assert RollingSampler(advised, 1).smoothing == 3
    assert RollingSampler(advised, 1).smoothing_cutoff is None
    with pytest.raises(ValueError, match="smoothing must lie"):
        RollingSampler(model, 1, smoothing=K)
    sinc = dataclasses.replace(model, advice=SamplingAdvice(smoothing=6, smoothing_cutoff=5.0))
    sampler = RollingSampler(sinc, 1)
    assert sampler.smoothing_cutoff == 5.0
    torch.testing.assert_close(sampler.kernel, smoothing_kernel(6, 5.0, model.config.fps))
    gaussian = RollingSampler(sinc, 1, smoothing=3, smoothing_cutoff=0)
    assert gaussian.smoothing_cutoff is None
    torch.testing.assert_close(gaussian.kernel, smoothing_kernel(3, None, model.config.fps))
    with pytest.raises(ValueError, match="smoothing_cutoff must lie"):
        RollingSampler(model, 1, smoothing=3, smoothing_cutoff=model.config.fps / 2)


def gain(kernel: torch.Tensor, hz: float, fps: float) -> float:
    """The frequency response at `hz` of a normalised symmetric kernel."""
    w = (kernel.numel() - 1) // 2
    offsets = torch.arange(-w, w + 1, dtype=torch.float64)
    weights = kernel.double() / kernel.double().sum()
    return float((weights * torch.cos(2 * math.pi * hz / fps * offsets)).sum())


def test_a_sinc_kernel_passes_the_gait_and_stops_the_jitter_where_a_gaussian_softens_both() -> None:
    fps = 30.0
    sinc, gauss = smoothing_kernel(6, 5.0, fps), smoothing_kernel(3, None, fps)
    assert sinc.shape == (13,) and gauss.shape == (7,)
    torch.testing.assert_close(sinc, sinc.flip(0))
    assert gain(sinc, 1.0, fps) > 0.99 and gain(sinc, 2.0, fps) > 0.95
    assert 0.4 < gain(sinc, 5.0, fps) < 0.6
    assert all(abs(gain(sinc, hz, fps)) < 0.05 for hz in (8.0, 10.0, 12.0, 15.0))
    assert gain(gauss, 2.0, fps) < 0.86 and gain(gauss, 8.0, fps) < 0.05
    offsets = torch.arange(-3, 4, dtype=torch.float32)
    torch.testing.assert_close(gauss, torch.exp(-0.5 * (offsets / 1.5) ** 2))


def test_a_smoothed_stream_rebuilt_from_its_state_continues_identically() -> None:
    model = make_model()
    sampler = RollingSampler(model, 1, smoothing=3)
    stream = sampler.start(5)
    run(sampler, stream, 20)
    gen = torch.Generator().manual_seed(0)
    gen.set_state(stream.generator.get_state())
    assert stream.recent is not None and stream.recent.shape == (C, 3)
    copy = dataclasses.replace(
        stream,
        buffer=stream.buffer.clone(),
        generator=gen,
        recent=stream.recent.clone(),
        pending=dict(stream.pending),
    )
    torch.testing.assert_close(
        torch.cat(run(sampler, stream, 10)), torch.cat(run(sampler, copy, 10)), rtol=0, atol=0
    )


def test_bfloat16_precision_stays_close_to_float32_and_bad_precisions_are_refused() -> None:
    model = make_model()
    exact = RollingSampler(model, 1)
    fast = RollingSampler(model, 1, precision="bfloat16")
    a, b = exact.start(4), fast.start(4)
    out_a = torch.cat(run(exact, a, 30))
    out_b = torch.cat(run(fast, b, 30))
    assert out_b.dtype == torch.float32 and bool(torch.isfinite(out_b).all())
    assert not torch.equal(out_a, out_b)  # the network really ran in bfloat16
    assert float((out_a - out_b).abs().mean()) < 0.05 * float(out_a.abs().mean())
    with pytest.raises(ValueError, match="precision must be one of"):
        RollingSampler(model, 1, precision="float16")  # type: ignore[arg-type]
