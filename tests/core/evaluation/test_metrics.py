from __future__ import annotations

import torch

from tedi_core.data.motion import Motion
from tedi_core.evaluation.metrics import foot_skate, root_relative_speed, summary, window_variance
from tests.helpers.synthetic import synthetic_clip


def test_a_frozen_pose_has_zero_joint_speed_even_when_gliding() -> None:
    moving = synthetic_clip(60, 30.0, 0)
    frozen = Motion(
        moving.skeleton,
        moving.rotations[:1].expand_as(moving.rotations).clone(),
        moving.root_positions,
        30.0,
    )  # the root still glides forward
    assert float(root_relative_speed(moving).mean()) > 0.01
    assert float(root_relative_speed(frozen).abs().max()) < 1e-9
    assert window_variance(moving, 20).shape == (3,)
    assert float(window_variance(moving, 20).min()) > 0
    assert float(window_variance(frozen, 20).abs().max()) < 1e-12


def test_sliding_feet_skate_more_than_planted_ones() -> None:
    clip = synthetic_clip(60, 30.0, 0)
    still_root = clip.root_positions[:1].expand_as(clip.root_positions).clone()
    still_root[:, 1] = 45.0  # low enough for the feet to touch the ground
    planted = Motion(
        clip.skeleton, clip.rotations[:1].expand_as(clip.rotations).clone(), still_root, 30.0
    )
    sliding_root = still_root.clone()
    sliding_root[:, 0] = torch.arange(60, dtype=torch.float64) * 3.0  # 90 cm/s sideways
    sliding = Motion(clip.skeleton, planted.rotations, sliding_root, 30.0)
    assert foot_skate(planted) < 1e-9 < foot_skate(sliding)


def test_summary_reports_per_window_speed_and_flags_nan() -> None:
    clip = synthetic_clip(90, 30.0, 0)
    figures = summary(clip, window_seconds=1.0)
    assert figures["finite"] is True and figures["frames"] == 90
    assert len(figures["joint_speed_per_window"]) == 3  # type: ignore[arg-type]
    broken = Motion(clip.skeleton, clip.rotations, clip.root_positions.clone(), 30.0)
    broken.root_positions[5, 0] = float("nan")
    assert summary(broken)["finite"] is False
