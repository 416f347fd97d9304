"""`tedi-generate`: write a generated motion to BVH, from a primer or from a cold start."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from tqdm import tqdm

from tedi_core.bvh import BvhError, read_bvh, write_bvh
from tedi_core.checkpoint import CheckpointError, load_model
from tedi_core.generate import generate_motion
from tedi_core.metrics import summary
from tedi_core.primer import primer_from_bvh
from tedi_core.render import filmstrip


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tedi-generate",
        description="Generate an endless-style motion of --seconds with the rolling TEDi buffer "
        "and write it as BVH. Prints sanity figures (NaN, root height, joint speed per window, "
        "foot skate).",
    )
    parser.add_argument("--out", required=True, help="BVH file to write")
    parser.add_argument("--checkpoint", help="model checkpoint (default: the bundled model)")
    parser.add_argument("--primer", help="BVH clip of the model's skeleton to continue from")
    parser.add_argument("--seconds", type=float, default=20.0, help="length (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    parser.add_argument(
        "--frames-per-step",
        type=int,
        default=1,
        help="frames popped per forward pass, as trained (default 1)",
    )
    parser.add_argument("--filmstrip", metavar="PNG", help="also draw the motion as a filmstrip")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        model = load_model(args.checkpoint)
        primer = None
        if args.primer:
            primer = primer_from_bvh(read_bvh(args.primer), model.skeleton, model.config.fps)
        frames = max(1, round(args.seconds * model.config.fps))
        with tqdm(total=frames, desc="generating", unit="frame", file=sys.stderr) as bar:
            motion = generate_motion(
                model, frames, args.seed, primer, args.frames_per_step, on_step=bar.update
            )
        write_bvh(args.out, motion.to_bvh())
        if args.filmstrip:
            filmstrip(
                motion,
                args.filmstrip,
                panels=12,
                rows=2,
                title=f"{args.primer or 'cold start'}, seed {args.seed}",
            )
    except (BvhError, CheckpointError, FileNotFoundError, ValueError) as err:
        print(f"tedi-generate: error: {err}", file=sys.stderr)
        return 2
    figures = {"out": args.out, "seed": args.seed, "primer": args.primer, **summary(motion)}
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        for key, value in figures.items():
            print(f"{key}: {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
