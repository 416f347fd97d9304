"""What output smoothing costs the motion and what it removes.

    python -m bench.smoothing --data ../shared/data/bandai-namco --kernels 0,1,2,3,6@5 \
        --json /tmp/smoothing.json

For each smoothing kernel, "W" (RollingSampler's Gaussian, sigma W/2, over W frames each side)
or "W@HZ" (its Hann-windowed sinc of cutoff HZ over W frames each side; sampler.smoothing_kernel):
- real: every real clip of a locomotion action, filtered with the sampler's own weights, as a
  ratio of its root-relative joint speed to the unfiltered clip's (median and lowest). What
  the filter takes from real motion, which has no jitter to lose.
- generated: one labelled stream per locomotion action (`--seconds` each, s = --frames-per-step,
  the checkpoint's other sampling advice), sampled with that kernel: mean jerk and mean
  root-relative joint speed (ratio to the real walking median). Every kernel draws the same
  streams (same seeds), so the differences are the filter's.

The figures are tedi_core/evaluation/smoothing.py's; this script parses, runs and writes them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tedi_core.data.dataset import load_corpus
from tedi_core.data.motion import Motion
from tedi_core.evaluation.classifier import LOCOMOTION
from tedi_core.evaluation.output import write_json
from tedi_core.evaluation.smoothing import RealClips, kernel_run
from tedi_core.evaluation.streams import load_advised
from tedi_core.sampling.sampler import RollingSampler


def kernel_spec(item: str) -> tuple[str, int, float]:
    """("W" or "W@HZ", half-width, cutoff in Hz or 0 for the Gaussian) of one --kernels item."""
    width, sep, hz = item.strip().partition("@")
    try:
        return item.strip(), int(width), float(hz) if sep else 0.0  # 0: the Gaussian
    except ValueError:
        raise ValueError(f"{item!r} is neither W nor W@HZ") from None


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", help="a conditioned model.pt (default: the bundled one)")
    parser.add_argument("--data", required=True, help="the data the model was trained on")
    parser.add_argument(
        "--kernels",
        default="0,1,2,3,6@5",
        help="comma-separated kernels: W, a Gaussian over W frames each side (0: off), or W@HZ, "
        "a windowed sinc of cutoff HZ over W frames each side",
    )
    parser.add_argument("--seconds", type=float, default=60.0, help="length of each stream")
    parser.add_argument("--frames-per-step", type=int, default=2, help="s of every stream")
    parser.add_argument("--seed", type=int, default=0, help="stream i has seed SEED + i")
    parser.add_argument("--json", help="write the report here")
    parser.add_argument(
        "--trace",
        metavar="PNG",
        help="also plot the left hand's height in 4 s of the walk stream through every kernel",
    )
    return parser


def main() -> int:
    cli = parser()
    args = cli.parse_args()
    try:
        kernels = [kernel_spec(item) for item in args.kernels.split(",")]
    except ValueError as err:
        cli.error(f"--kernels: {err}")
    try:
        model = load_advised(args.checkpoint, None)
        samplers = [
            RollingSampler(model, args.frames_per_step, smoothing=w, smoothing_cutoff=cutoff)
            for _, w, cutoff in kernels
        ]
    except ValueError as err:
        cli.error(str(err))
    actions = [a for a in LOCOMOTION if a in model.config.vocabulary.actions]
    fps = model.config.fps
    real = RealClips.of(load_corpus(args.data, fps=fps, progress=False), actions)
    frames = round(args.seconds * fps)
    kernel_rows: dict[str, object] = {}
    report: dict[str, object] = {
        "checkpoint": args.checkpoint or "bundled default",
        "step": model.step,
        "sampling": model.advice.to_dict(),
        "real_clips": len(real.clips),
        "real_walk_speed_median": round(real.walk_median(), 4),
        "kernels": kernel_rows,
    }
    walks: dict[str, Motion] = {}  # legend label -> the walk stream, for --trace
    for (name, w, cutoff), sampler in zip(kernels, samplers, strict=True):
        run = kernel_run(sampler, real, actions, frames, args.seed, f"smoothing {name}")
        kernel_rows[name] = run.row
        print(f"{name}: {json.dumps(run.row)}", file=sys.stderr)
        if args.trace:
            walks[kernel_label(w, cutoff)] = run.motions[actions.index("walk")]
    report["command"] = "python -m bench.smoothing " + " ".join(sys.argv[1:])
    write_json(report, args.json)
    if args.trace:
        plot_trace(walks, args.seed, args.frames_per_step, Path(args.trace))
    return 0


def plot_trace(walks: dict[str, Motion], seed: int, step: int, out: Path) -> None:
    """The left hand's height over 4 s (from 12 s in, or the end) of each kernel's walk."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 3.2))
    for label, motion in walks.items():
        fps = motion.fps
        hand = motion.skeleton.names.index("Hand_L")
        stop = min(motion.num_frames, round(16 * fps))
        start = max(0, stop - round(4 * fps))
        height = motion.global_positions()[start:stop, hand, 1]
        ax.plot([f / fps for f in range(start, stop)], height.numpy(), label=label, lw=1.2)
    ax.set_xlabel("s")
    ax.set_ylabel("Hand_L height (cm)")
    ax.set_title(f"the labelled walk stream (seed {seed}, s = {step}) through each output filter")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    print(f"wrote {out}", file=sys.stderr)


def kernel_label(width: int, cutoff: float) -> str:
    """A kernel_spec's kernel in words, for a legend."""
    if width == 0:
        return "raw"
    return f"sinc, {width} frames at {cutoff:g} Hz" if cutoff else f"Gaussian, w = {width}"


if __name__ == "__main__":
    sys.exit(main())
