"""`tedi-data`: look at a motion folder before training, and resample BVH files."""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from collections.abc import Sequence
from typing import Any

from tedi_core.cli import add_version
from tedi_core.data.bvh import BvhError, read_bvh, write_bvh
from tedi_core.data.dataset import count_windows, load_corpus
from tedi_core.data.features import FeatureLayout
from tedi_core.data.motion import Motion

DEFAULT_WINDOWS = (64, 96, 128, 160)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tedi-data", description="Inspect a folder of BVH motion files, or resample one file."
    )
    add_version(parser)
    sub = parser.add_subparsers(dest="command", required=True)
    inspect = sub.add_parser(
        "inspect",
        help="summarise a BVH folder: clips, minutes, skeleton, labels, windows kept per K",
        description="Parse every .bvh under DIR (recursively; cached after the first run) and "
        "print what training on it would see at the given fps and window lengths.",
    )
    inspect.add_argument("dir", help="folder searched recursively for .bvh files")
    inspect.add_argument("--fps", type=float, default=30.0, help="target frame rate (default 30)")
    inspect.add_argument(
        "--window",
        type=int,
        action="append",
        metavar="K",
        help=f"window length in frames, repeatable (default {' '.join(map(str, DEFAULT_WINDOWS))})",
    )
    inspect.add_argument("--stride", type=int, default=4, help="frames between windows (default 4)")
    inspect.add_argument(
        "--json", action="store_true", help="print one JSON object instead of text"
    )
    convert = sub.add_parser(
        "convert",
        help="resample a BVH file to another frame rate",
        description="Read IN.bvh, resample it (root linearly, rotations by slerp), write OUT.bvh "
        "with the same hierarchy and channel layout.",
    )
    convert.add_argument("input", help="BVH file to read")
    convert.add_argument("output", help="BVH file to write")
    convert.add_argument("--fps", type=float, default=30.0, help="target frame rate (default 30)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "inspect":
            return _inspect(args)
        return _convert(args)
    except (BvhError, FileNotFoundError, ValueError) as err:
        print(f"tedi-data: error: {err}", file=sys.stderr)
        return 2


def inspect_summary(folder: str, fps: float, windows: Sequence[int], stride: int) -> dict[str, Any]:
    corpus = load_corpus(folder, fps=fps)
    lengths = [int(f.shape[0]) for f in corpus.features]
    skel = corpus.skeleton
    labels: dict[str, Counter[str]] = {}
    for clip in corpus.clips:
        for key, value in clip.labels.items():
            labels.setdefault(key, Counter())[value] += 1
    per_window = []
    for k in windows:
        clips, frames, count = count_windows(lengths, k, stride)
        per_window.append(
            {
                "window": k,
                "seconds": round(k / fps, 2),
                "clips_kept": clips,
                "frames_kept": frames,
                "fraction_of_frames": round(frames / max(1, sum(lengths)), 3),
                "windows": count,
            }
        )
    return {
        "folder": folder,
        "fps": fps,
        "clips": len(corpus.clips),
        "frames": sum(lengths),
        "minutes": round(sum(lengths) / fps / 60, 2),
        "clip_frames": {
            "min": min(lengths),
            "median": sorted(lengths)[len(lengths) // 2],
            "max": max(lengths),
        },
        "source_fps": dict(Counter(str(round(c.source_fps, 3)) for c in corpus.clips)),
        "skeleton": {
            "joints": skel.num_joints,
            "names": list(skel.names),
            "root_motion_joint": skel.names[skel.root],
            "feature_channels": FeatureLayout.for_skeleton(skel).channels,
        },
        "labels": {k: dict(v.most_common()) for k, v in labels.items()},
        "stride": stride,
        "windows": per_window,
        "skipped": list(corpus.skipped),
    }


def _inspect(args: argparse.Namespace) -> int:
    summary = inspect_summary(args.dir, args.fps, args.window or DEFAULT_WINDOWS, args.stride)
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    s = summary
    print(
        f"{s['folder']}: {s['clips']} clips, {s['frames']} frames, "
        f"{s['minutes']} min at {s['fps']:g} fps"
    )
    cf = s["clip_frames"]
    print(f"clip length (frames): min {cf['min']}, median {cf['median']}, max {cf['max']}")
    print("source fps: " + ", ".join(f"{k} ({v} clips)" for k, v in s["source_fps"].items()))
    sk = s["skeleton"]
    print(
        f"skeleton: {sk['joints']} joints, root motion on {sk['root_motion_joint']!r}, "
        f"{sk['feature_channels']} feature channels"
    )
    for key, counts in s["labels"].items():
        print(f"{key} labels ({len(counts)}): " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    print(f"windows (stride {s['stride']}):")
    print(f"  {'K':>5} {'sec':>6} {'clips':>6} {'frames':>8} {'share':>6} {'windows':>8}")
    for w in s["windows"]:
        print(
            f"  {w['window']:>5} {w['seconds']:>6} {w['clips_kept']:>6} {w['frames_kept']:>8} "
            f"{w['fraction_of_frames']:>6.1%} {w['windows']:>8}"
        )
    for reason in s["skipped"]:
        print(f"skipped: {reason}")
    return 0


def _convert(args: argparse.Namespace) -> int:
    bvh = read_bvh(args.input)
    motion = Motion.from_bvh(bvh).resample(args.fps)
    out = motion.to_bvh([j.channels for j in bvh.joints])
    write_bvh(args.output, out)
    print(
        f"{args.input} ({bvh.num_frames} frames at {bvh.fps:g} fps) -> {args.output} "
        f"({out.num_frames} frames at {args.fps:g} fps)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
