"""`tedi-eval`: score generated motion against real motion, or regenerate the whole report.

    tedi-eval metrics --generated OUT.bvh --reference ../shared/data/bandai-namco --json
    tedi-eval report --data ../shared/data/bandai-namco --out docs \\
        --outpaint runs/eval-outpaint/model.pt --ablation runs/eval-staircase/model.pt

Metric definitions: docs/evaluation.md.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import torch
from tqdm import tqdm

from tedi_core.bvh import BvhError, read_bvh
from tedi_core.evaluation import scores
from tedi_core.motion import Motion
from tedi_core.skeleton import SkeletonError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tedi-eval",
        description="Evaluate generated motion: FID (kinetic, geometric), diversity, foot "
        "skating, jerk and peak jerk at transitions, collapse curves. Definitions: "
        "docs/evaluation.md.",
    )
    commands = parser.add_subparsers(dest="command", required=True)
    metrics = commands.add_parser(
        "metrics", help="score BVH files against a folder of real BVH files"
    )
    metrics.add_argument("--generated", required=True, help="a BVH file or a folder of them")
    metrics.add_argument("--reference", required=True, help="folder of real BVH files (recursive)")
    metrics.add_argument(
        "--transitions",
        default="",
        help="comma-separated frame numbers (seams, guide starts) for PJ and AUJ",
    )
    metrics.add_argument(
        "--guide",
        action="append",
        default=[],
        metavar="CLIP.bvh@FRAME",
        help="a guide clip the generated motion was asked to perform from FRAME: adds its "
        "joint error and the peak jerk into it (repeatable)",
    )
    metrics.add_argument(
        "--window-seconds", type=float, default=4.0, help="feature window (default 4 s)"
    )
    metrics.add_argument("--json", action="store_true", help="print JSON instead of a table")
    report = commands.add_parser(
        "report", help="generate every method, score it, write evaluation.md and its plots"
    )
    report.add_argument("--data", required=True, help="the training data folder (Bandai Namco)")
    report.add_argument("--out", default="docs", help="docs folder (default docs)")
    report.add_argument("--tedi", help="TEDi checkpoint (default: the bundled model)")
    report.add_argument("--outpaint", required=True, help="fixed-window (DDPM) checkpoint")
    report.add_argument("--ablation", required=True, help="staircase-only TEDi checkpoint")
    report.add_argument("--minutes", type=float, default=5.0, help="per stream (default 5)")
    report.add_argument("--seeds", type=int, default=3, help="streams per method (default 3)")
    report.add_argument("--threads", type=int, help="torch CPU threads (default: torch's)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        if args.command == "metrics":
            return _metrics(args)
        return _report(args)
    except (OSError, BvhError, SkeletonError, ValueError) as exc:
        print(f"tedi-eval: error: {exc}", file=sys.stderr)
        return 2


def _metrics(args: argparse.Namespace) -> int:
    generated = _read_motions(Path(args.generated), "generated")
    reference = _read_motions(Path(args.reference), "reference")
    names = reference[0].skeleton.names
    for m in generated:
        if m.skeleton.names != names:
            raise SkeletonError("generated and reference motions have different skeletons")
    fps = reference[0].fps
    reference = [m.resample(fps) for m in reference]
    generated = [m.resample(fps) for m in generated]
    ref = scores.Reference.build(reference, args.window_seconds)
    transitions = [int(t) for t in args.transitions.split(",") if t.strip()]
    row = scores.score(generated, ref, transitions)
    for spec in args.guide:
        clip, at = _guide(spec, fps)
        errors = [scores.guide_error(m, clip, at) for m in generated]
        name = Path(spec.rsplit("@", 1)[0]).stem
        for key in ("joint_error", "pj_into_guide"):
            row[f"guide_{name}_{key}"] = sum(e[key] for e in errors) / len(errors)
    if args.json:
        print(json.dumps({"metrics": row, "reference": ref.lines()}, indent=2))
    else:
        width = max(len(k) for k in row)
        for key, value in row.items():
            print(f"{key:<{width}}  {value:.4g}")
    return 0 if all(math.isfinite(v) for v in row.values()) else 1


def _report(args: argparse.Namespace) -> int:
    from tedi_core.evaluation.report import run_report

    if args.threads:
        torch.set_num_threads(args.threads)
    checkpoints = {"tedi": args.tedi, "outpaint": args.outpaint, "ablation": args.ablation}
    report = run_report(args.data, Path(args.out), checkpoints, args.minutes, args.seeds)
    print(f"wrote {Path(args.out) / 'evaluation.md'} in {report['wall_seconds'] / 60:.1f} min")
    return 0


def _read_motions(path: Path, what: str) -> list[Motion]:
    files = [path] if path.is_file() else sorted(path.rglob("*.bvh"))
    if not files:
        raise ValueError(f"no .bvh files in the {what} path {path}")
    out = []
    for f in tqdm(files, desc=f"reading {what}", unit="file", file=sys.stderr, leave=False):
        out.append(Motion.from_bvh(read_bvh(f)))
    return out


def _guide(spec: str, fps: float) -> tuple[Motion, int]:
    path, sep, frame = spec.rpartition("@")
    if not sep or not frame.strip().isdigit():
        raise ValueError(f"--guide must be CLIP.bvh@FRAME, got {spec!r}")
    return Motion.from_bvh(read_bvh(path)).resample(fps), int(frame)
