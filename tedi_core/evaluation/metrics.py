"""Motion statistics that tell a living stream from a frozen or skating one.

All lengths are in skeleton sizes (Skeleton.size(), about a leg) so figures compare across
units and skeletons; speeds are per second.
"""

from __future__ import annotations

import torch
from torch import Tensor

from tedi_core.data.contacts import ContactThresholds
from tedi_core.data.motion import Motion, root_relative_speed

__all__ = ["foot_skate", "jerk", "root_relative_speed", "summary", "window_variance"]


def jerk(motion: Motion) -> Tensor:
    """(N-3,) mean jerk magnitude of the root-relative body joints per frame, sizes per s^3.

    Frame i's value is the third difference over frames i..i+3 times fps^3: a transition that
    snaps shows as a spike.
    """
    skel = motion.skeleton
    body = [j for j in skel.body_joints() if j != skel.root]
    rel = (motion.global_positions()[:, body] - motion.root_positions[:, None, :]) / skel.size()
    third = rel[3:] - 3 * rel[2:-1] + 3 * rel[1:-2] - rel[:-3]  # (N-3, J', 3)
    return third.norm(dim=-1).mean(dim=-1) * motion.fps**3


def window_variance(motion: Motion, window: int = 60) -> Tensor:
    """(W,) variance over time of root-relative body joint positions in each `window` frames.

    The paper's collapse measure, taken relative to the joint that carries the root motion and
    without the static joints above it, in squared skeleton sizes (mean over joints and axes).
    """
    skel = motion.skeleton
    body = [j for j in skel.body_joints() if j != skel.root]
    rel = (motion.global_positions()[:, body] - motion.root_positions[:, None, :]) / skel.size()
    n = (rel.shape[0] // window) * window
    chunks = rel[:n].reshape(-1, window, len(body), 3)  # (W, window, J', 3)
    return chunks.var(dim=1, unbiased=False).mean(dim=(1, 2))


SKATE_HEIGHT = 0.03  # a foot within this many sizes of its resting height is on the ground
SKATE_SPEED = 0.2  # sizes per second (about 20 cm/s): faster than this on the ground is a slide


def foot_skate(motion: Motion, thresholds: ContactThresholds | None = None) -> float:
    """Skating ratio: the fraction of on-ground foot frames where the foot slides.

    A foot joint (heel or toe) is on the ground on a frame when it is within SKATE_HEIGHT
    sizes of its resting height (the robust low percentile of tedi_core/data/contacts.py) on
    that frame and the next; it slides when its horizontal speed exceeds SKATE_SPEED sizes per
    second. Real capture sets the reference (lower is better).
    """
    th = thresholds or ContactThresholds()
    skel = motion.skeleton
    pos = motion.global_positions()[:, list(skel.foot_joints())]  # (N, 4, 3)
    size = skel.size()
    height = pos[..., 1].double()
    rest = torch.quantile(height, th.rest_percentile / 100, dim=0).clamp(max=th.rest_cap * size)
    near = height < rest + SKATE_HEIGHT * size
    ground = near[1:] & near[:-1]  # (N-1, 4)
    speed = (pos[1:, :, [0, 2]] - pos[:-1, :, [0, 2]]).norm(dim=-1) * motion.fps / size
    if not bool(ground.any()):
        return 0.0
    return float((speed[ground] > SKATE_SPEED).double().mean())


def summary(motion: Motion, window_seconds: float = 10.0) -> dict[str, object]:
    """Sanity figures of a clip: NaN, root height range, joint speed per window, foot skate."""
    finite = bool(
        torch.isfinite(motion.rotations).all() and torch.isfinite(motion.root_positions).all()
    )
    speed = root_relative_speed(motion) if finite and motion.num_frames > 1 else torch.zeros(0)
    per = max(1, round(window_seconds * motion.fps))
    windows = [float(speed[i : i + per].mean()) for i in range(0, speed.numel(), per)]
    height = motion.root_positions[:, 1]
    return {
        "frames": motion.num_frames,
        "seconds": round(motion.num_frames / motion.fps, 2),
        "finite": finite,
        "root_height_min": float(height.min()) if finite else None,
        "root_height_max": float(height.max()) if finite else None,
        "joint_speed_mean": float(speed.mean()) if speed.numel() else 0.0,
        "joint_speed_per_window": [round(w, 4) for w in windows],
        "window_seconds": window_seconds,
        "foot_skate": foot_skate(motion) if finite else None,
    }
