"""Minute-by-minute stability against the real data (evaluation/stability.py)."""

from __future__ import annotations

import pytest

from tedi_core.data.features import decode_motion
from tedi_core.data.motion import Motion, root_relative_speed
from tedi_core.evaluation.metrics import foot_skate, window_variance
from tedi_core.evaluation.stability import (
    MIN_FRAMES,
    StabilityReference,
    minute_rows,
    stability_reference,
)
from tests.helpers.synthetic import memory_corpus, synthetic_clip

FPS = 2.0  # a minute is 120 frames


def test_the_reference_is_the_median_clip_figure_of_the_long_enough_clips() -> None:
    clips = [synthetic_clip(n, FPS, seed) for seed, n in enumerate((90, 120, 150, MIN_FRAMES - 1))]
    data = memory_corpus([(clip, {}) for clip in clips], FPS)
    decoded = [decode_motion(f.double(), data.skeleton, FPS) for f in data.features[:3]]
    ref = stability_reference(data)
    speeds = sorted(float(root_relative_speed(m).mean()) for m in decoded)
    variances = sorted(float(window_variance(m).mean()) for m in decoded)
    assert ref["joint_speed"] == speeds[1]
    assert ref["window_variance"] == variances[1]
    assert ref["foot_skate"] == sorted(foot_skate(m) for m in decoded)[1]


def test_minute_rows_are_ratios_to_the_reference_one_per_whole_minute() -> None:
    motion = synthetic_clip(2 * 120 + 30, FPS, 0)
    first = motion.slice(0, 120)
    ref = StabilityReference(
        joint_speed=float(root_relative_speed(first).mean()),
        window_variance=float(window_variance(first).mean()),
        foot_skate=max(foot_skate(first), 1e-3),
    )
    rows = minute_rows(motion, ref)
    assert [r["minute"] for r in rows] == [1, 2]  # the last 30 frames make no minute
    assert rows[0]["joint_speed_ratio"] == 1.0
    assert rows[0]["window_variance_ratio"] == 1.0
    assert "foot_skate_ratio_locked" not in rows[0]
    assert rows[0]["finite"] is True
    heights = motion.root_positions[:120, 1]
    assert rows[0]["root_height"] == [
        round(float(heights.min()), 1),
        round(float(heights.max()), 1),
    ]


def test_minute_rows_report_the_locked_skate_next_to_the_raw_one() -> None:
    motion = synthetic_clip(120, FPS, 1)
    still = Motion(motion.skeleton, motion.rotations, motion.root_positions[:1].expand(120, 3), FPS)
    ref = StabilityReference(joint_speed=1.0, window_variance=1.0, foot_skate=0.5)
    (row,) = minute_rows(motion, ref, locked=still)
    assert list(row) == [
        "minute",
        "joint_speed_ratio",
        "window_variance_ratio",
        "foot_skate_ratio",
        "foot_skate_ratio_locked",
        "finite",
        "root_height",
    ]
    assert row["foot_skate_ratio"] == round(foot_skate(motion) / 0.5, 2)
    assert row["foot_skate_ratio_locked"] == pytest.approx(round(foot_skate(still) / 0.5, 2))
