"""The pace of labelled streams over several seeds: a stream keeps the pace it started with.

    python -m bench.pace --data ../shared/data/bandai-namco --seeds 120,121 --minutes 3 \
        --json /tmp/pace.json

`bench/labels.py --parts long` draws one stream per locomotion action, so one pace each. Here
every action runs with every seed of `--seeds`, all streams in one batch at s =
--frames-per-step, as the server sends them (the checkpoint's sampling advice, or `--advice`).
Per stream: the mean root-relative joint speed of each minute against the real walking median
(the bar: at least 0.5 in every minute) and the motion classifier's accuracy on the
requested action; then the lowest minute of all. The streams are
tedi_core/evaluation/streams.py's, the real medians tedi_core/evaluation/realdata.py's.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from tedi_core.evaluation.classifier import LOCOMOTION, cached_classifier, label_accuracy
from tedi_core.evaluation.labelruns import rounded, speed_per_minute
from tedi_core.evaluation.output import write_json
from tedi_core.evaluation.realdata import real_speeds
from tedi_core.evaluation.streams import ids, load_advised, run_streams
from tedi_core.sampling.sampler import RollingSampler


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", help="a conditioned model.pt (default: the bundled one)")
    parser.add_argument("--data", required=True, help="the data the model was trained on")
    parser.add_argument("--seeds", default="120,121", help="comma-separated stream seeds")
    parser.add_argument("--minutes", type=float, default=3.0, help="length of each stream")
    parser.add_argument("--actions", default=",".join(LOCOMOTION))
    parser.add_argument("--frames-per-step", type=int, default=2, help="s of every stream")
    parser.add_argument("--advice", metavar="KEY=VALUE,...", help="as in bench/labels.py")
    parser.add_argument("--json", help="write the report here")
    return parser


def main() -> int:
    cli = parser()
    args = cli.parse_args()
    try:
        model = load_advised(args.checkpoint, args.advice)
        sampler = RollingSampler(model, args.frames_per_step)
    except ValueError as err:
        cli.error(str(err))
    vocabulary = model.config.vocabulary
    actions = args.actions.split(",")
    unknown = [a for a in actions if a not in vocabulary.actions]
    if unknown:
        cli.error(f"the model knows no action {unknown}; it knows {list(vocabulary.actions)}")
    seeds = [int(x) for x in args.seeds.split(",")]
    minute = round(60 * model.config.fps)
    frames = round(args.minutes * minute)
    if frames < minute:
        cli.error("--minutes must be at least 1")
    classifier = cached_classifier(args.data)
    walk = real_speeds(args.data, model.config.fps, model.config.window).medians["walk"]
    plan = [(a, seed) for a in actions for seed in seeds]
    streams = [sampler.start(seed, labels=ids(model, a)) for a, seed in plan]
    motions = run_streams(sampler, streams, frames, "streams")
    rows: list[dict[str, Any]] = []
    for (action, seed), motion in zip(plan, motions, strict=True):
        per_minute = speed_per_minute(motion, walk)
        accuracy = label_accuracy(classifier, motion, action).action
        rows.append(
            {
                "action": action,
                "seed": seed,
                "speed_vs_walk": per_minute,
                "action_accuracy": rounded(accuracy),
            }
        )
        print(f"{action:16s} seed {seed}: {per_minute} accuracy {accuracy}", file=sys.stderr)
    accuracies = [r["action_accuracy"] for r in rows if r["action_accuracy"] is not None]
    report = {
        "checkpoint": args.checkpoint or "bundled default",
        "step": model.step,
        "sampling": model.advice.to_dict(),
        "frames_per_step": args.frames_per_step,
        "minutes": args.minutes,
        "real_walk_speed_median": round(walk, 4),
        "streams": rows,
        "min_speed_vs_walk": min(min(r["speed_vs_walk"]) for r in rows),
        "minutes_under_half": sum(x < 0.5 for r in rows for x in r["speed_vs_walk"]),
        "action_accuracy_mean": round(sum(accuracies) / len(accuracies), 3) if accuracies else None,
        "command": "python -m bench.pace " + " ".join(sys.argv[1:]),
    }
    write_json(report, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
