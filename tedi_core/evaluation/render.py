"""Filmstrips: a motion drawn as stick figures side by side, to look at what a model makes.

Each panel is one frame seen from the side of its travel (the horizontal axis is the direction
from the first to the last root position; X when the character stays in place), Y up, centred
on the root so a walking character stays in view; the distance travelled is printed under it.
"""

from __future__ import annotations

import os

import torch

from tedi_core.data.motion import Motion


def filmstrip(
    motion: Motion,
    path: str | os.PathLike[str],
    panels: int = 10,
    rows: int = 1,
    title: str | None = None,
) -> None:
    """Write a PNG of `panels` evenly spaced frames (in `rows` rows) of `motion`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pos = motion.global_positions().double()  # (N, J, 3)
    n = motion.num_frames
    frames = torch.linspace(0, n - 1, panels).round().long().tolist()
    parents = motion.skeleton.parents
    body = set(motion.skeleton.body_joints())
    size = motion.skeleton.size()
    cols = -(-panels // rows)
    fig, axes = plt.subplots(rows, cols, figsize=(1.6 * cols, 3.2 * rows), squeeze=False)
    start = pos[0, motion.skeleton.root]
    travel = pos[-1, motion.skeleton.root, [0, 2]] - start[[0, 2]]
    far = float(travel.norm()) > 0.5 * size
    axis = travel / travel.norm() if far else travel.new_tensor([1.0, 0.0])
    for ax, f in zip(axes.flat, frames, strict=False):
        p = pos[f]
        root = p[motion.skeleton.root]
        for j, parent in enumerate(parents):
            if parent >= 0 and j in body and parent in body:
                xs = [float((p[k, [0, 2]] - root[[0, 2]]) @ axis) for k in (parent, j)]
                ys = [float(p[parent, 1]), float(p[j, 1])]
                ax.plot(
                    xs,
                    ys,
                    color="tab:blue" if "L" in motion.skeleton.names[j][-2:] else "k",
                    lw=1.5,
                )
        ax.axhline(0.0, color="0.6", lw=0.8)
        ax.set_xlim(-0.8 * size, 0.8 * size)
        ax.set_ylim(-0.05 * size, 1.9 * size)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        travelled = float((root[[0, 2]] - start[[0, 2]]).norm())
        ax.set_title(f"{f / motion.fps:.1f} s", fontsize=8)
        ax.set_xlabel(f"{travelled / size:.1f} sizes", fontsize=7)
    for ax in list(axes.flat)[len(frames) :]:
        ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
