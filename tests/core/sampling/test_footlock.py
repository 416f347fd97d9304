from __future__ import annotations

import json

import pytest
import torch
from torch import Tensor

from tedi_core.data.motion import Motion
from tedi_core.data.rotations import euler_to_matrix
from tedi_core.data.skeleton import forward_kinematics
from tedi_core.sampling.footlock import (
    FootLock,
    FootLockConfig,
    foot_lock_for,
    held_frames,
    lock_motion,
)
from tedi_core.sampling.ik import leg_chains, two_bone_ik
from tests.helpers.synthetic import legged_skeleton, synthetic_clip

SKEL = legged_skeleton()
HEEL_L, TOE_L, HEEL_R, TOE_R = SKEL.foot_joints()


def bent_pose(frames: int) -> Tensor:
    """(N, J, 3, 3): thighs forward 0.4 rad, knees back 0.8 rad, feet level again."""
    angles = torch.zeros(frames, SKEL.num_joints, 3, dtype=torch.float64)
    for leg in leg_chains(SKEL):
        angles[:, leg.hip, 1] = -0.4  # "ZXY": index 1 is the X rotation
        angles[:, leg.knee, 1] = 0.8
        angles[:, leg.ankle, 1] = -0.4
    return euler_to_matrix(angles, "ZXY")


def sliding(frames: int, speed: float) -> Motion:
    """The bent pose with the root gliding along +z at `speed` cm per frame: both feet slide."""
    root = torch.zeros(frames, 3, dtype=torch.float64)
    root[:, 1] = 80.0
    root[:, 2] = speed * torch.arange(frames, dtype=torch.float64)
    return Motion(SKEL, bent_pose(frames), root, 30.0)


def positions(motion: Motion) -> Tensor:
    return forward_kinematics(motion.skeleton, motion.rotations, motion.root_positions)[1]


def random_leg(seed: int) -> tuple[Tensor, ...]:
    gen = torch.Generator().manual_seed(seed)
    rot = euler_to_matrix(0.4 * torch.randn(SKEL.num_joints, 3, generator=gen).double(), "ZXY")
    _, pos = forward_kinematics(SKEL, rot, torch.tensor([0.0, 90.0, 0.0], dtype=torch.float64))
    leg = leg_chains(SKEL)[0]
    return pos[leg.hip], pos[leg.knee], pos[leg.ankle], pos[leg.toe]


def test_the_ik_reaches_a_reachable_goal_exactly_with_the_knee_on_its_side() -> None:
    for seed in range(5):
        h, k, a, t = random_leg(seed)
        goal = a + torch.tensor([6.0, 4.0, -5.0], dtype=torch.float64)
        d_h, d_k = two_bone_ik(h, k, a, goal, t - a)
        knee = h + d_h @ (k - h)
        ankle = knee + d_k @ (a - k)
        torch.testing.assert_close(ankle, goal, atol=1e-9, rtol=0)
        torch.testing.assert_close((knee - h).norm(), (k - h).norm())
        before = torch.linalg.cross(a - h, k - h)
        after = torch.linalg.cross(goal - h, knee - h)
        assert float(before @ after) > 0  # the knee bends the way it did


@pytest.mark.parametrize(
    "goal", [[0.0, -200.0, 0.0], [0.0, 0.0, 0.0], [1e6, 0.0, 0.0]], ids=["far", "hip", "huge"]
)
def test_the_ik_clamps_an_unreachable_goal_without_nan(goal: list[float]) -> None:
    h, k, a, t = random_leg(0)
    target = h + torch.tensor(goal, dtype=torch.float64)
    d_h, d_k = two_bone_ik(h, k, a, target, t - a, soft=0.97)
    ankle = h + d_h @ (k - h) + d_k @ (a - k)
    assert bool(torch.isfinite(ankle).all())
    assert float((ankle - h).norm()) <= 80.0  # never beyond the straight leg
    if goal[1] == -200.0:  # straight towards the goal
        torch.testing.assert_close(_unit(ankle - h), _unit(target - h))


def _unit(v: Tensor) -> Tensor:
    return v / v.norm()


def test_a_sliding_planted_foot_ends_fixed_in_world_space() -> None:
    raw = sliding(30, speed=0.4)  # 12 cm/s at 30 fps: 11.6 cm in 30 frames, inside the drift limit
    contacts = torch.zeros(30, 4, dtype=torch.float64)
    contacts[:, [0, 1]] = 1.0  # the left foot is planted, the right one is not
    locked = lock_motion(raw, contacts)
    pos, raw_pos = positions(locked), positions(raw)
    for j in (HEEL_L, TOE_L):
        drift = (pos[:, j] - pos[0, j]).norm(dim=-1)
        assert float(drift.max()) < 1e-6, j
    assert float((raw_pos[-1, HEEL_L] - raw_pos[0, HEEL_L]).norm()) == pytest.approx(11.6)
    torch.testing.assert_close(locked.rotations[:, 6:], raw.rotations[:, 6:], rtol=0, atol=0)
    changed = {
        j
        for j in range(SKEL.num_joints)
        if not torch.equal(locked.rotations[:, j], raw.rotations[:, j])
    }
    assert changed == {2, 3, 4}  # upper leg, lower leg and foot of the left leg only
    glob, raw_glob = (
        forward_kinematics(SKEL, m.rotations, m.root_positions)[0] for m in (locked, raw)
    )
    torch.testing.assert_close(glob[:, HEEL_L], raw_glob[:, HEEL_L])  # the foot's orientation


def test_contacts_off_leave_every_frame_bit_for_bit() -> None:
    raw = sliding(20, speed=0.4)
    contacts = torch.full((20, 4), 0.55, dtype=torch.float64)  # below `on`: nothing plants
    locked = lock_motion(raw, contacts)
    assert torch.equal(locked.rotations, raw.rotations)


def test_a_let_go_lock_eases_out_with_a_bounded_change_per_frame() -> None:
    cfg = FootLockConfig(ease_frames=6, max_drift=1.0)
    raw = sliding(40, speed=1.0)
    contacts = torch.zeros(40, 4, dtype=torch.float64)
    contacts[:20, 0] = 1.0  # heel planted for 20 frames, then lifted (label 0)
    locked = lock_motion(raw, contacts, FootLockConfig(**{**cfg.__dict__, "toes": False}))
    gap = (positions(locked)[:, HEEL_L] - positions(raw)[:, HEEL_L]).norm(dim=-1)
    assert float(gap[19]) == pytest.approx(19.0)  # the lock held 19 cm of sliding back
    heel = positions(locked)[:, HEEL_L]
    steps = (heel[1:] - heel[:-1]).norm(dim=-1)  # the output heel's travel per frame
    # smoothstep's slope is at most 1.5 per 6 frames, of a gap below 25 cm; the raw foot adds 1
    assert float(steps.max()) < 1.5 * 25.0 / 6 + 1.0
    assert float(gap[20]) > 0 and float(gap[25]) == 0.0 and float(gap[24]) > 0
    assert torch.equal(locked.rotations[25:], raw.rotations[25:])


def test_a_lock_lets_go_when_the_foot_drifts_too_far() -> None:
    raw = sliding(60, speed=1.0)
    contacts = torch.ones(60, 4, dtype=torch.float64)
    locked = lock_motion(raw, contacts, FootLockConfig(max_drift=0.1, toes=False))
    gap = (positions(locked)[:, HEEL_L] - positions(raw)[:, HEEL_L]).norm(dim=-1)
    assert float(gap.max()) < 0.1 * SKEL.size() + 1.0  # released near the limit
    assert bool(torch.isfinite(locked.rotations).all())


def test_hysteresis_keeps_a_flickering_label_planted() -> None:
    raw = sliding(30, speed=0.4)
    contacts = torch.zeros(30, 4, dtype=torch.float64)
    contacts[:, 0] = torch.tensor([0.9, 0.45] * 15, dtype=torch.float64)  # never below `off`
    locked = lock_motion(raw, contacts, FootLockConfig(toes=False))
    heel = positions(locked)[:, HEEL_L]
    assert float((heel - heel[0]).norm(dim=-1).max()) < 1e-6


def test_held_frames_lock_nothing_and_come_out_exactly() -> None:
    raw = sliding(40, speed=0.4)
    contacts = torch.ones(40, 4, dtype=torch.float64)
    locked = lock_motion(raw, contacts, guides=[(20, 30)])
    assert torch.equal(locked.rotations[20:30], raw.rotations[20:30])
    assert not torch.equal(locked.rotations[10:20], raw.rotations[10:20])
    assert held_frames(10, 4, [(14, 20)], lead=2) == [False, False, True, True]


def test_state_round_trip_continues_bit_for_bit() -> None:
    raw = sliding(40, speed=0.7)
    gen = torch.Generator().manual_seed(1)
    contacts = torch.rand(40, 4, generator=gen, dtype=torch.float64)
    whole = FootLock(SKEL).run(raw.rotations, raw.root_positions, contacts)
    first = FootLock(SKEL)
    head = first.run(raw.rotations[:17], raw.root_positions[:17], contacts[:17])
    state = json.loads(json.dumps(first.state()))  # through JSON, as in a session snapshot
    second = FootLock(SKEL, state=state)
    tail = [
        second.step(raw.rotations[i], raw.root_positions[i], contacts[i]) for i in range(17, 40)
    ]
    assert torch.equal(torch.cat([head, torch.stack(tail)]), whole)
    assert second.state() == FootLock(SKEL, state=second.state()).state()


def test_a_malformed_state_is_refused() -> None:
    state = FootLock(SKEL).state()
    with pytest.raises(ValueError, match="4 points"):
        FootLock(SKEL, state={**state, "phase": ["free"]})
    with pytest.raises(ValueError, match="bad foot lock point"):
        FootLock(SKEL, state={**state, "phase": ["stuck"] * 4})


def test_a_skeleton_without_knees_gets_no_lock() -> None:
    assert foot_lock_for(synthetic_clip(2, 30.0, 0).skeleton, FootLockConfig()) is None
    assert foot_lock_for(SKEL, None) is None
    assert foot_lock_for(SKEL, FootLockConfig()) is not None
