"""Where a stream's speed goes: the same seeded streams under sampling variants, per action.

For each model and each variant (an override of its sampling advice; "shipped" overrides
nothing), one batch of labelled streams, one per (action, seed), stepped together at s =
frames_per_step. Each stream's features are decoded twice, with the foot lock and without, so
the lock is measured on the very same frames. Every variant draws the same seeds, so a
difference between two variants is what their settings do to those streams. Per stream:

- root: the root's mean ground speed over the real median of its action (realdata.py);
- joints, joints_locked: the mean root-relative joint speed over the action's real median,
  without and with the foot lock;
- jerk: the mean jerk without the lock over the median of the real clips' mean jerk of the
  action (the raw network's figure, when the variant turns smoothing and guidance off);
- turn: the mean turn of the root's path (realdata.path_turn) over the real median of the
  action: a walk whose heading sways zigzags, and reads far above 1 here (None for a stream
  too short to turn, or an action whose real clips never travel);
- accuracy: with a motion classifier, the share of its windows of the locked stream that it
  calls the requested action (None without one, or for a stream shorter than its window).

bench/speed.py runs it and writes the JSON and the tables.
"""

from __future__ import annotations

import statistics
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

from tqdm import tqdm

from tedi_core.data.motion import Motion, root_relative_speed
from tedi_core.evaluation.classifier import MotionClassifier, label_accuracy
from tedi_core.evaluation.metrics import jerk
from tedi_core.evaluation.realdata import RealReference, path_turn, root_speed
from tedi_core.evaluation.streams import ids, with_advice
from tedi_core.model.checkpoint import TediModel
from tedi_core.sampling.footlock import FootLockConfig
from tedi_core.sampling.generate import decode_generated, emitted_features
from tedi_core.sampling.sampler import RollingSampler

# name -> advice override ("key=value,..."); the raw network has no smoothing, no temperature
# and no guidance (w = 1 runs the conditioned row alone)
VARIANTS = {
    "shipped": "",
    "no smoothing": "smoothing=0",
    "temperature 1": "temperature=1",
    "guidance 1": "guidance=1",
    "raw network": "temperature=1,smoothing=0,guidance=1",
}
FIGURES = ("root", "joints", "joints_locked", "jerk", "turn", "accuracy")


@dataclass(frozen=True)
class SpeedRow:
    """One stream's figures (see the module docstring), ratios to the real clips."""

    model: str
    variant: str
    action: str
    seed: int
    root: float
    joints: float
    joints_locked: float
    jerk: float
    turn: float | None = None
    accuracy: float | None = None


def speed_rows(
    model: TediModel,
    name: str,
    variants: dict[str, str],
    actions: Sequence[str],
    seeds: Sequence[int],
    frames: int,
    real: RealReference,
    frames_per_step: int = 1,
    classifier: MotionClassifier | None = None,
) -> list[SpeedRow]:
    """The rows of `model` (called `name` in them), every variant, action and seed."""
    rows: list[SpeedRow] = []
    plan = [(a, seed) for a in actions for seed in seeds]
    for variant, spec in variants.items():
        advised = with_advice(model, spec) if spec else model
        sampler = RollingSampler(advised, frames_per_step)
        streams = [sampler.start(seed, labels=ids(advised, a)) for a, seed in plan]
        with tqdm(
            total=frames * len(streams), desc=f"{name}: {variant}", unit="frame", file=sys.stderr
        ) as bar:
            features = emitted_features(sampler, streams, frames, bar.update)
        for (action, seed), feats in zip(plan, features, strict=True):
            raw = decode_generated(advised, feats)
            locked = decode_generated(advised, feats, None, FootLockConfig())
            row = _row(name, variant, action, seed, raw, locked, real)
            if classifier is not None and locked.num_frames >= classifier.config.window:
                accuracy = label_accuracy(classifier, locked, action).action
                row = replace(row, accuracy=None if accuracy is None else round(accuracy, 3))
            rows.append(row)
    return rows


def _row(
    name: str,
    variant: str,
    action: str,
    seed: int,
    raw: Motion,
    locked: Motion,
    real: RealReference,
) -> SpeedRow:
    joints = real.medians[action]
    turns, real_turn = path_turn(raw), real.turns.get(action)
    turn = float(turns.mean()) / real_turn if turns.numel() and real_turn else None
    return SpeedRow(
        model=name,
        variant=variant,
        action=action,
        seed=seed,
        root=round(float(root_speed(raw).mean()) / real.roots[action], 3),
        joints=round(float(root_relative_speed(raw).double().mean()) / joints, 3),
        joints_locked=round(float(root_relative_speed(locked).double().mean()) / joints, 3),
        jerk=round(float(jerk(raw).double().mean()) / real.action_jerk[action], 3),
        turn=None if turn is None else round(turn, 3),
    )


def summary(rows: Sequence[SpeedRow]) -> list[dict[str, Any]]:
    """Per (model, variant), in the rows' order: each figure's mean over the seeds per action,
    and the lowest, mean and highest of those over the actions."""
    groups: dict[tuple[str, str], list[SpeedRow]] = {}
    for row in rows:
        groups.setdefault((row.model, row.variant), []).append(row)
    out = []
    for (model, variant), group in groups.items():
        actions = list(dict.fromkeys(r.action for r in group))
        per_action = {
            a: {f: _mean([getattr(r, f) for r in group if r.action == a]) for f in FIGURES}
            for a in actions
        }
        spread = {f: _spread([v[f] for v in per_action.values()]) for f in FIGURES}
        out.append({"model": model, "variant": variant, "actions": per_action, **spread})
    return out


def _mean(values: Sequence[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return round(statistics.mean(known), 3) if known else None


def _spread(values: Sequence[float | None]) -> dict[str, float | None]:
    known = [v for v in values if v is not None]
    if not known:
        return {"min": None, "mean": None, "max": None}
    return {"min": min(known), "mean": _mean(known), "max": max(known)}


def _cell(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def markdown(groups: Sequence[dict[str, Any]]) -> str:
    """The summary as two tables: the spread over actions per variant, then each action as
    shipped."""
    head = "| root | joints | joints, foot lock | jerk | path turn | action accuracy |"
    rule = "|---|---|---|---|---|---|---|---|"
    lines = [f"| model | variant {head}", rule]
    for g in groups:
        cells = [
            f"{_cell(g[f]['min'])}-{_cell(g[f]['max'])} ({_cell(g[f]['mean'])})"
            if g[f]["min"] is not None
            else "-"
            for f in FIGURES
        ]
        lines.append(f"| {g['model']} | {g['variant']} | " + " | ".join(cells) + " |")
    lines += ["", f"| model | action {head}", rule]
    for g in groups:
        if g["variant"] != "shipped":
            continue
        for action, v in g["actions"].items():
            cells = [_cell(v[f]) for f in FIGURES]
            lines.append(f"| {g['model']} | {action} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def as_dicts(rows: Sequence[SpeedRow]) -> list[dict[str, Any]]:
    return [asdict(r) for r in rows]
