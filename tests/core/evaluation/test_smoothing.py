"""What output smoothing takes from real motion (evaluation/smoothing.py)."""

from __future__ import annotations

import statistics

import pytest
import torch

from tedi_core.data.dataset import Corpus
from tedi_core.data.motion import root_relative_speed
from tedi_core.evaluation.smoothing import MIN_FRAMES, RealClips, clip_speed, filtered, kernel_run
from tedi_core.evaluation.streams import ids, run_streams
from tedi_core.sampling.sampler import RollingSampler
from tests.helpers.models import tiny_conditioned_model
from tests.helpers.synthetic import memory_corpus, synthetic_clip

FPS = 30.0


def test_a_filter_keeps_constant_and_straight_features_and_a_unit_kernel_keeps_all() -> None:
    ramp = torch.arange(40, dtype=torch.float64)[:, None] * torch.tensor([[1.0, -2.0, 0.0]])
    kernel = torch.tensor([1.0, 4.0, 6.0, 4.0, 1.0])  # symmetric, not normalised
    out = filtered(ramp + 5.0, kernel)
    assert out.shape == ramp.shape
    torch.testing.assert_close(out[2:-2], ramp[2:-2] + 5.0)  # a line through a symmetric mean
    noisy = torch.randn(30, 4, dtype=torch.float64)
    torch.testing.assert_close(filtered(noisy, torch.ones(1)), noisy)


def test_a_filter_averages_each_frame_over_its_neighbours_repeating_the_ends() -> None:
    x = torch.tensor([[0.0], [3.0], [6.0], [0.0]], dtype=torch.float64)
    out = filtered(x, torch.ones(3))
    torch.testing.assert_close(out[:, 0], torch.tensor([1.0, 3.0, 3.0, 2.0], dtype=torch.float64))


def corpus() -> Corpus:
    """Three walks, a run and a wave of synthetic clips, one walk too short to count."""
    specs = [("walk", 90), ("walk", 120), ("walk", MIN_FRAMES - 1), ("run", 90), ("wave", 90)]
    clips = [(synthetic_clip(n, FPS, seed), {"content": a}) for seed, (a, n) in enumerate(specs)]
    return memory_corpus(clips, FPS)


def test_real_clips_are_the_long_enough_clips_of_the_actions_with_their_speeds() -> None:
    data = corpus()
    real = RealClips.of(data, ["walk", "run"])
    assert [c.action for c in real.clips] == ["walk", "walk", "run"]
    speeds = [clip_speed(data.features[i].double(), data.skeleton, FPS) for i in (0, 1, 3)]
    assert [c.speed for c in real.clips] == speeds
    assert real.walk_median() == pytest.approx(sum(speeds[:2]) / 2)  # the median of two
    assert real.speed_ratios(torch.ones(1)) == pytest.approx([1.0, 1.0, 1.0])
    wide = real.speed_ratios(torch.ones(9))  # a box over 9 frames slows every clip
    assert all(0 < r < 1 for r in wide)


def test_kernel_run_scores_the_sampler_kernel_on_real_clips_and_its_streams() -> None:
    model = tiny_conditioned_model()
    data = corpus()
    real = RealClips(model.skeleton, FPS, RealClips.of(data, ["walk"]).clips)
    sampler = RollingSampler(model, 2, smoothing=3)
    run = kernel_run(sampler, real, ["walk", "run"], 20, seed=7)
    ratios = real.speed_ratios(sampler.kernel.cpu())
    assert run.row["real_speed_ratio_median"] == round(statistics.median(ratios), 4)
    assert run.row["real_speed_ratio_min"] == round(min(ratios), 4)
    again = RollingSampler(model, 2, smoothing=3)
    streams = [again.start(7 + i, labels=ids(model, a)) for i, a in enumerate(["walk", "run"])]
    for got, want in zip(run.motions, run_streams(again, streams, 20), strict=True):
        assert torch.equal(got.rotations, want.rotations)  # stream i has seed + i
    generated = run.row["generated"]
    assert isinstance(generated, dict) and list(generated) == ["walk", "run"]
    walk = real.walk_median()
    for action, motion in zip(["walk", "run"], run.motions, strict=True):
        speed = float(root_relative_speed(motion).mean()) / walk
        assert generated[action]["speed_vs_walk"] == round(speed, 3)
