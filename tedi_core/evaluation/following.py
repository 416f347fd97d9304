"""How well a model follows guides and trajectories (inpainting.py), from a primer.

Guides: a clip of another action scheduled at frame GUIDE_AT after the primer; reported are
the root-relative joint error at the guide's frames (sizes), and the largest per-frame jerk in
the 10 frames into the guide (to compare with the real data's 95th percentile, `real_jerk_p95`).
Trajectory: a requested path (`circle_path`, at walking speed) from frame PATH_AT; reported
are the mean and max distance between the requested and generated root path, and the same for
the path's shape alone. bench/control.py writes the report.
"""

from __future__ import annotations

import torch
from torch import Tensor

from tedi_core.data.dataset import Corpus
from tedi_core.data.features import decode_motion
from tedi_core.data.motion import Motion
from tedi_core.data.primer import Primer
from tedi_core.evaluation.metrics import jerk
from tedi_core.model.checkpoint import TediModel
from tedi_core.sampling.generate import generate_motion
from tedi_core.sampling.inpainting import Guide, Trajectory

GUIDE_AT = 150  # the guide's first frame after the primer
INTO_GUIDE = 10  # frames before the guide whose peak jerk is reported
PATH_AT = 60  # the path's first frame after the primer
PATH_FRAMES = 240
PATH_RADIUS = 2.0  # sizes (about 2 m)
PATH_SPEED = 1.2  # sizes/s (about 1.2 m/s, a walk)


def relative_positions(motion: Motion) -> Tensor:
    """(N, J', 3) body joint positions relative to the root, in skeleton sizes."""
    body = motion.skeleton.body_joints()
    return (
        motion.global_positions()[:, body] - motion.root_positions[:, None]
    ) / motion.skeleton.size()


def real_jerk_p95(corpus: Corpus) -> float:
    """The 95th percentile of per-frame jerk over every third real clip (sizes/s^3)."""
    values = [
        jerk(decode_motion(f.double(), corpus.skeleton, corpus.fps))
        for f in corpus.features[::3]
        if f.shape[0] > 10
    ]
    return float(torch.quantile(torch.cat(values).double(), 0.95))


def guide_run(model: TediModel, primer: Primer, guide: Primer, seed: int) -> dict[str, float]:
    """The guide clip's features scheduled at GUIDE_AT after `primer`: joint error and jerk."""
    length = guide.features.shape[0]
    motion = generate_motion(
        model, GUIDE_AT + length + 30, seed, primer, guides=[Guide(guide.features, GUIDE_AT)]
    )
    target = decode_motion(guide.features.double(), model.skeleton, model.config.fps)
    got = relative_positions(motion)[GUIDE_AT : GUIDE_AT + length]
    err = (got - relative_positions(target)).norm(dim=-1)
    j = jerk(motion)
    return {
        "joint_error_mean": float(err.mean()),
        "joint_error_outside_margin": float(err[5:].mean()),
        "peak_jerk_into_guide": float(j[GUIDE_AT - INTO_GUIDE : GUIDE_AT].max()),
        "frames": length,
    }


def circle_path(start_xz: Tensor, size: float, fps: float, frames: int) -> Tensor:
    """(frames, 2) float64 ground positions along a circle of PATH_RADIUS at PATH_SPEED, from
    `start_xz` with the centre to its +x side; `size` the skeleton's, `fps` the path's."""
    radius = PATH_RADIUS * size
    speed = PATH_SPEED * size / fps
    angles = torch.arange(frames, dtype=torch.float64) * speed / radius
    centre = start_xz.double() + torch.tensor([radius, 0.0], dtype=torch.float64)
    return centre - radius * torch.stack([angles.cos(), -angles.sin()], dim=-1)


def trajectory_run(model: TediModel, primer: Primer, seed: int) -> dict[str, float]:
    """A circle_path from PATH_AT after `primer`: how far the root strays from it."""
    fps, n, length = model.config.fps, PATH_AT, PATH_FRAMES
    size = model.skeleton.size()
    xz = circle_path(primer.end_xz, size, fps, length)
    motion = generate_motion(model, n + length, seed, primer, trajectory=Trajectory(n, xz.float()))
    got = motion.root_positions[n:, [0, 2]]
    dist = (got - xz).norm(dim=-1) / size
    # the shape alone: the generated path moved to start where the requested one does (the
    # stream walks on from the primer for n frames before the path begins; see the model card)
    shape = (got - got[0] + xz[0] - xz).norm(dim=-1) / size
    return {
        "path_error_mean": float(dist.mean()),
        "path_error_max": float(dist.max()),
        "shape_error_mean": float(shape.mean()),
        "shape_error_max": float(shape.max()),
        "offset_at_start": float(dist[0]),
        "path_length": float(PATH_SPEED * size / fps * length / size),
        "frames": length,
    }
