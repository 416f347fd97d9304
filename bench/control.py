"""How well a model follows guides and trajectories.

Guides: a walking primer, then a clip of another action scheduled at frame n; reported are the
root-relative joint error at the guide's frames (sizes), and the largest per-frame jerk in the
10 frames into the guide against the real data's 95th percentile of per-frame jerk.
Trajectory: a walking primer, then a requested path (a quarter circle at walking speed);
reported are the mean and max distance between the requested and generated root path.

    python bench/control.py --checkpoint runs/default/model.pt --data ../shared/data/bandai-namco

The runs are tedi_core/evaluation/following.py's; this script parses, runs and writes them.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from tedi_core.data.bvh import read_bvh
from tedi_core.data.dataset import load_corpus
from tedi_core.data.primer import primer_from_bvh
from tedi_core.evaluation.following import guide_run, real_jerk_p95, trajectory_run
from tedi_core.evaluation.output import write_json
from tedi_core.model.checkpoint import load_model

PRIMER = "dataset-2_walk_normal_001.bvh"
GUIDES = [
    "dataset-1_bow_active_001.bvh",
    "dataset-2_wave-both-hands_normal_001.bvh",
    "dataset-1_kick_normal_001.bvh",
]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint")
    parser.add_argument("--data", required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json")
    args = parser.parse_args()
    model = load_model(args.checkpoint)
    fps = model.config.fps
    files = {p.name: p for p in Path(args.data).rglob("*.bvh")}
    primer = primer_from_bvh(read_bvh(files[PRIMER]), model.skeleton, fps)
    guides = {
        g: guide_run(
            model, primer, primer_from_bvh(read_bvh(files[g]), model.skeleton, fps), args.seed
        )
        for g in GUIDES
        if g in files
    }
    report = {
        "units": "skeleton sizes (about a leg, ~1 m); jerk in sizes/s^3",
        "real_jerk_p95": real_jerk_p95(load_corpus(args.data, fps=fps, progress=False)),
        "guides": guides,
        "trajectory": trajectory_run(model, primer, args.seed),
    }
    write_json(report, args.json)
    return 0 if all(math.isfinite(v["joint_error_mean"]) for v in guides.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
