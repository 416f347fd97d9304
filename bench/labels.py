"""Action and style control of a conditioned model: long labelled streams, switches, guidance.

    python bench/labels.py --data ../shared/data/bandai-namco --minutes 10 \
        --json docs/figures/labels.json --figures docs/figures

Every stream here goes out as the server sends it (the model's sampling advice, foot lock on),
at s = --frames-per-step (default 1), except that a cold stream warms up through every level
(the server takes TEDI_WARMUP_STEPS = 4 larger steps), and is scored by the motion classifier
(tedi_core/evaluation/classifier.py), trained on the training files of the same data and
validated on its validation files.

- long: one stream per locomotion action (walk, run, dash, walk-back, ...), `--minutes` long,
  no style label. Per minute: mean root-relative joint speed against the real walking median
  (the bar: at least 0.5 in every minute) and against the action's own real median, the share
  of frozen 2 s windows (mean joint speed under 0.07 sizes/s, training's "still"), and the
  classifier's accuracy on the requested action.
- switches: every ordered pair of locomotion actions once (an Eulerian circuit through them,
  cut into streams of `--hold` frames per action), each switch planned in the buffer (its frame
  scheduled ahead). Per switch: frames from the switch until the classifier agrees with the new
  action, and the peak jerk (PJ) from the first frame that shares the buffer with the switch
  to 2 s after it, against the real data's 95th percentile of jerk.
- styles: action "walk" in each style of the second Bandai Namco set (active, elderly,
  exhausted, feminine, masculine, normal, youthful: the styles every action was captured in),
  `--guidance-minutes` each: the classifier's accuracy on the requested style and action, and
  the stream's joint speed against the real walks of that style (a style sets the pace).
- guidance: the same actions at classifier-free guidance scales `--scales`, `--guidance-minutes`
  each: accuracy and joint speed; and the sampler's time per step for 8 streams without labels,
  with labels at w = 1 and at w = 2 (two network rows each), measured interleaved in one run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import torch
from torch import Tensor
from tqdm import tqdm

from tedi_core.data.dataset import load_corpus
from tedi_core.data.features import decode_motion
from tedi_core.data.labels import ACTION_KEY, STYLE_KEY
from tedi_core.data.motion import Motion
from tedi_core.evaluation.classifier import (
    MotionClassifier,
    cached_classifier,
    frames_until_agreement,
    label_accuracy,
)
from tedi_core.evaluation.markdown import replace_kept_section
from tedi_core.evaluation.metrics import jerk, root_relative_speed
from tedi_core.evaluation.output import write_json
from tedi_core.evaluation.render import filmstrip
from tedi_core.model.advice import FIELDS as ADVICE_FIELDS
from tedi_core.model.checkpoint import TediModel, load_model
from tedi_core.sampling.footlock import FootLockConfig
from tedi_core.sampling.generate import decode_generated
from tedi_core.sampling.sampler import RollingSampler, Stream

LOCOMOTION = (
    "walk",
    "run",
    "dash",
    "walk-back",
    "walk-left",
    "walk-right",
    "walk-turn-left",
    "walk-turn-right",
)
STYLES = ("active", "elderly", "exhausted", "feminine", "masculine", "normal", "youthful")
STILL_SPEED = 0.07  # sizes/s: TrainConfig.still_speed
AFTER_SWITCH = 60  # frames after a switch that its transition window reaches
AGREE_HOLD = 10  # the classifier must say the new action for this many windows in a row


def root_speed(motion: Motion) -> Tensor:
    """(N - 1,) horizontal speed of the root, sizes/s."""
    xz = motion.root_positions[:, [0, 2]].double()
    return (xz[1:] - xz[:-1]).norm(dim=1) * motion.fps / motion.skeleton.size()


class RealReference(NamedTuple):
    """What generated streams are compared with, from the real clips (see real_speeds)."""

    medians: dict[str, float]  # per action: median of the clips' mean root-relative joint speed
    roots: dict[str, float]  # per action: median of the clips' mean root (ground) speed
    jerk: dict[str, float]  # "p95" and "window_peak_median", sizes/s^3
    walk_styles: dict[str, float]  # per style: the joint-speed median of its walk clips


def real_speeds(data: str, fps: float, span: int) -> RealReference:
    """Per action, the median over real clips of their mean root-relative joint speed, and of
    their mean root (ground) speed; per style, that joint-speed median of its walks; and of real
    jerk (sizes/s^3): the 95th percentile, and the median over windows of `span` frames of their
    peak (what a transition's peak jerk compares with)."""
    corpus = load_corpus(data, fps=fps, progress=False)
    per_action: dict[str, list[float]] = {}
    per_action_root: dict[str, list[float]] = {}
    walk_styles: dict[str, list[float]] = {}
    jerks, peaks = [], []
    for clip, feats in zip(corpus.clips, corpus.features, strict=True):
        if feats.shape[0] < 60:
            continue
        motion = decode_motion(feats.double(), corpus.skeleton, fps)
        action = clip.labels.get(ACTION_KEY, "")
        speed = float(root_relative_speed(motion).mean())
        per_action.setdefault(action, []).append(speed)
        if action == "walk":
            walk_styles.setdefault(clip.labels.get(STYLE_KEY, ""), []).append(speed)
        per_action_root.setdefault(action, []).append(float(root_speed(motion).mean()))
        j = jerk(motion).double()
        jerks.append(j)
        peaks += [float(j[i : i + span].max()) for i in range(0, j.numel() - span + 1, span)]
    medians = {a: statistics.median(v) for a, v in per_action.items()}
    roots = {a: statistics.median(v) for a, v in per_action_root.items()}
    reference = {
        "p95": float(torch.quantile(torch.cat(jerks), 0.95)),
        "window_peak_median": statistics.median(peaks),
    }
    styles = {st: statistics.median(v) for st, v in walk_styles.items()}
    return RealReference(medians, roots, reference, styles)


def with_advice(model: TediModel, spec: str) -> TediModel:
    """`model` with its sampling advice overridden by "key=value,..." (SamplingAdvice fields)."""
    return dataclasses.replace(model, advice=model.advice.overridden(spec))


def load_advised(
    parser: argparse.ArgumentParser, checkpoint: str | None, advice: str | None
) -> TediModel:
    """The conditioned model to run (`--checkpoint`, `--advice`); a parser error otherwise."""
    model = load_model(checkpoint)
    if advice:
        try:
            model = with_advice(model, advice)
        except ValueError as err:
            parser.error(str(err))
    if not model.config.vocabulary:
        parser.error("the model was trained without labels")
    return model


def run_streams(
    model: TediModel, sampler: RollingSampler, streams: list[Stream], frames: int, desc: str
) -> list[Motion]:
    """The first `frames` emitted frames of every stream, stepped as one batch, as sent."""
    out: list[list[Tensor]] = [[] for _ in streams]
    counts = [0] * len(streams)
    with tqdm(total=frames * len(streams), desc=desc, unit="frame", file=sys.stderr) as bar:
        while min(counts) < frames:
            for i, step in enumerate(sampler.step(streams)):
                if step.emitted and counts[i] < frames:
                    out[i].append(step.frames)
                    counts[i] += step.frames.shape[0]
                    bar.update(step.frames.shape[0])
    motions = []
    for parts in out:
        feats = model.normalizer.denormalize(torch.cat(parts)[:frames])
        motions.append(decode_generated(model, feats, None, FootLockConfig()))
    return motions


def ids(model: TediModel, action: str | None, style: str | None = None) -> Tensor:
    return model.config.vocabulary.encode(action, style)


def long_runs(
    model: TediModel,
    step: int,
    classifier: MotionClassifier,
    actions: Sequence[str],
    minutes: float,
    medians: dict[str, float],
    roots: dict[str, float],
    seed: int,
) -> dict[str, object]:
    fps = model.config.fps
    minute = round(60 * fps)
    sampler = RollingSampler(model, step)
    streams = [sampler.start(seed + i, labels=ids(model, a)) for i, a in enumerate(actions)]
    motions = run_streams(model, sampler, streams, round(minutes * minute), "long streams")
    walk = medians["walk"]
    out: dict[str, object] = {}
    for action, motion in zip(actions, motions, strict=True):
        speed = root_relative_speed(motion).double()
        ground = root_speed(motion)
        rows = []
        for start in range(0, motion.num_frames - minute + 1, minute):
            part = speed[start : start + minute]
            windows = part[: len(part) // 60 * 60].reshape(-1, 60).mean(dim=1)
            rows.append(
                {
                    "minute": start // minute + 1,
                    "speed_vs_walk": round(float(part.mean()) / walk, 3),
                    "speed_vs_own": round(float(part.mean()) / medians[action], 3),
                    "frozen_share": round(float((windows < STILL_SPEED).double().mean()), 3),
                    "root_speed_vs_own": round(
                        float(ground[start : start + minute].mean()) / roots[action], 3
                    ),
                    "action_accuracy": _round(
                        label_accuracy(
                            classifier, motion.slice(start, start + minute), action
                        ).action
                    ),
                }
            )
        out[action] = {
            "minutes": rows,
            "min_speed_vs_walk": min(r["speed_vs_walk"] for r in rows),
            "action_accuracy": _round(label_accuracy(classifier, motion, action).action),
            "finite": bool(torch.isfinite(motion.root_positions).all()),
        }
        print(action, json.dumps(out[action]), file=sys.stderr)
    return out


def euler_circuit(n: int) -> list[int]:
    """A closed walk through every ordered pair (a, b), a != b, of n nodes once (Hierholzer)."""
    remaining = {v: [u for u in reversed(range(n)) if u != v] for v in range(n)}
    stack, path = [0], []
    while stack:
        v = stack[-1]
        if remaining[v]:
            stack.append(remaining[v].pop())
        else:
            path.append(stack.pop())
    return path[::-1]


def switch_runs(
    model: TediModel,
    step: int,
    classifier: MotionClassifier,
    actions: Sequence[str],
    hold: int,
    real_jerk: dict[str, float],
    seed: int,
    figures: Path | None = None,
) -> dict[str, object]:
    k = model.config.window
    sampler = RollingSampler(model, step)
    circuit = [actions[i] for i in euler_circuit(len(actions))]
    per_stream = len(actions) - 1  # switches per stream
    plans = [circuit[i : i + per_stream + 1] for i in range(0, len(circuit) - 1, per_stream)]
    streams = []
    for i, plan in enumerate(plans):
        stream = sampler.start(seed + i, labels=ids(model, plan[0]))
        for j, action in enumerate(plan[1:], start=1):
            sampler.set_labels(stream, ids(model, action), frame=j * hold)
        streams.append(stream)
    frames = hold * (per_stream + 1)
    motions = run_streams(model, sampler, streams, frames, "switching streams")
    first_affected = k - 1 + sampler.smoothing  # frames before a switch that may change
    span = first_affected + AFTER_SWITCH
    if hold < span + AFTER_SWITCH + 20 + first_affected:
        raise ValueError(f"--hold must be at least {span + AFTER_SWITCH + 20 + first_affected}")
    rows = []
    for plan, motion in zip(plans, motions, strict=True):
        j_curve = jerk(motion).double()
        for j in range(1, len(plan)):
            n = j * hold
            until = n + hold if j + 1 < len(plan) else None
            agree = frames_until_agreement(classifier, motion, n, plan[j], AGREE_HOLD, until)
            lo, hi = max(0, n - first_affected), min(j_curve.numel(), n + AFTER_SWITCH)
            calm = n + AFTER_SWITCH + 20  # a window as long, inside the segment, no switch near
            rows.append(
                {
                    "from": plan[j - 1],
                    "to": plan[j],
                    "frame": n,
                    "frames_until_agreement": agree,
                    "peak_jerk": round(float(j_curve[lo:hi].max()), 1),
                    "steady_peak_jerk": round(float(j_curve[calm : calm + span].max()), 1),
                }
            )
    if figures is not None:  # the first switch of the first stream, 3 s before to 5 s after
        figures.mkdir(parents=True, exist_ok=True)
        filmstrip(
            motions[0].slice(hold - 90, hold + 150),
            figures / "labels-switch-filmstrip.png",
            panels=12,
            title=f"{plans[0][0]} -> {plans[0][1]} at frame {hold}: frames {hold - 90} to "
            f"{hold + 150}",
        )
    agreed = [r["frames_until_agreement"] for r in rows if r["frames_until_agreement"] is not None]
    peaks = [float(r["peak_jerk"]) for r in rows]
    steady = [float(r["steady_peak_jerk"]) for r in rows]
    summary = {
        "switches": len(rows),
        "agreed": len(agreed),
        "frames_until_agreement_median": statistics.median(agreed) if agreed else None,
        "frames_until_agreement_p90": (
            float(torch.quantile(torch.tensor(agreed, dtype=torch.float64), 0.9))
            if agreed
            else None
        ),
        "peak_jerk_median": statistics.median(peaks),
        "peak_jerk_max": max(peaks),
        "steady_peak_jerk_median": statistics.median(steady),
        "span": span,
        "real_jerk_p95": round(real_jerk["p95"], 1),
        "real_window_peak_median": round(real_jerk["window_peak_median"], 1),
        "under_real_p95": sum(p <= real_jerk["p95"] for p in peaks),
    }
    print("switches", json.dumps(summary), file=sys.stderr)
    return {"summary": summary, "switches": rows, "hold": hold}


def style_runs(
    model: TediModel,
    step: int,
    classifier: MotionClassifier,
    styles: Sequence[str],
    minutes: float,
    real: RealReference,
    seed: int,
) -> dict[str, object]:
    frames = round(minutes * 60 * model.config.fps)
    sampler = RollingSampler(model, step)
    streams = [
        sampler.start(seed + i, labels=ids(model, "walk", st)) for i, st in enumerate(styles)
    ]
    motions = run_streams(model, sampler, streams, frames, "styles")
    out: dict[str, object] = {}
    for style, motion in zip(styles, motions, strict=True):
        acc = label_accuracy(classifier, motion, "walk", style)
        speed = float(root_relative_speed(motion).mean())
        out[style] = {
            "action": _round(acc.action),
            "style": _round(acc.style),
            "speed_vs_walk": round(speed / real.medians["walk"], 3),
            "real_speed_vs_walk": _round(
                real.walk_styles[style] / real.medians["walk"]
                if style in real.walk_styles
                else None
            ),
        }
    out["mean"] = {
        kind: round(statistics.fmean(float(v[kind] or 0) for v in out.values()), 3)  # type: ignore[index]
        for kind in ("action", "style")
    }
    print("styles", json.dumps(out), file=sys.stderr)
    return out


def guidance_runs(
    model: TediModel,
    step: int,
    classifier: MotionClassifier,
    actions: Sequence[str],
    scales: Sequence[float],
    minutes: float,
    medians: dict[str, float],
    seed: int,
) -> dict[str, object]:
    frames = round(minutes * 60 * model.config.fps)
    out: dict[str, object] = {}
    for w in scales:
        sampler = RollingSampler(model, step)
        streams = [
            sampler.start(seed + i, labels=ids(model, a), guidance=w) for i, a in enumerate(actions)
        ]
        motions = run_streams(model, sampler, streams, frames, f"guidance {w:g}")
        acc = [
            float(label_accuracy(classifier, m, a).action or 0)
            for a, m in zip(actions, motions, strict=True)
        ]
        speed = [float(root_relative_speed(m).mean()) / medians["walk"] for m in motions]
        out[f"{w:g}"] = {
            "action_accuracy_mean": round(statistics.fmean(acc), 3),
            "per_action": {a: round(x, 3) for a, x in zip(actions, acc, strict=True)},
            "speed_vs_walk_min": round(min(speed), 3),
            "speed_vs_walk": {a: round(x, 3) for a, x in zip(actions, speed, strict=True)},
        }
        print(f"guidance {w:g}", json.dumps(out[f"{w:g}"]), file=sys.stderr)
    out["cost"] = guidance_cost(model, step, actions, seed)
    return out


def guidance_cost(
    model: TediModel, step: int, actions: Sequence[str], seed: int, steps: int = 40
) -> dict[str, object]:
    """Seconds per step of one batch of streams: no labels, labels at w = 1, labels at w = 2."""
    kinds = {
        "no labels": (False, 1.0),
        "labels, w = 1": (True, 1.0),
        "labels, w = 2": (True, 2.0),
    }
    samplers, batches = {}, {}
    for name, (labelled, w) in kinds.items():
        sampler = RollingSampler(model, step)
        streams = [
            sampler.start(seed + i, labels=ids(model, a) if labelled else None, guidance=w)
            for i, a in enumerate(actions)
        ]
        while not all(torch.equal(st.levels, sampler.stairs) for st in streams):
            sampler.step(streams)
        samplers[name], batches[name] = sampler, streams
    times: dict[str, list[float]] = {name: [] for name in kinds}
    for _ in range(steps):  # interleaved, so that load on the machine hits every kind alike
        for name in kinds:
            started = time.perf_counter()
            samplers[name].step(batches[name])
            times[name].append(time.perf_counter() - started)
    base = statistics.median(times["no labels"])
    return {
        "streams": len(actions),
        "threads": torch.get_num_threads(),
        **{
            name: {
                "step_ms_median": round(1000 * statistics.median(t), 1),
                "ratio": round(statistics.median(t) / base, 2),
            }
            for name, t in times.items()
        },
    }


def _round(value: float | None) -> float | None:
    return None if value is None else round(value, 3)


def plot(report: dict[str, Any], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    long = report["long"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for action, run in long.items():
        rows = run["minutes"]
        minutes = [r["minute"] for r in rows]
        axes[0].plot(minutes, [r["speed_vs_walk"] for r in rows], marker=".", label=action)
        axes[1].plot(minutes, [r["action_accuracy"] for r in rows], marker=".", label=action)
    axes[0].axhline(0.5, color="k", lw=0.8, ls="--", label="bar (0.5)")
    axes[0].set_title("joint speed / real walking median, per minute")
    axes[1].set_title("classifier: share of windows with the requested action")
    for ax in axes:
        ax.set_xlabel("minute")
        ax.grid(alpha=0.3)
    axes[0].set_ylim(bottom=0)
    axes[1].set_ylim(0, 1)
    axes[0].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out / "labels-long.png", dpi=100)
    plt.close(fig)

    rows = report["switches"]["switches"]
    names = list(long)
    grid = torch.full((len(names), len(names)), float("nan"))
    for r in rows:
        value = r["frames_until_agreement"]
        grid[names.index(r["from"]), names.index(r["to"])] = (
            float("nan") if value is None else float(value)
        )
    fig, ax = plt.subplots(figsize=(7, 6))
    image = ax.imshow(grid.numpy(), cmap="viridis")
    ax.set_xticks(range(len(names)), names, rotation=45, ha="right")
    ax.set_yticks(range(len(names)), names)
    ax.set_xlabel("to")
    ax.set_ylabel("from")
    for i in range(len(names)):
        for j in range(len(names)):
            if i != j:
                v = grid[i, j]
                label = "-" if torch.isnan(v) else f"{int(v)}"
                ax.text(j, i, label, ha="center", va="center", fontsize=7, color="w")
    fig.colorbar(image, ax=ax, label="frames until the classifier agrees")
    ax.set_title("switches between locomotion actions (blank: never agreed)")
    fig.tight_layout()
    fig.savefig(out / "labels-switches.png", dpi=100)
    plt.close(fig)


def markdown(report: dict[str, Any], command: str) -> list[str]:
    """The "Action and style control" section of docs/evaluation.md."""
    clf = report["classifier"]
    per_action = report.get("classifier_per_action", {})
    per_style = report.get("classifier_per_style", {})
    lines = [
        "## Action and style control (the shipped model, conditioned)",
        "",
        "Written by `bench/labels.py` (kept when `tedi-eval report` rewrites this file):",
        "",
        f"    {command}",
        "",
        f"Checkpoint: {report['checkpoint']} (step {report['step']}), sampled as shipped "
        f"({', '.join(f'{k} {v}' for k, v in report['sampling'].items())}), foot lock on, "
        f"s = {report.get('frames_per_step', 1)}, seed {report['seed']}. Scored by the motion "
        "classifier (`tedi_core/evaluation/classifier.py`, `tedi-eval classifier`): trained on the "
        "training files, on real windows of the validation files it is right on the action "
        f"{clf['action_accuracy']:.1%} and on the style {clf['style_accuracy']:.1%} of the time "
        f"({clf['windows']} windows of {report.get('classifier_window', 60)} frames).",
        "",
    ]
    if "long" in report:
        minutes = max(len(r["minutes"]) for r in report["long"].values())
        lines += [
            f"### {minutes}-minute streams, one per locomotion action",
            "",
            "Joint speed is the mean root-relative joint speed as a ratio to the real walking "
            f"median ({report['real_speed_median']['walk']:.3f} sizes/s); the bar is 0.5 in "
            "every minute. Frozen: share of 2 s windows slower than 0.07 sizes/s. Accuracy: "
            "share of 2 s windows the classifier gives the requested action (real: its accuracy "
            "on that action's real validation windows). Root speed: the mean ground speed of "
            "the root as a ratio to the real median of that action's clips.",
            "",
            "| action | joint speed, minute by minute | lowest | frozen (max) | root speed vs "
            "real (mean) | accuracy | real |",
            "|---|---|---|---|---|---|---|",
        ]
        for action, run in report["long"].items():
            speeds = " ".join(f"{r['speed_vs_walk']:.3f}" for r in run["minutes"])
            frozen = max(r["frozen_share"] for r in run["minutes"])
            real = per_action.get(action, {}).get("accuracy")
            ground = statistics.fmean(r["root_speed_vs_own"] for r in run["minutes"])
            lines.append(
                f"| {action} | {speeds} | {run['min_speed_vs_walk']:.3f} | {frozen:.2f} | "
                f"{ground:.2f} | {run['action_accuracy']:.2f} | "
                f"{'-' if real is None else f'{real:.2f}'} |"
            )
        runs = report["long"]
        above = [a for a, r in runs.items() if r["min_speed_vs_walk"] >= 0.5]
        below = [f"{a} ({r['min_speed_vs_walk']:.3f})" for a, r in runs.items() if a not in above]
        ground = [
            statistics.fmean(m["root_speed_vs_own"] for m in r["minutes"]) for r in runs.values()
        ]
        frozen = max(m["frozen_share"] for r in runs.values() for m in r["minutes"])
        lines += [
            "",
            f"Every minute at least half the real walking median: {', '.join(above) or 'none'}; "
            f"below it in some minute: {', '.join(below) or 'none'}. No stream froze (largest "
            f"frozen share {frozen:.2f}). The joints keep moving, but the root covers "
            f"{min(ground):.2f}-{max(ground):.2f} of the real ground speed of its action "
            "(docs/model-card.md, known limits).",
            "",
            "![long streams](figures/labels-long.png)",
            "",
        ]
    if "switches" in report:
        sw = report["switches"]["summary"]
        lines += [
            "### Switching between locomotion actions",
            "",
            f"Every ordered pair of the actions above once ({sw['switches']} switches, "
            f"{report['switches']['hold']} frames per action, each switch planned in the buffer "
            "from K frames ahead). Frames until agreement: from the switch frame to the end of "
            f"the first 2 s window that the classifier gives the new action, {AGREE_HOLD} "
            "windows in a row. Peak jerk: the largest jerk from the first frame that shares the "
            f"buffer with the switch (n - K + 1 - w) to {AFTER_SWITCH} frames after it "
            f"({sw['span']} frames), against the real 95th percentile of jerk, the median "
            f"peak of real {sw['span']}-frame windows, and the peak of a window as long in "
            "the same stream with no switch near (steady).",
            "",
            "| switches | classifier agreed | frames until agreement: median / p90 | "
            "peak jerk: median / max | steady peak (median) | real: p95 / window peak | "
            "switches under the real p95 |",
            "|---|---|---|---|---|---|---|",
            f"| {sw['switches']} | {sw['agreed']} | {_num(sw['frames_until_agreement_median'])} "
            f"/ {_num(sw['frames_until_agreement_p90'])} | {sw['peak_jerk_median']:.0f} / "
            f"{sw['peak_jerk_max']:.0f} | {sw['steady_peak_jerk_median']:.0f} | "
            f"{sw['real_jerk_p95']:.0f} / {sw['real_window_peak_median']:.0f} | "
            f"{sw['under_real_p95']} |",
            "",
            "![switches](figures/labels-switches.png)",
            "",
            "![the first switch](figures/labels-switch-filmstrip.png)",
            "",
        ]
    if "styles" in report:
        lines += [
            "### Styles (action walk)",
            "",
            "Joint speed: the stream's mean root-relative joint speed against the real walking "
            "median; real walks: the median of that style's real walks. An unstyled stream may "
            "take any style's pace; a style sets it.",
            "",
            "| style | style accuracy | real | action accuracy (walk) | joint speed | real walks |",
            "|---|---|---|---|---|---|",
        ]
        for style, acc in report["styles"].items():
            if style == "mean":
                continue
            real = per_style.get(style, {}).get("accuracy")
            lines.append(
                f"| {style} | {_num(acc['style'], '.2f')} | "
                f"{'-' if real is None else f'{real:.2f}'} | {_num(acc['action'], '.2f')} | "
                f"{_num(acc.get('speed_vs_walk'), '.2f')} | "
                f"{_num(acc.get('real_speed_vs_walk'), '.2f')} |"
            )
        mean = report["styles"]["mean"]
        lines += [f"| mean | {mean['style']:.2f} | | {mean['action']:.2f} | | |", ""]
    if "guidance" in report:
        g = report["guidance"]
        cost = g["cost"]
        lines += [
            "### Classifier-free guidance",
            "",
            "Per scale w, the locomotion actions again: mean classifier accuracy and the lowest "
            "joint speed (ratio to the real walking median) over the streams.",
            "",
            "| w | action accuracy | lowest joint speed |",
            "|---|---|---|",
        ]
        for w, row in g.items():
            if w == "cost":
                continue
            lines.append(
                f"| {w} | {row['action_accuracy_mean']:.2f} | {row['speed_vs_walk_min']:.2f} |"
            )
        lines += [
            "",
            f"What guidance costs (one step of {cost['streams']} streams, "
            f"s = {report.get('frames_per_step', 1)}, "
            f"{cost['threads']} torch thread(s), median of interleaved steps):",
            "",
            "| streams | step (ms) | vs no labels |",
            "|---|---|---|",
        ]
        for name, row in cost.items():
            if isinstance(row, dict):
                lines.append(f"| {name} | {row['step_ms_median']} | {row['ratio']:.2f}x |")
        lines.append("")
    return lines


def _num(value: float | None, spec: str = ".0f") -> str:
    return "-" if value is None else format(value, spec)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", help="a conditioned model.pt (default: the bundled one)")
    parser.add_argument("--data", required=True, help="the data the model was trained on")
    parser.add_argument("--minutes", type=float, default=10.0, help="length of each long stream")
    parser.add_argument("--hold", type=int, default=450, help="frames per action when switching")
    parser.add_argument("--scales", default="0,1,2,3", help="guidance scales to compare")
    parser.add_argument("--guidance-minutes", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--parts", default="long,switches,styles,guidance")
    parser.add_argument("--frames-per-step", type=int, default=1, help="s of every stream")
    parser.add_argument(
        "--from-json",
        nargs="+",
        metavar="REPORT",
        help="run nothing: merge these reports (parts run apart) and write --json, --figures "
        "and --markdown from them",
    )
    parser.add_argument(
        "--advice",
        metavar="KEY=VALUE,...",
        help="override the checkpoint's sampling advice for every stream here "
        f"({', '.join(ADVICE_FIELDS)}; e.g. temperature=1.4,guidance=4)",
    )
    parser.add_argument("--json", help="write the report here")
    parser.add_argument("--figures", help="folder for labels-long.png and labels-switches.png")
    parser.add_argument(
        "--markdown", help="write the section into this evaluation.md (e.g. docs/evaluation.md)"
    )
    args = parser.parse_args()
    if args.from_json:
        report: dict[str, Any] = {}
        commands = []
        for path in args.from_json:
            part = json.loads(Path(path).read_text())
            commands.append(part.get("command", ""))
            scales = {**report.get("guidance", {}), **part.get("guidance", {})}  # split sweeps
            report |= part
            if scales:
                report["guidance"] = dict(sorted(scales.items(), key=lambda kv: kv[0] == "cost"))
        report["command"] = "\n    ".join(commands)
        return write(report, args)
    model = load_advised(parser, args.checkpoint, args.advice)
    step = args.frames_per_step
    actions = [a for a in LOCOMOTION if a in model.config.vocabulary.actions]
    fps = model.config.fps
    classifier = cached_classifier(args.data)
    span = model.config.window - 1 + RollingSampler(model, step).smoothing + AFTER_SWITCH
    real = real_speeds(args.data, fps, span)
    medians, roots, real_jerk = real.medians, real.roots, real.jerk
    parts = set(args.parts.split(","))
    report: dict[str, object] = {
        "checkpoint": args.checkpoint or "bundled default",
        "step": model.step,
        "sampling": model.advice.to_dict(),
        "seed": args.seed,
        "real_speed_median": {a: round(medians[a], 4) for a in ["walk", *actions] if a in medians},
        "classifier": {  # on real windows of the validation files
            k: v for k, v in classifier.report.items() if not isinstance(v, dict | list)
        },
        "classifier_window": classifier.config.window,
        "classifier_per_action": classifier.report.get("per_action", {}),
        "classifier_per_style": classifier.report.get("per_style", {}),
    }
    if "long" in parts:
        report["real_root_speed_median"] = {a: round(roots[a], 3) for a in actions}
        report["long"] = long_runs(
            model, step, classifier, actions, args.minutes, medians, roots, args.seed
        )
    if "switches" in parts:
        report["switches"] = switch_runs(
            model,
            step,
            classifier,
            actions,
            args.hold,
            real_jerk,
            args.seed,
            Path(args.figures) if args.figures else None,
        )
    if "styles" in parts:
        styles = [x for x in STYLES if x in model.config.vocabulary.styles]
        report["styles"] = style_runs(
            model, step, classifier, styles, args.guidance_minutes, real, args.seed
        )
    if "guidance" in parts:
        scales = [float(x) for x in args.scales.split(",")]
        report["guidance"] = guidance_runs(
            model, step, classifier, actions, scales, args.guidance_minutes, medians, args.seed
        )
    report["frames_per_step"] = step
    report["command"] = "python bench/labels.py " + " ".join(sys.argv[1:])
    return write(report, args)


def write(report: dict[str, Any], args: argparse.Namespace) -> int:
    write_json(report, args.json)
    if args.figures and "long" in report and "switches" in report:
        Path(args.figures).mkdir(parents=True, exist_ok=True)
        plot(report, Path(args.figures))
    if args.markdown:
        replace_kept_section(Path(args.markdown), markdown(report, report["command"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
