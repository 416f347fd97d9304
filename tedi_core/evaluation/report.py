"""`tedi-eval report`: every method generated, scored and written to docs/evaluation.md.

Methods (one row each): the real held-out files, TEDi at s = 1 and s = 2 with the model's
advised temperature, TEDi and its staircase-only ablation with the exact posterior (T = 1), and
fixed-window diffusion made long by outpainting (outpaint.py). Every generated method runs
SEEDS streams of MINUTES minutes from one walking primer; the reference is the training files.
A conditioned TEDi model also gets a pace table: one labelled stream per locomotion action
(PACE_SECONDS, the checkpoint's advice, s = 1), its root's ground speed and its joints' speed
against the real clips of that action (speedloss.py).
The markdown, a JSON of every figure and the PNG plots are written from scratch each run.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from tedi_core.data.bvh import read_bvh
from tedi_core.data.dataset import Corpus, load_corpus
from tedi_core.data.features import decode_motion
from tedi_core.data.motion import Motion
from tedi_core.data.primer import Primer, primer_from_bvh
from tedi_core.evaluation import scores
from tedi_core.evaluation.classifier import LOCOMOTION
from tedi_core.evaluation.markdown import write_markdown
from tedi_core.evaluation.metrics import jerk
from tedi_core.evaluation.outpaint import outpaint_features, seam_frames
from tedi_core.evaluation.plots import collapse_plot, seam_plot
from tedi_core.evaluation.realdata import real_reference
from tedi_core.evaluation.render import filmstrip
from tedi_core.evaluation.speedloss import speed_rows
from tedi_core.model.checkpoint import TediModel, load_model
from tedi_core.sampling.generate import decode_generated, emitted_features, generate_motion
from tedi_core.sampling.inpainting import Guide, Trajectory
from tedi_core.sampling.sampler import RollingSampler

log = logging.getLogger(__name__)

PRIMER_FILE = "dataset-2_walk_normal_001.bvh"
GUIDE_FILES = (
    "dataset-1_bow_active_001.bvh",
    "dataset-2_wave-both-hands_normal_001.bvh",
    "dataset-1_kick_normal_001.bvh",
)
GUIDE_AT = 150
PACE_SECONDS = 60.0  # each locomotion action's labelled stream in the pace table


@dataclass(frozen=True)
class Method:
    name: str  # the table's label
    slug: str  # file names
    role: str  # "tedi", "ablation" or "outpaint": which checkpoint it runs
    frames_per_step: int = 1
    temperature: float | None = None  # None: the checkpoint's advice (metadata["sampling"])
    smoothing: int | None = None  # None: the checkpoint's advice


METHODS = (
    Method("TEDi, s = 1", "tedi-s1", "tedi"),
    Method("TEDi, s = 2", "tedi-s2", "tedi", frames_per_step=2),
    Method("TEDi, s = 1, raw", "tedi-s1-raw", "tedi", temperature=1.0, smoothing=0),
    Method("ablation: staircase only, raw", "ablation-raw", "ablation", temperature=1.0),
    Method("outpainting, fixed window, raw", "outpainting-raw", "outpaint"),
)


@dataclass(frozen=True)
class Run:
    method: Method
    motions: list[Motion]
    seconds: float  # wall time of the generation


def run_report(
    data: str,
    out: Path,
    checkpoints: dict[str, str | None],
    minutes: float = 5.0,
    seeds: int = 3,
) -> dict[str, Any]:
    """Generate, score, plot and write docs; returns the JSON written next to the markdown."""
    started = time.monotonic()
    models = {role: load_model(path) for role, path in checkpoints.items()}
    tedi = models["tedi"]
    fps, k = tedi.config.fps, tedi.config.window
    corpus = load_corpus(data, fps=fps, progress=False)
    train, held_out = _real_motions(corpus)
    ref = scores.Reference.build(train)
    log.info(
        "reference: %d training clips, %d held out (%.0f s)",
        len(train),
        len(held_out),
        time.monotonic() - started,
    )
    primer = _primer(data, tedi, PRIMER_FILE)
    frames = round(minutes * 60 * fps)
    seams = seam_frames(k, frames, primed=True)
    runs = [_generate(m, models[m.role], primer, frames, seeds) for m in METHODS]
    rows = {"real (held-out files)": scores.score(held_out, ref)}
    for run in runs:
        row = scores.score(run.motions, ref, seams)
        row.update(_divergence(run.motions, ref, fps))
        row["generation_s"] = run.seconds
        rows[run.method.name] = row
        log.info("%s: generated in %.0f s, scored", run.method.name, run.seconds)
    figures = out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    collapse_plot(runs, ref, figures / "eval-collapse.png")
    seam_plot(runs, seams, ref, figures / "eval-seams.png")
    for run in runs:
        _filmstrip(run, figures)
    report = {
        "data": data,
        "checkpoints": {r: str(p) if p else "bundled default" for r, p in checkpoints.items()},
        "minutes": minutes,
        "seeds": seeds,
        "fps": fps,
        "window": k,
        "seam_frames": len(seams),
        "reference": _reference_summary(ref, len(train), len(held_out)),
        "rows": rows,
        "sampling": {
            m.name: {
                "temperature": m.temperature,
                "smoothing": m.smoothing,
                "frames_per_step": m.frames_per_step,
                "advice": models[m.role].advice.to_dict(),
            }
            for m in METHODS
        },
        "filmstrips": [f"figures/eval-filmstrip-{m.slug}.png" for m in METHODS],
        "control": _control(tedi, data, primer),
        "pace": _pace(tedi, corpus),
        "baselines": {r: _training(m) for r, m in models.items()},
        "collapse_curves": {  # per 60-frame window, mean of seeds, ratio to the real line
            run.method.name: {
                name: [round(float(v), 4) for v in curve]
                for name, curve in zip(
                    ("speed", "variance"), scores.collapse_ratios(run.motions, ref), strict=True
                )
            }
            for run in runs
        },
        "wall_seconds": round(time.monotonic() - started),
        "threads": torch.get_num_threads(),
    }
    (figures / "evaluation.json").write_text(json.dumps(report, indent=2) + "\n")
    write_markdown(report, out / "evaluation.md")
    return report


def _real_motions(corpus: Corpus) -> tuple[list[Motion], list[Motion]]:
    train, val = corpus.split()
    decode = [decode_motion(f.double(), corpus.skeleton, corpus.fps) for f in corpus.features]
    return [decode[i] for i in train], [decode[i] for i in val]


def _primer(data: str, model: TediModel, name: str) -> Primer:
    found = sorted(Path(data).rglob(name))
    if not found:
        raise FileNotFoundError(f"{name} not found under {data}")
    return primer_from_bvh(read_bvh(found[0]), model.skeleton, model.config.fps)


@torch.no_grad()
def _generate(method: Method, model: TediModel, primer: Primer, frames: int, seeds: int) -> Run:
    started = time.monotonic()
    with tqdm(total=frames * seeds, desc=method.name, unit="frame", file=sys.stderr) as bar:
        if method.role == "outpaint":
            feats = outpaint_features(
                model, frames, range(seeds), primer.features, lambda n: bar.update(n * seeds)
            )
        else:
            feats = _rolling(method, model, primer, frames, seeds, bar.update)
    motions = [decode_generated(model, f, primer) for f in feats]
    return Run(method, motions, round(time.monotonic() - started, 1))


def _rolling(
    method: Method, model: TediModel, primer: Primer, frames: int, seeds: int, update: Any
) -> torch.Tensor:
    """(seeds, frames, C) raw features of `seeds` rolling streams stepped as one batch."""
    sampler = RollingSampler(
        model, method.frames_per_step, temperature=method.temperature, smoothing=method.smoothing
    )
    streams = [sampler.start(seed, primer.features) for seed in range(seeds)]
    return torch.stack(emitted_features(sampler, streams, frames, update))


def _divergence(motions: Sequence[Motion], ref: scores.Reference, fps: float) -> dict[str, float]:
    """When the seeds' mean pose distance first reaches half the reference's pose spread, and
    that distance (as a fraction of the spread) 10 s in and over the last minute."""
    curve = scores.divergence_curve(motions) / ref.pose_spread
    above = (curve >= 0.5).nonzero()
    minute = round(60 * fps)
    return {
        "diverge_s": round(float(above[0, 0]) / fps, 2) if above.numel() else float("inf"),
        "divergence_10s": float(curve[: round(10 * fps)].mean()),
        "divergence_last_minute": float(curve[-minute:].mean()),
    }


def _filmstrip(run: Run, figures: Path) -> None:
    motion = run.motions[0]
    every = round(3 * motion.fps)
    panels = min(100, motion.num_frames // every)
    filmstrip(
        motion.slice(0, panels * every),
        figures / f"eval-filmstrip-{run.method.slug}.png",
        panels=panels,
        rows=max(1, panels // 20),
        title=f"{run.method.name}: a pose every 3 s, seed 0",
    )


def _reference_summary(ref: scores.Reference, train: int, held_out: int) -> dict[str, Any]:
    return {
        "training_clips": train,
        "held_out_clips": held_out,
        **ref.lines(),
        "feature_window_frames": ref.window,
    }


def _pace(model: TediModel, corpus: Corpus) -> dict[str, Any] | None:
    """Per locomotion action the model knows, one labelled stream (seed 0) as advised: ratios
    of its ground and joint speed (foot lock on) and jerk to the real clips', and those real
    medians in sizes/s; None for a model without labels."""
    actions = [a for a in LOCOMOTION if a in model.config.vocabulary.actions]
    if not actions:
        return None
    real = real_reference(corpus, 60)  # the span sets jerk windows, which the table does not use
    frames = round(PACE_SECONDS * model.config.fps)
    rows = speed_rows(model, "tedi", {"shipped": ""}, actions, [0], frames, real)
    return {
        "seconds": PACE_SECONDS,
        "actions": {
            r.action: {
                "ground_ratio": r.root,
                "joints_ratio": r.joints_locked,
                "jerk_ratio": r.jerk,
                "real_ground": round(real.roots[r.action], 3),
                "real_joints": round(real.medians[r.action], 3),
            }
            for r in rows
        },
    }


def _training(model: TediModel) -> dict[str, Any]:
    """What a checkpoint was trained with, as the baselines' section states it."""
    cfg = model.metadata.get("train_config", {})
    return {
        "parameters_m": round(model.network.num_parameters() / 1e6, 2),
        "steps": model.step,
        **{
            k: cfg.get(k)
            for k in ("batch_size", "p_random", "curriculum_steps", "w_speed", "w_turn")
        },
    }


def _control(model: TediModel, data: str, primer: Primer) -> dict[str, Any]:
    """Guides at frame GUIDE_AT after the walking primer, and a quarter-circle trajectory."""
    fps = model.config.fps
    guides = {}
    for name in GUIDE_FILES:
        clip = _primer(data, model, name)
        n = clip.features.shape[0]
        motion = generate_motion(
            model, GUIDE_AT + n + 30, 0, primer, guides=[Guide(clip.features, GUIDE_AT)]
        )
        target = decode_motion(clip.features.double(), model.skeleton, fps)
        guides[name] = scores.guide_error(motion, target, GUIDE_AT)
    start, length = 60, 240
    size = model.skeleton.size()
    radius, speed = 2.0 * size, 1.2 * size / fps
    angles = torch.arange(length, dtype=torch.float64) * speed / radius
    centre = primer.end_xz.double() + torch.tensor([radius, 0.0], dtype=torch.float64)
    xz = centre - radius * torch.stack([angles.cos(), -angles.sin()], dim=-1)
    motion = generate_motion(
        model, start + length, 0, primer, trajectory=Trajectory(start, xz.float())
    )
    return {
        "guides": guides,
        "trajectory": {
            **scores.path_error(motion, xz, start),
            "path_length": speed * length / size,
            "peak_jerk": float(jerk(motion).max()),
        },
    }
