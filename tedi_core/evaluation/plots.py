"""The report's plots: collapse curves of every method, jerk around the seams, and root paths
seen from above (the response benchmark's turns and stops)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from tedi_core.data.motion import Motion
from tedi_core.data.skeleton import Skeleton
from tedi_core.evaluation import scores
from tedi_core.evaluation.metrics import jerk

if TYPE_CHECKING:
    from tedi_core.evaluation.report import Run

SEAM_SPAN = 15  # frames either side of a seam in the seam plot


def _pyplot():  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def collapse_plot(runs: Sequence[Run], ref: scores.Reference, path: Path) -> None:
    """Speed and window-variance ratios over time (mean over seeds), reference line at 1."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    for run in runs:
        speed, variance = scores.collapse_ratios(run.motions, ref)
        for ax, curve in zip(axes, (speed, variance), strict=True):
            minutes = (torch.arange(curve.numel()) + 0.5) * scores.COLLAPSE_WINDOW / ref.fps / 60
            ax.plot(minutes, curve, lw=1.2, label=run.method.name)
    for ax, what in zip(axes, ("joint speed", "window variance"), strict=True):
        ax.axhline(1.0, color="k", lw=0.8, ls="--")
        ax.axhline(0.5, color="tab:red", lw=0.8, ls=":")
        ax.set_ylabel(f"{what} / real median")
        ax.set_yscale("log")
    fig.legend(*axes[0].get_legend_handles_labels(), loc="lower center", ncol=3, fontsize=7)
    axes[1].set_xlabel("minutes into the stream")
    fig.suptitle("Collapse curves (60-frame windows, mean of seeds); dotted: half the real median")
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.savefig(path, dpi=90)
    plt.close(fig)


def seam_plot(runs: Sequence[Run], seams: Sequence[int], ref: scores.Reference, path: Path) -> None:
    """Mean jerk curve aligned on the outpainting seams, for every method."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 4))
    offsets = torch.arange(-SEAM_SPAN, SEAM_SPAN)
    for run in runs:
        rows = []
        for motion in run.motions:
            j = jerk(motion).double()
            rows += [
                j[t + offsets] for t in seams if t - SEAM_SPAN >= 0 and t + SEAM_SPAN <= j.numel()
            ]
        if rows:
            ax.plot(offsets, torch.stack(rows).mean(dim=0), lw=1.2, label=run.method.name)
    ax.axhline(ref.jerk_mean, color="k", lw=0.8, ls="--", label="real mean jerk")
    ax.axhline(ref.jerk_p95, color="tab:red", lw=0.8, ls=":", label="real 95th percentile")
    ax.axvline(0, color="0.6", lw=0.8)
    ax.set_xlabel("jerk frame relative to a seam (frame i spans frames i..i+3)")
    ax.set_ylabel("mean jerk, sizes/s^3")
    ax.set_yscale("log")
    ax.legend(fontsize=7)
    ax.set_title("Jerk around the outpainting seams (every K/2 frames), mean over seams and seeds")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def path_plot(
    paths: Sequence[tuple[str, Motion]],
    request: int,
    path: Path,
    every: int = 5,
    reach: float = 3.0,
) -> None:
    """Top-down root paths of `paths` (title, motion), one panel each: the path before frame
    `request` grey, after it black, with the hips' facing drawn every `every` frames (blue
    after the request) and the request marked (a red dot); each panel `reach` sizes around
    the request."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(paths), figsize=(3.2 * len(paths), 3.4), squeeze=False)
    for ax, (title, motion) in zip(axes.flat, paths, strict=True):
        pos = motion.global_positions().double()
        skel = motion.skeleton
        left, _, right, _ = skel.foot_joints()
        hips = [_hip(skel, j) for j in (left, right)]
        xz = pos[:, skel.root][:, [0, 2]] / skel.size()
        ax.plot(xz[: request + 1, 0], xz[: request + 1, 1], color="0.6", lw=1)
        ax.plot(xz[request:, 0], xz[request:, 1], color="k", lw=1)
        for f in range(0, motion.num_frames, every):
            line = pos[f, hips[0], [0, 2]] - pos[f, hips[1], [0, 2]]
            forward = torch.stack([-line[1], line[0]]) / line.norm() * 0.25
            color = "tab:blue" if f >= request else "0.6"
            ax.arrow(*xz[f].tolist(), *forward.tolist(), color=color, width=0.005)
        ax.plot(*xz[request].tolist(), "o", color="tab:red", ms=4)
        cx, cz = xz[request].tolist()
        ax.set_xlim(cx - reach, cx + reach)
        ax.set_ylim(cz - reach, cz + reach)
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("x (sizes)", fontsize=8)
        ax.set_ylabel("z (sizes)", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _hip(skeleton: Skeleton, heel: int) -> int:
    """The joint below the root on the way down to `heel`."""
    joint = heel
    while skeleton.parents[joint] not in (skeleton.root, -1):
        joint = skeleton.parents[joint]
    return joint
