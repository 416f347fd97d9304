"""`tedi-eval`: score generated motion against real motion, or regenerate the whole report.

    tedi-eval metrics --generated OUT.bvh --reference ../shared/data/bandai-namco --json
    tedi-eval report --data ../shared/data/bandai-namco --out docs \\
        --outpaint runs/eval-outpaint/model.pt --ablation runs/eval-staircase/model.pt
    tedi-eval classifier --data ../shared/data/bandai-namco
    tedi-eval classify --data ../shared/data/bandai-namco --generated OUT.bvh --action walk

Metric definitions: docs/evaluation.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from tedi_core.cli import add_version
from tedi_core.data.bvh import BvhError, read_bvh
from tedi_core.data.features import decode_motion
from tedi_core.data.motion import Motion
from tedi_core.data.skeleton import Skeleton, SkeletonError
from tedi_core.evaluation import classifier, scores
from tedi_core.evaluation.classifier import ClassifierConfig


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tedi-eval",
        description="Evaluate generated motion: FID (kinetic, geometric), diversity, foot "
        "skating, jerk and peak jerk at transitions, collapse curves, and the action and style "
        "a classifier trained on the real data recognises. Definitions: docs/evaluation.md.",
    )
    add_version(parser)
    commands = parser.add_subparsers(dest="command", required=True)
    metrics = commands.add_parser(
        "metrics",
        help="score BVH files against a folder of real BVH files",
        description="Score generated BVH files against real ones (docs/evaluation.md, "
        "'Metric definitions'). A figure the motions are too short or too unequal for is left "
        "out (null in JSON, with the reason under 'unscored'); a motion whose joints barely "
        "move (mean joint speed under 5 %% of the reference's) is reported FROZEN. Exit codes: "
        "0 scored, 1 scored and frozen, 2 bad input (a message says what).",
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
    _add_classifier_commands(commands)
    return parser


def _add_classifier_commands(commands: argparse._SubParsersAction) -> None:
    defaults = ClassifierConfig()
    trained = (
        f"The classifier sees {defaults.window}-frame windows (2 s at 30 fps) of the data's "
        "clips; it is trained on the --data folder's training files, selected on its validation "
        "files (the "
        "generative model's split), once, and cached in $TEDI_CACHE_DIR (default "
        "~/.cache/tedi-stream). Definition: tedi_core/evaluation/classifier.py."
    )
    classifier = commands.add_parser(
        "classifier",
        help="the action and style classifier's accuracy on real validation windows",
        description="Train (or read from the cache) the action and style classifier and print "
        "its top-1 accuracy on the validation files' windows, per action with the action it "
        f"is most confused with. {trained}",
    )
    classify = commands.add_parser(
        "classify",
        help="the actions and styles the classifier recognises in generated motion",
        description="Per file, the share of windows the classifier gives each action and "
        "style; with --action/--style, the share of windows that are the requested label, "
        f"beside the classifier's accuracy on real validation windows. {trained}",
    )
    for sub in (classifier, classify):
        sub.add_argument("--data", required=True, help="the real data folder (Bandai Namco)")
        sub.add_argument(
            "--steps",
            type=int,
            default=defaults.steps,
            help=f"training steps when no classifier is cached yet (default {defaults.steps}; "
            "each value is cached apart)",
        )
        sub.add_argument("--threads", type=int, help="torch CPU threads (default: torch's)")
        sub.add_argument("--json", action="store_true", help="print JSON instead of a table")
    classify.add_argument(
        "--generated",
        required=True,
        help="a .bvh file, a tedi-generate .npz file, or a folder of them (recursive)",
    )
    classify.add_argument(
        "--action", help="the action the motion was asked to perform (a name of the data's)"
    )
    classify.add_argument("--style", help="the style it was asked to perform")
    classify.add_argument(
        "--hop",
        type=int,
        default=defaults.hop,
        help=f"frames between windows (default {defaults.hop})",
    )


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        if args.command == "metrics":
            return _metrics(args)
        if args.command in ("classifier", "classify"):
            return _classifier(args)
        return _report(args)
    except (OSError, BvhError, SkeletonError, ValueError) as exc:
        print(f"tedi-eval: error: {exc}", file=sys.stderr)
        return 2


def _metrics(args: argparse.Namespace) -> int:
    reference = _read_motions(Path(args.reference), "reference")
    skeleton = reference[0].skeleton
    # the reference's root, not one found in the data: a frozen clip moves no joint at all
    generated = _read_motions(Path(args.generated), "generated", skeleton)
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
    frozen = scores.is_frozen(row)
    missing = scores.unscored(row, generated, ref)
    if args.json:
        figures = {k: (v if math.isfinite(v) else None) for k, v in row.items()}
        out = {"metrics": figures, "frozen": frozen, "unscored": missing, "reference": ref.lines()}
        print(json.dumps(out, indent=2))
    else:
        width = max(len(k) for k in row)
        for key, value in row.items():
            print(f"{key:<{width}}  {value:.4g}" if math.isfinite(value) else f"{key:<{width}}  -")
        for key, why in missing.items():
            print(f"{key}: not scored, {why}")
    if frozen:
        print(
            f"FROZEN: the generated joints move at {row['speed_ratio_mean']:.1%} of the "
            "reference's mean speed",
            file=sys.stderr,
        )
    return 1 if frozen else 0


def _report(args: argparse.Namespace) -> int:
    from tedi_core.evaluation.report import run_report

    if args.threads:
        torch.set_num_threads(args.threads)
    checkpoints = {"tedi": args.tedi, "outpaint": args.outpaint, "ablation": args.ablation}
    report = run_report(args.data, Path(args.out), checkpoints, args.minutes, args.seeds)
    print(f"wrote {Path(args.out) / 'evaluation.md'} in {report['wall_seconds'] / 60:.1f} min")
    return 0


def _classifier(args: argparse.Namespace) -> int:
    if args.threads:
        torch.set_num_threads(args.threads)
    config = dataclasses.replace(ClassifierConfig(), steps=args.steps)
    clf = classifier.cached_classifier(args.data, config)
    real = clf.report
    if args.command == "classifier":
        print(json.dumps(real, indent=2) if args.json else "\n".join(_report_lines(real)))
        return 0
    rows = [_classify_file(clf, f, args) for f in _generated_files(Path(args.generated))]
    if args.json:
        summary = {k: real[k] for k in ("action_accuracy", "style_accuracy", "windows")}
        print(json.dumps({"files": rows, "real": summary}, indent=2))
        return 0
    print(
        f"real validation windows: action {real['action_accuracy']:.3f}, "
        f"style {real['style_accuracy']:.3f}"
    )
    for row in rows:
        print(f"{row['file']}: {row['windows']} windows")
        for kind in ("action", "style"):
            shares = ", ".join(f"{n} {v:.2f}" for n, v in list(row["shares"][kind].items())[:5])
            accuracy = row.get(f"{kind}_accuracy")
            wanted = "" if accuracy is None else f"  [{row[kind]}: {accuracy:.3f}]"
            print(f"  {kind}: {shares}{wanted}")
    return 0


def _classify_file(
    clf: classifier.MotionClassifier, path: Path, args: argparse.Namespace
) -> dict[str, Any]:
    if path.suffix.lower() == ".npz":
        with np.load(path) as data:
            features = torch.from_numpy(data["features"]).double()
            motion = decode_motion(features, clf.skeleton, float(data["fps"]))
    else:
        motion = Motion.from_bvh(read_bvh(path), clf.skeleton.root)
    found = clf.classify(motion, args.hop)
    row: dict[str, Any] = {"file": str(path), "windows": len(found.starts)}
    row["shares"] = classifier.label_shares(clf, found)
    if args.action or args.style:
        acc = classifier.label_accuracy(clf, motion, args.action, args.style, args.hop)
        row.update(action=args.action, style=args.style)
        row.update(action_accuracy=acc.action, style_accuracy=acc.style)
    return row


def _report_lines(real: dict[str, Any]) -> list[str]:
    lines = [
        f"real validation windows: {real['windows']} ({real['steps']} steps, best at "
        f"{real['best_step']}, {real['train_seconds']:.0f} s to train)",
        f"action top-1 {real['action_accuracy']:.3f}, style top-1 {real['style_accuracy']:.3f}",
        "per action (locomotion first): accuracy, windows, most confused with",
    ]
    per = real["per_action"]
    names = [n for n in classifier.LOCOMOTION if n in per]
    names += sorted(n for n in per if n not in classifier.LOCOMOTION)
    for name in names:
        c = per[name]
        confused = f"{c['confused_with']} {c['confused_share']:.2f}" if c["confused_with"] else "-"
        lines.append(f"  {name:<20} {c['accuracy']:.3f} {c['windows']:>5}  {confused}")
    lines.append("per style: accuracy, windows, most confused with")
    for name, c in sorted(real["per_style"].items()):
        confused = f"{c['confused_with']} {c['confused_share']:.2f}" if c["confused_with"] else "-"
        lines.append(f"  {name:<20} {c['accuracy']:.3f} {c['windows']:>5}  {confused}")
    return lines


def _generated_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    files = sorted(p for p in path.rglob("*") if p.suffix.lower() in (".bvh", ".npz"))
    if not files:
        raise ValueError(f"no .bvh or .npz files in {path}")
    return files


def _read_motions(path: Path, what: str, like: Skeleton | None = None) -> list[Motion]:
    """The motions of a BVH file or folder; with `like`, each must have its joints, and its
    root joint is `like`'s."""
    files = [path] if path.is_file() else sorted(path.rglob("*.bvh"))
    if not files:
        raise ValueError(f"no .bvh files in the {what} path {path}")
    out = []
    for f in tqdm(files, desc=f"reading {what}", unit="file", file=sys.stderr, leave=False):
        bvh = read_bvh(f)
        if like is not None and tuple(bvh.names) != like.names:
            raise SkeletonError(f"{f}: its skeleton is not the reference's (other joints)")
        out.append(Motion.from_bvh(bvh, None if like is None else like.root))
    return out


def _guide(spec: str, fps: float) -> tuple[Motion, int]:
    path, sep, frame = spec.rpartition("@")
    if not sep or not frame.strip().isdigit():
        raise ValueError(f"--guide must be CLIP.bvh@FRAME, got {spec!r}")
    return Motion.from_bvh(read_bvh(path)).resample(fps), int(frame)
