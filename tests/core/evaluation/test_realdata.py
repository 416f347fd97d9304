"""The real clips' reference paces (evaluation/realdata.py), on clips of known speed."""

from __future__ import annotations

import math

import pytest
import torch

from tedi_core.data.motion import Motion, root_relative_speed
from tedi_core.evaluation.realdata import MIN_FRAMES, path_turn, real_reference, root_speed
from tests.helpers.synthetic import memory_corpus, synthetic_clip

FPS = 30.0


def travelling(speed: float, frames: int = 90, seed: int = 0, frozen: bool = False) -> Motion:
    """synthetic_clip's joint motion (or its first pose held) on a root that goes straight at
    `speed` cm/s, 3 parts along x to 4 along z."""
    clip = synthetic_clip(frames, FPS, seed)
    t = torch.arange(frames, dtype=torch.float64) / FPS
    root = torch.stack([0.6 * speed * t, torch.full_like(t, 90.0), 0.8 * speed * t], dim=-1)
    rotations = clip.rotations[:1].expand_as(clip.rotations).clone() if frozen else clip.rotations
    return Motion(clip.skeleton, rotations, root, FPS)


def test_root_speed_of_a_straight_walk_is_its_speed_in_sizes_per_second() -> None:
    motion = travelling(speed=120.0)
    size = motion.skeleton.size()
    speed = root_speed(motion)
    assert speed.shape == (motion.num_frames - 1,)
    torch.testing.assert_close(speed, torch.full_like(speed, 120.0 / size))


def circling(degrees_per_second: float, frames: int = 150, radius: float = 200.0) -> Motion:
    """synthetic_clip's joints on a root that goes round a circle of `radius` cm."""
    clip = synthetic_clip(frames, FPS, 0)
    a = torch.arange(frames, dtype=torch.float64) / FPS * math.radians(degrees_per_second)
    root = torch.stack([radius * a.cos(), torch.full_like(a, 90.0), radius * a.sin()], dim=-1)
    return Motion(clip.skeleton, clip.rotations, root, FPS)


def test_path_turn_reads_a_straight_line_as_no_turn_and_a_circle_as_its_rate() -> None:
    straight = path_turn(travelling(speed=120.0, frames=150))
    assert straight.shape == (3,) and float(straight.abs().max()) < 1e-6  # 5 s: 4 steps, 3 turns
    expected = torch.full((3,), 30.0, dtype=torch.float64)
    torch.testing.assert_close(path_turn(circling(30.0)), expected)
    zigzag = travelling(speed=120.0, frames=150)
    zigzag.root_positions[30::60, 0] += 60.0  # every other second's end thrown sideways
    assert float(path_turn(zigzag).min()) > 20.0  # the path now turns every second
    # standing still (or turning on the spot) has no path to turn: nothing is read
    assert path_turn(travelling(speed=0.0, frames=150)).numel() == 0
    assert path_turn(travelling(speed=120.0, frames=40)).numel() == 0  # one 1 s step only


def test_the_reference_holds_per_action_medians_of_root_and_joint_speed() -> None:
    walks = [travelling(v, seed=i) for i, v in enumerate((30.0, 90.0, 60.0))]
    clips = [
        *((m, {"content": "walk", "style": "tired"}) for m in walks),
        (travelling(150.0, frozen=True), {"content": "run"}),
        (travelling(200.0, frames=MIN_FRAMES - 1), {"content": "dash"}),  # too short: left out
    ]
    ref = real_reference(memory_corpus(clips, FPS), span=20)
    size = walks[0].skeleton.size()
    assert set(ref.roots) == set(ref.medians) == {"walk", "run"}
    assert ref.roots["walk"] == pytest.approx(60.0 / size, rel=1e-5)  # the median of three
    assert ref.roots["run"] == pytest.approx(150.0 / size, rel=1e-5)
    joint = sorted(float(root_relative_speed(m).mean()) for m in walks)
    assert ref.medians["walk"] == pytest.approx(joint[1], rel=1e-4)
    assert ref.medians["run"] == pytest.approx(0.0, abs=1e-6)  # a held pose, however fast
    assert ref.walk_styles == {"tired": ref.medians["walk"]}
    assert ref.turns["walk"] == pytest.approx(0.0, abs=1e-6)  # straight lines


def test_the_reference_jerk_of_held_poses_is_zero_and_of_moving_ones_positive() -> None:
    still = [(travelling(v, frozen=True), {"content": "walk"}) for v in (50.0, 80.0)]
    held = real_reference(memory_corpus(still, FPS), span=30)
    assert held.jerk["p95"] == pytest.approx(0.0, abs=1e-3)
    assert held.jerk["window_peak_median"] == pytest.approx(0.0, abs=1e-3)
    moving = real_reference(memory_corpus([(travelling(50.0), {"content": "walk"})], FPS), span=30)
    assert moving.jerk["p95"] > 1.0
    assert math.isfinite(moving.jerk["window_peak_median"])
    assert moving.jerk["window_peak_median"] > 1.0


def test_a_corpus_without_a_long_enough_clip_has_no_reference() -> None:
    short = memory_corpus([(travelling(50.0, frames=MIN_FRAMES - 1), {"content": "walk"})], FPS)
    with pytest.raises(ValueError, match="60 frames"):
        real_reference(short, span=20)
