"""Where a stream's speed goes: sampling variants of the same seeded streams, per action.

    python -m bench.speed --data ../shared/data/bandai-namco --seeds 5,6 --seconds 60 \
        --json docs/figures/speed.json --markdown /tmp/speed.md

For every checkpoint of `--checkpoint` (repeatable; default the bundled model) and every
variant of `--variants` (tedi_core/evaluation/speedloss.py's VARIANTS), one labelled stream per
locomotion action and seed, s = --frames-per-step: the root's ground speed, the joints' speed
with and without the foot lock, and the jerk, as ratios to the real clips of the action, and
the share of windows the motion classifier calls the requested action.
A checkpoint may be named: NAME=PATH.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tedi_core.evaluation.classifier import LOCOMOTION, cached_classifier
from tedi_core.evaluation.output import write_json
from tedi_core.evaluation.realdata import RealReference, real_speeds
from tedi_core.evaluation.speedloss import VARIANTS, as_dicts, markdown, speed_rows, summary
from tedi_core.evaluation.streams import load_advised


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--checkpoint",
        action="append",
        metavar="[NAME=]PATH",
        help="a conditioned model.pt, repeatable (default: the bundled one)",
    )
    parser.add_argument("--data", required=True, help="the data the models were trained on")
    parser.add_argument("--seeds", default="5,6", help="comma-separated stream seeds")
    parser.add_argument("--seconds", type=float, default=60.0, help="length of each stream")
    parser.add_argument("--actions", default=",".join(LOCOMOTION))
    parser.add_argument(
        "--variants",
        default=",".join(VARIANTS),
        help=f"comma-separated, of: {', '.join(VARIANTS)}",
    )
    parser.add_argument("--frames-per-step", type=int, default=1, help="s of every stream")
    parser.add_argument("--json", help="write the rows and the summary here")
    parser.add_argument("--markdown", help="write the tables here")
    return parser


def main() -> int:
    cli = parser()
    args = cli.parse_args()
    unknown = [v for v in args.variants.split(",") if v not in VARIANTS]
    if unknown:
        cli.error(f"unknown variants {unknown}; choose from {list(VARIANTS)}")
    variants = {v: VARIANTS[v] for v in args.variants.split(",")}
    seeds = [int(x) for x in args.seeds.split(",")]
    actions = args.actions.split(",")
    classifier = cached_classifier(args.data)
    rows = []
    reals: dict[tuple[float, int], RealReference] = {}
    for spec in args.checkpoint or ["bundled="]:
        name, sep, path = spec.rpartition("=")
        name = name if sep else Path(path).parent.name or path
        try:
            model = load_advised(path or None)
        except (ValueError, OSError) as err:
            cli.error(f"{spec}: {err}")
        missing = [a for a in actions if a not in model.config.vocabulary.actions]
        if missing:
            cli.error(f"{spec}: the model knows no action {missing}")
        key = (model.config.fps, model.config.window)
        if key not in reals:  # models at one fps and window share the real clips' figures
            reals[key] = real_speeds(args.data, *key)
        real = reals[key]
        frames = round(args.seconds * model.config.fps)
        rows += speed_rows(
            model, name, variants, actions, seeds, frames, real, args.frames_per_step, classifier
        )
    groups = summary(rows)
    table = markdown(groups)
    print(table)
    if args.markdown:
        Path(args.markdown).write_text(table)
    report = {
        "seeds": seeds,
        "seconds": args.seconds,
        "frames_per_step": args.frames_per_step,
        "variants": variants,
        "summary": groups,
        "rows": as_dicts(rows),
        "command": "python -m bench.speed " + " ".join(sys.argv[1:]),
    }
    write_json(report, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
