"""A filmstrip of retargeting: a small biped's walk and the same walk on a longer-legged rig.

    python -m bench.retarget_filmstrip --out docs/figures/retarget-filmstrip.png

The source is a 10-joint biped (a carrier above the hips, spine, head, two 3-joint legs); the
target has other names, legs 1.3 times as long, a twist joint halving each thigh, a toe below
each foot and a turned local frame on every joint (a non-identity bind), with the tedi_client
name map onto it. Six frames, side view (z forward, y up): source left, target right.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes

from tedi_client.records import Rig, Skeleton
from tedi_client.retarget import (
    Retarget,
    TargetRig,
    forward_kinematics,
    quat_inv,
    quat_mul,
    quat_rotate,
)

NAMES: tuple[str, ...] = ("carrier", "hips", "spine", "head", "upleg_l", "lowleg_l", "foot_l")
NAMES += ("upleg_r", "lowleg_r", "foot_r")
PARENTS = (-1, 0, 1, 2, 1, 4, 5, 1, 7, 8)
OFFSETS = np.array(
    [
        [0, 0, 0],
        [0, 90, 0],
        [0, 20, 0],
        [0, 30, 0],
        [9, -4, 0],
        [0, -42, 0],
        [0, -40, 0],
        [-9, -4, 0],
        [0, -42, 0],
        [0, -40, 0],
    ],
    dtype=np.float64,
)


def about_x(angle: np.ndarray) -> np.ndarray:
    """(...,) angles to (..., 4) quaternions (w, x, y, z) about x."""
    return np.stack([np.cos(angle / 2), np.sin(angle / 2), 0 * angle, 0 * angle], axis=-1)


def walk(n: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) root and (n, J, 4) locals: thighs swinging in antiphase, knees bending."""
    phase = 2 * np.pi * np.arange(n) / 30.0
    rot = np.tile([1.0, 0, 0, 0], (n, len(NAMES), 1))
    swing = 0.45 * np.sin(phase)
    rot[:, 4], rot[:, 7] = about_x(-swing), about_x(swing)
    rot[:, 5] = about_x(0.6 * np.maximum(0, np.sin(phase + 1.2)))
    rot[:, 8] = about_x(0.6 * np.maximum(0, np.sin(phase + 1.2 + np.pi)))
    rot[:, 2] = about_x(0.05 * np.sin(2 * phase))
    root = np.stack([0 * phase, 84 + 2 * np.cos(2 * phase), 30 * phase / np.pi], axis=-1)
    return root, rot


def target_rig() -> TargetRig:
    """The source's shape with legs x1.3, twist joints, toes and turned joint frames."""
    names = [f"T_{s}" for s in NAMES[1:]] + ["T_twist_l", "T_twist_r", "T_toe_l", "T_toe_r"]
    parents = [p - 1 for p in PARENTS[1:]] + [3, 6, 5, 8]
    bones = OFFSETS[1:] * np.array([1, 1, 1, 1.3, 1.3, 1.3, 1.3, 1.3, 1.3])[:, None]
    bones[4] /= 2  # the shin hangs from the twist joint, halfway down the thigh
    bones[7] /= 2
    parents[4], parents[7] = 9, 10
    world_bones = np.concatenate([bones, [bones[4], bones[7], [0, 0, 14], [0, 0, 14]]])
    frames = about_x(np.linspace(-1.0, 1.0, len(names)))  # every joint's bind frame turned
    rest = np.empty_like(frames)
    offsets = np.empty_like(world_bones)
    for j, p in enumerate(parents):
        rest[j] = frames[j] if p < 0 else quat_mul(quat_inv(frames[p]), frames[j])
        offsets[j] = world_bones[j] if p < 0 else quat_rotate(quat_inv(frames[p]), world_bones[j])
    return TargetRig(tuple(names), tuple(parents), offsets, root=0, rest=rest)


def draw(ax: Axes, pos: np.ndarray, rig: Rig, shift: float, color: str) -> None:
    """Stick figure of (J, 3) positions, side view (z, y), moved `shift` along z.

    Joints above the root (carriers) are left out.
    """
    for j, p in enumerate(rig.parents):
        if p >= 0 and j != rig.root and _below_root(rig, j):
            ax.plot(
                [pos[p, 2] + shift, pos[j, 2] + shift], [pos[p, 1], pos[j, 1]], color=color, lw=2
            )
    shown = [j for j in range(len(rig.parents)) if _below_root(rig, j)]
    ax.scatter(pos[shown, 2] + shift, pos[shown, 1], s=6, color=color, zorder=3)


def _below_root(rig: Rig, j: int) -> bool:
    while j >= 0 and j != rig.root:
        j = rig.parents[j]
    return j == rig.root


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/figures/retarget-filmstrip.png"))
    args = parser.parse_args()
    source = Skeleton(NAMES, PARENTS, OFFSETS, root=1, fps=30.0, frames_per_step=(1,), contacts=())
    target = target_rig()
    rt = Retarget(source, target, {s: f"T_{s}" for s in NAMES[1:]})
    root, rot = walk()
    troot, trot = rt.apply(root, rot)
    _, ps = forward_kinematics(source, root, rot)
    _, pt = forward_kinematics(target, troot, trot)
    fig, axes = plt.subplots(1, 6, figsize=(15, 4.2), sharey=True)
    for ax, k in zip(axes, np.linspace(0, len(root) - 1, 6).astype(int), strict=True):
        cs, ct = ps[k, 1, 2], pt[k, 0, 2]  # each figure centred on its own hips
        draw(ax, ps[k] - [0, 0, cs], source, shift=0.0, color="tab:blue")
        draw(ax, pt[k] - [0, 0, ct], target, shift=80.0, color="tab:orange")
        ax.axhline(0.0, color="0.6", lw=1)
        ax.set_title(f"frame {k}")
        ax.set_aspect("equal")
        ax.set_xlim(-50, 130)
        ax.set_xticks([])
    axes[0].set_ylabel("height (y)")
    fig.suptitle(f"source (blue) and retargeted target (orange, legs x1.3, scale {rt.scale:.2f})")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)


if __name__ == "__main__":
    main()
