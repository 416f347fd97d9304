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
locked motion.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import torch
from tqdm import tqdm

from tedi_core.data.bvh import read_bvh
from tedi_core.data.dataset import load_corpus
from tedi_core.data.features import decode_motion
from tedi_core.data.primer import primer_from_bvh
from tedi_core.evaluation.metrics import foot_skate, root_relative_speed, window_variance
from tedi_core.evaluation.output import write_json
from tedi_core.evaluation.render import filmstrip
from tedi_core.model.checkpoint import load_model
from tedi_core.sampling.footlock import FootLockConfig
from tedi_core.sampling.generate import decode_generated, generate_features

PRIMERS = {  # kind -> file name in the Bandai Namco set
    "walk": "dataset-2_walk_normal_001.bvh",
    "gesture (bow)": "dataset-1_bow_active_001.bvh",
    "standing (wave)": "dataset-2_wave-both-hands_normal_001.bvh",
    "run": "dataset-2_run_active_001.bvh",
}


def real_reference(data: str, fps: float) -> dict[str, float]:
    corpus = load_corpus(data, fps=fps, progress=False)
    speeds, variances, skates = [], [], []
    for feats in corpus.features:
        if feats.shape[0] < 60:
            continue
        motion = decode_motion(feats.double(), corpus.skeleton, fps)
        speeds.append(float(root_relative_speed(motion).mean()))
        variances.append(float(window_variance(motion).mean()))
        skates.append(foot_skate(motion))
    return {
        "joint_speed": statistics.median(speeds),
        "window_variance": statistics.median(variances),
        "foot_skate": statistics.median(skates),
    }


def main() -> int:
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
    args = parser.parse_args()
    model = load_model(args.checkpoint)
    fps = model.config.fps
    ref = real_reference(args.data, fps)
    files = {p.name: p for p in Path(args.data).rglob("*.bvh")}
    runs: dict[str, object] = {}
    minute = round(60 * fps)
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
        rows = []
        for start in range(0, motion.num_frames - minute + 1, minute):
            part = motion.slice(start, start + minute)
            rows.append(
                {
                    "minute": start // minute + 1,
                    "joint_speed_ratio": round(
                        float(root_relative_speed(part).mean()) / ref["joint_speed"], 3
                    ),
                    "window_variance_ratio": round(
                        float(window_variance(part).mean()) / ref["window_variance"], 3
                    ),
                    "foot_skate_ratio": round(foot_skate(part) / ref["foot_skate"], 2),
                    **(
                        {}
                        if locked is None
                        else {
                            "foot_skate_ratio_locked": round(
                                foot_skate(locked.slice(start, start + minute)) / ref["foot_skate"],
                                2,
                            )
                        }
                    ),
                    "finite": bool(torch.isfinite(part.root_positions).all()),
                    "root_height": [
                        round(float(part.root_positions[:, 1].min()), 1),
                        round(float(part.root_positions[:, 1].max()), 1),
                    ],
                }
            )
        runs[kind] = rows
        print(kind, json.dumps(rows[-1]), file=sys.stderr)
        if args.filmstrips:
            out = Path(args.filmstrips)
            out.mkdir(parents=True, exist_ok=True)
            slug = kind.split(" ")[0]
            shown = motion if locked is None else locked
            filmstrip(
                shown.slice(max(0, shown.num_frames - 240), shown.num_frames),
                out / f"filmstrip-{slug}.png",
                panels=12,
                rows=1,
                title=f"{kind}: last 8 s of {args.frames / fps / 60:.1f} min, seed {args.seed}"
                + (", foot lock" if locked is not None else ""),
            )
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


if __name__ == "__main__":
    sys.exit(main())
