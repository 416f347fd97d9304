"""How well a model follows guides and trajectories (issue 4's figures).

Guides: a walking primer, then a clip of another action scheduled at frame n; reported are the
root-relative joint error at the guide's frames (sizes), and the largest per-frame jerk in the
10 frames into the guide against the real data's 95th percentile of per-frame jerk.
Trajectory: a walking primer, then a requested path (a quarter circle at walking speed);
reported are the mean and max distance between the requested and generated root path.

    python bench/control.py --checkpoint runs/default/model.pt --data ../shared/data/bandai-namco
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import torch

from tedi_core.data.bvh import read_bvh
from tedi_core.data.dataset import load_corpus
from tedi_core.data.features import decode_motion
from tedi_core.data.motion import Motion
from tedi_core.data.primer import Primer, primer_from_bvh
from tedi_core.evaluation.metrics import jerk
from tedi_core.evaluation.output import write_json
from tedi_core.model.checkpoint import TediModel, load_model
from tedi_core.sampling.generate import generate_motion
from tedi_core.sampling.inpainting import Guide, Trajectory

PRIMER = "dataset-2_walk_normal_001.bvh"
GUIDES = [
    "dataset-1_bow_active_001.bvh",
    "dataset-2_wave-both-hands_normal_001.bvh",
    "dataset-1_kick_normal_001.bvh",
]
START = 150


def rel_positions(motion: Motion) -> torch.Tensor:
    body = motion.skeleton.body_joints()
    return (
        motion.global_positions()[:, body] - motion.root_positions[:, None]
    ) / motion.skeleton.size()


def real_jerk_p95(data: str, fps: float) -> float:
    corpus = load_corpus(data, fps=fps, progress=False)
    values = [
        jerk(decode_motion(f.double(), corpus.skeleton, fps))
        for f in corpus.features[::3]
        if f.shape[0] > 10
    ]
    return float(torch.quantile(torch.cat(values).double(), 0.95))


def guide_run(model: TediModel, primer: Primer, clip: Path, seed: int) -> dict[str, float]:
    guide = primer_from_bvh(read_bvh(clip), model.skeleton, model.config.fps)
    length = guide.features.shape[0]
    motion = generate_motion(
        model, START + length + 30, seed, primer, guides=[Guide(guide.features, START)]
    )
    target = decode_motion(guide.features.double(), model.skeleton, model.config.fps)
    err = (rel_positions(motion)[START : START + length] - rel_positions(target)).norm(dim=-1)
    j = jerk(motion)
    return {
        "joint_error_mean": float(err.mean()),
        "joint_error_outside_margin": float(err[5:].mean()),
        "peak_jerk_into_guide": float(j[START - 10 : START].max()),
        "frames": length,
    }


def trajectory_run(model: TediModel, primer: Primer, seed: int) -> dict[str, float]:
    fps, n, length = model.config.fps, 60, 240
    radius = 2.0 * model.skeleton.size()  # about 2 m
    speed = 1.2 * model.skeleton.size() / fps  # about 1.2 m/s
    angles = torch.arange(length, dtype=torch.float64) * speed / radius
    start_xz = primer.end_xz.double()
    centre = start_xz + torch.tensor([radius, 0.0], dtype=torch.float64)
    xz = centre - radius * torch.stack([angles.cos(), -angles.sin()], dim=-1)
    motion = generate_motion(model, n + length, seed, primer, trajectory=Trajectory(n, xz.float()))
    got = motion.root_positions[n:, [0, 2]]
    dist = (got - xz).norm(dim=-1) / model.skeleton.size()
    # the shape alone: the generated path moved to start where the requested one does (the
    # stream walks on from the primer for n frames before the path begins; see the model card)
    shape = (got - got[0] + xz[0] - xz).norm(dim=-1) / model.skeleton.size()
    return {
        "path_error_mean": float(dist.mean()),
        "path_error_max": float(dist.max()),
        "shape_error_mean": float(shape.mean()),
        "shape_error_max": float(shape.max()),
        "offset_at_start": float(dist[0]),
        "path_length": float(speed * length / model.skeleton.size()),
        "frames": length,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint")
    parser.add_argument("--data", required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json")
    args = parser.parse_args()
    model = load_model(args.checkpoint)
    files = {p.name: p for p in Path(args.data).rglob("*.bvh")}
    primer = primer_from_bvh(read_bvh(files[PRIMER]), model.skeleton, model.config.fps)
    report = {
        "units": "skeleton sizes (about a leg, ~1 m); jerk in sizes/s^3",
        "real_jerk_p95": real_jerk_p95(args.data, model.config.fps),
        "guides": {g: guide_run(model, primer, files[g], args.seed) for g in GUIDES if g in files},
        "trajectory": trajectory_run(model, primer, args.seed),
    }
    write_json(report, args.json)
    return 0 if all(math.isfinite(v["joint_error_mean"]) for v in report["guides"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
