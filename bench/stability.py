"""Long-term stability of a model's rolling generation against the real data.

For each primer (and a cold start) it generates FRAMES frames and reports, per minute, the
mean root-relative joint speed and the 60-frame window variance of root-relative joint
positions (tedi_core.evaluation.metrics), each as a ratio to the real data's median, plus
foot skate.
A frozen character reads near 0 on both ratios, however smoothly its root glides.

    python bench/stability.py --checkpoint runs/default/model.pt \
        --data ../shared/data/bandai-namco --frames 9000 \
        --json docs/figures/stability.json --filmstrips docs/figures

With `--foot-lock` each minute also reports `foot_skate_ratio_locked`, the skating of the same
frames after the foot lock (tedi_core/sampling/footlock.py), and the filmstrips show the
locked motion. The figures are tedi_core/evaluation/stability.py's.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tqdm import tqdm

from tedi_core.data.bvh import read_bvh
from tedi_core.data.dataset import load_corpus
from tedi_core.data.motion import Motion
from tedi_core.data.primer import primer_from_bvh
from tedi_core.evaluation.output import write_json
from tedi_core.evaluation.render import filmstrip
from tedi_core.evaluation.stability import minute_rows, stability_reference
from tedi_core.model.checkpoint import load_model
from tedi_core.sampling.footlock import FootLockConfig
from tedi_core.sampling.generate import decode_generated, generate_features

PRIMERS = {  # kind -> file name in the Bandai Namco set
    "walk": "dataset-2_walk_normal_001.bvh",
    "gesture (bow)": "dataset-1_bow_active_001.bvh",
    "standing (wave)": "dataset-2_wave-both-hands_normal_001.bvh",
    "run": "dataset-2_run_active_001.bvh",
}


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint")
    parser.add_argument("--data", required=True)
    parser.add_argument("--frames", type=int, default=9000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json")
    parser.add_argument("--filmstrips", help="folder for one filmstrip PNG per run (last minute)")
    parser.add_argument(
        "--temperature", type=float, help="sampling temperature (default: the model's advice)"
    )
    parser.add_argument(
        "--smoothing",
        type=int,
        help="output smoothing half-width in frames (default: the model's advice; 0: off)",
    )
    parser.add_argument(
        "--foot-lock",
        action="store_true",
        help="also report foot skate after the foot lock (tedi_core/sampling/footlock.py) and "
        "draw the filmstrips of the locked motion",
    )
    return parser


def main() -> int:
    cli = parser()
    args = cli.parse_args()
    model = load_model(args.checkpoint)
    fps = model.config.fps
    if args.frames < round(60 * fps):
        cli.error(f"--frames must be at least a minute, {round(60 * fps)} frames")
    ref = stability_reference(load_corpus(args.data, fps=fps, progress=False))
    files = {p.name: p for p in Path(args.data).rglob("*.bvh")}
    runs: dict[str, object] = {}
    for kind, name in [*PRIMERS.items(), ("cold start", None)]:
        primer = primer_from_bvh(read_bvh(files[name]), model.skeleton, fps) if name else None
        with tqdm(total=args.frames, desc=kind, unit="frame", file=sys.stderr) as bar:
            feats = generate_features(
                model,
                args.frames,
                args.seed,
                primer,
                on_step=bar.update,
                temperature=args.temperature,
                smoothing=args.smoothing,
            )
        motion = decode_generated(model, feats, primer)
        locked = (
            decode_generated(model, feats, primer, FootLockConfig()) if args.foot_lock else None
        )
        rows = minute_rows(motion, ref, locked)
        runs[kind] = rows
        print(kind, json.dumps(rows[-1]), file=sys.stderr)
        if args.filmstrips:
            draw_filmstrip(motion if locked is None else locked, kind, args, Path(args.filmstrips))
    sampling = {"temperature": args.temperature, **model.advice.to_dict()}
    if args.temperature is not None:
        sampling["temperature"] = args.temperature
    if args.smoothing is not None:
        sampling["smoothing"] = args.smoothing
    report = {
        "reference_real_median": ref,
        "frames": args.frames,
        "seed": args.seed,
        "sampling": sampling,
        "foot_lock": args.foot_lock,
        "runs": runs,
    }
    write_json(report, args.json)
    return 0


def draw_filmstrip(shown: Motion, kind: str, args: argparse.Namespace, out: Path) -> None:
    """filmstrip-<kind>.png: the last 8 s of one run."""
    out.mkdir(parents=True, exist_ok=True)
    slug = kind.split(" ")[0]
    filmstrip(
        shown.slice(max(0, shown.num_frames - 240), shown.num_frames),
        out / f"filmstrip-{slug}.png",
        panels=12,
        rows=1,
        title=f"{kind}: last 8 s of {args.frames / shown.fps / 60:.1f} min, seed {args.seed}"
        + (", foot lock" if args.foot_lock else ""),
    )


if __name__ == "__main__":
    sys.exit(main())
