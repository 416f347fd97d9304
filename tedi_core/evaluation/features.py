"""Per-window feature vectors of motion, for FID and diversity (docs/evaluation.md).

A motion is cut into windows of W frames (default 4 s) with a hop of W/2; each window becomes
one vector. Lengths are in skeleton sizes (Skeleton.size(), about a leg) and time in seconds, so
motions of different units and frame rates compare.

Kinetic (after AIST++ / Bailando's kinetic features): for every body joint, the window's mean
horizontal kinetic energy 0.5 (v_x^2 + v_z^2), mean vertical kinetic energy 0.5 v_y^2, and mean
acceleration magnitude |a| (unit mass, world-space velocity): 3 J' values.

Geometric (relational pose features in the spirit of Mueller et al. 2005, as AIST++ uses them):
per frame a set of yes/no relations between body parts (hand above head, feet apart, knee
bent, ...) and a few continuous ones (knee and elbow angles, distances); a window's vector is
each relation's fraction of frames (yes/no) or mean (continuous). GEOMETRIC_NAMES lists them.
"""

from __future__ import annotations

import torch
from torch import Tensor

from tedi_core.data.motion import Motion
from tedi_core.evaluation.bodyparts import BodyParts, facing

DEFAULT_WINDOW_SECONDS = 4.0

GEOMETRIC_NAMES = (
    "hand_l_above_head",
    "hand_r_above_head",
    "hand_l_above_shoulder",
    "hand_r_above_shoulder",
    "hand_l_forward",
    "hand_r_forward",
    "hands_apart",
    "feet_apart",
    "foot_l_raised",
    "foot_r_raised",
    "knee_l_bent",
    "knee_r_bent",
    "elbow_l_bent",
    "elbow_r_bent",
    "crouched",
    "foot_l_in_front",
    "foot_r_in_front",
    "knee_l_angle",
    "knee_r_angle",
    "elbow_l_angle",
    "elbow_r_angle",
    "feet_distance",
    "hands_distance",
    "root_height",
    "hand_l_height",
    "hand_r_height",
)


def window_starts(num_frames: int, window: int) -> list[int]:
    """First frames of the windows: a hop of window // 2, only whole windows."""
    hop = max(1, window // 2)
    return list(range(0, num_frames - window + 1, hop))


def window_frames(fps: float, seconds: float = DEFAULT_WINDOW_SECONDS) -> int:
    return max(4, round(seconds * fps))


def kinetic_features(motion: Motion, window: int) -> Tensor:
    """(W, 3 J') kinetic feature vectors, one per window (module docstring)."""
    skel = motion.skeleton
    pos = motion.global_positions()[:, skel.body_joints()].double() / skel.size()  # (N, J', 3)
    vel = (pos[1:] - pos[:-1]) * motion.fps  # (N-1, J', 3)
    acc = (vel[1:] - vel[:-1]) * motion.fps  # (N-2, J', 3)
    rows = []
    for s in window_starts(motion.num_frames, window):
        v = vel[s : s + window - 1]
        a = acc[s : s + window - 2]
        horizontal = 0.5 * (v[..., 0] ** 2 + v[..., 2] ** 2).mean(dim=0)  # (J',)
        vertical = 0.5 * (v[..., 1] ** 2).mean(dim=0)
        rows.append(torch.cat([horizontal, vertical, a.norm(dim=-1).mean(dim=0)]))
    return _stack(rows, 3 * len(skel.body_joints()))


def geometric_features(motion: Motion, window: int) -> Tensor:
    """(W, len(GEOMETRIC_NAMES)) relational pose feature vectors, one per window."""
    per_frame = pose_relations(motion)  # (N, F)
    rows = [per_frame[s : s + window].mean(dim=0) for s in window_starts(motion.num_frames, window)]
    return _stack(rows, len(GEOMETRIC_NAMES))


def pose_relations(motion: Motion) -> Tensor:
    """(N, len(GEOMETRIC_NAMES)) per-frame relations: 0/1 flags, then continuous values."""
    skel = motion.skeleton
    parts = BodyParts.of(skel)
    pos = motion.global_positions().double() / skel.size()  # (N, J, 3)
    fwd = facing(pos, parts)  # (N, 3)
    (hl, hr), (el, er), (sl, sr) = parts.hands, parts.elbows, parts.shoulders
    (pl, pr), (kl, kr), (al, ar) = parts.hips, parts.knees, parts.ankles
    y = pos[..., 1]
    root = pos[:, parts.root]
    foot_floor = torch.minimum(y[:, al], y[:, ar]).quantile(0.05)  # the clip's ground
    leg = float(
        (pos[:, pl] - pos[:, kl]).norm(dim=-1).median()
        + (pos[:, kl] - pos[:, al]).norm(dim=-1).median()
    )
    knees = (_angle(pos, pl, kl, al), _angle(pos, pr, kr, ar))
    elbows = (_angle(pos, sl, el, hl), _angle(pos, sr, er, hr))
    hands_dist = (pos[:, hl] - pos[:, hr]).norm(dim=-1)
    feet_dist = (pos[:, al] - pos[:, ar])[:, [0, 2]].norm(dim=-1)
    step = ((pos[:, al] - pos[:, ar]) * fwd).sum(dim=-1)  # left foot ahead of the right
    flags = [
        y[:, hl] > y[:, parts.head],
        y[:, hr] > y[:, parts.head],
        y[:, hl] > y[:, sl],
        y[:, hr] > y[:, sr],
        ((pos[:, hl] - root) * fwd).sum(dim=-1) > 0.3,
        ((pos[:, hr] - root) * fwd).sum(dim=-1) > 0.3,
        hands_dist > 0.8,
        feet_dist > 0.35,
        y[:, al] > foot_floor + 0.1,
        y[:, ar] > foot_floor + 0.1,
        knees[0] < 150.0,
        knees[1] < 150.0,
        elbows[0] < 120.0,
        elbows[1] < 120.0,
        root[:, 1] - foot_floor < 0.8 * leg,
        step > 0.2,
        step < -0.2,
    ]
    values = [
        knees[0] / 180.0,
        knees[1] / 180.0,
        elbows[0] / 180.0,
        elbows[1] / 180.0,
        feet_dist,
        hands_dist,
        root[:, 1] - foot_floor,
        y[:, hl] - y[:, parts.head],
        y[:, hr] - y[:, parts.head],
    ]
    return torch.stack([f.double() for f in flags] + values, dim=-1)


def _angle(pos: Tensor, a: int, b: int, c: int) -> Tensor:
    """(N,) angle at joint b between the bones to a and to c, in degrees."""
    u = pos[:, a] - pos[:, b]
    v = pos[:, c] - pos[:, b]
    cos = (u * v).sum(dim=-1) / (u.norm(dim=-1) * v.norm(dim=-1)).clamp_min(1e-9)
    return torch.rad2deg(torch.arccos(cos.clamp(-1.0, 1.0)))


def _stack(rows: list[Tensor], dim: int) -> Tensor:
    return torch.stack(rows) if rows else torch.zeros(0, dim, dtype=torch.float64)
