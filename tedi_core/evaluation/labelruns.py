"""Action and style control of a conditioned model: long labelled streams, styles, guidance.

Every stream goes out as the server sends it (streams.py: the model's sampling advice, foot
lock on) at s = LabelBench.frames_per_step, and is scored by the motion classifier
(classifier.py) and against the real clips (realdata.py). Stream i of a batch has seed
LabelBench.seed + i. Label switches are switching.py's. bench/labels.py writes the reports.

- long_runs: one stream per action, `minutes` long. Per minute: mean root-relative joint speed
  against the real walking median and against the action's own, the share of frozen 2 s
  windows (mean joint speed under STILL_SPEED), the root's ground speed against the action's
  real median, and the classifier's accuracy on the requested action.
- style_runs: action "walk" in each style: accuracy on style and action, and joint speed
  against the real walks of that style.
- guidance_runs: the actions at each classifier-free guidance scale: accuracy and joint speed;
  guidance_cost: the sampler's time per step without labels, and with labels at w = 1 and 2.
"""

from __future__ import annotations

import json
import logging
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypedDict

import torch

from tedi_core.data.motion import Motion, root_relative_speed
from tedi_core.evaluation.classifier import MotionClassifier, label_accuracy
from tedi_core.evaluation.realdata import RealReference, root_speed
from tedi_core.evaluation.streams import ids, run_streams
from tedi_core.model.checkpoint import TediModel
from tedi_core.sampling.sampler import RollingSampler, Stream

log = logging.getLogger(__name__)

STILL_SPEED = 0.07  # sizes/s: TrainConfig.still_speed, below it a 2 s window is frozen
FROZEN_WINDOW = 60  # frames per window of the frozen share
COST_STEPS = 40  # timed steps of each kind in guidance_cost


@dataclass(frozen=True)
class LabelBench:
    """What every run of labelled streams shares."""

    model: TediModel  # a conditioned model, its advice as the streams are sampled
    frames_per_step: int  # s of every stream
    classifier: MotionClassifier  # scores the streams' labels
    seed: int  # stream i of a batch has seed + i

    def sampler(self) -> RollingSampler:
        """A fresh sampler of the model at s, as advised (each run steps its own batch)."""
        return RollingSampler(self.model, self.frames_per_step)

    @property
    def minute(self) -> int:
        """Frames per minute at the model's fps."""
        return round(60 * self.model.config.fps)


def rounded(value: float | None) -> float | None:
    """`value` to 3 decimals for a report (None stays None)."""
    return None if value is None else round(value, 3)


def long_runs(
    bench: LabelBench, actions: Sequence[str], minutes: float, real: RealReference
) -> dict[str, object]:
    """Per action, its stream's minute rows and totals (see the module docstring)."""
    model, minute = bench.model, bench.minute
    sampler = bench.sampler()
    streams = [sampler.start(bench.seed + i, labels=ids(model, a)) for i, a in enumerate(actions)]
    motions = run_streams(sampler, streams, round(minutes * minute), "long streams")
    out: dict[str, object] = {}
    for action, motion in zip(actions, motions, strict=True):
        rows = minute_rows(bench, motion, action, real)
        out[action] = {
            "minutes": rows,
            "min_speed_vs_walk": min(r["speed_vs_walk"] for r in rows),
            "action_accuracy": rounded(label_accuracy(bench.classifier, motion, action).action),
            "finite": bool(torch.isfinite(motion.root_positions).all()),
        }
        log.info("%s %s", action, json.dumps(out[action]))
    return out


class MinuteRow(TypedDict):
    """One minute of a long stream (long_runs)."""

    minute: int  # from 1
    speed_vs_walk: float  # mean root-relative joint speed / the real walking median
    speed_vs_own: float  # ... / the real median of the stream's action
    frozen_share: float  # share of FROZEN_WINDOW-frame windows slower than STILL_SPEED
    root_speed_vs_own: float  # mean ground speed of the root / the action's real median
    action_accuracy: float | None  # share of classifier windows with the requested action


def minute_rows(
    bench: LabelBench, motion: Motion, action: str, real: RealReference
) -> list[MinuteRow]:
    """One row per whole minute of a stream of `action`."""
    minute, walk = bench.minute, real.medians["walk"]
    speed = root_relative_speed(motion).double()
    ground = root_speed(motion)
    rows: list[MinuteRow] = []
    for start in range(0, motion.num_frames - minute + 1, minute):
        part = speed[start : start + minute]
        windows = part[: len(part) // FROZEN_WINDOW * FROZEN_WINDOW]
        windows = windows.reshape(-1, FROZEN_WINDOW).mean(dim=1)
        accuracy = label_accuracy(bench.classifier, motion.slice(start, start + minute), action)
        rows.append(
            MinuteRow(
                minute=start // minute + 1,
                speed_vs_walk=round(float(part.mean()) / walk, 3),
                speed_vs_own=round(float(part.mean()) / real.medians[action], 3),
                frozen_share=round(float((windows < STILL_SPEED).double().mean()), 3),
                root_speed_vs_own=round(
                    float(ground[start : start + minute].mean()) / real.roots[action], 3
                ),
                action_accuracy=rounded(accuracy.action),
            )
        )
    return rows


def speed_per_minute(motion: Motion, walk: float) -> list[float]:
    """Each whole minute's mean root-relative joint speed over `walk` (the real walking median),
    as minute_rows' speed_vs_walk."""
    minute = round(60 * motion.fps)
    speed = root_relative_speed(motion).double()
    return [
        round(float(speed[i : i + minute].mean()) / walk, 3)
        for i in range(0, motion.num_frames - minute + 1, minute)
    ]


def style_runs(
    bench: LabelBench, styles: Sequence[str], minutes: float, real: RealReference
) -> dict[str, object]:
    """Per style, the walk stream's accuracy on style and action and its joint speed; and the
    mean accuracies ("mean")."""
    model = bench.model
    frames = round(minutes * 60 * model.config.fps)
    sampler = bench.sampler()
    streams = [
        sampler.start(bench.seed + i, labels=ids(model, "walk", st)) for i, st in enumerate(styles)
    ]
    motions = run_streams(sampler, streams, frames, "styles")
    walk = real.medians["walk"]
    rows: dict[str, dict[str, float | None]] = {}
    for style, motion in zip(styles, motions, strict=True):
        acc = label_accuracy(bench.classifier, motion, "walk", style)
        speed = float(root_relative_speed(motion).mean())
        rows[style] = {
            "action": rounded(acc.action),
            "style": rounded(acc.style),
            "speed_vs_walk": round(speed / walk, 3),
            "real_speed_vs_walk": rounded(
                real.walk_styles[style] / walk if style in real.walk_styles else None
            ),
        }
    out: dict[str, object] = dict(rows)
    out["mean"] = {
        kind: round(statistics.fmean(float(v[kind] or 0) for v in rows.values()), 3)
        for kind in ("action", "style")
    }
    log.info("styles %s", json.dumps(out))
    return out


def guidance_runs(
    bench: LabelBench,
    actions: Sequence[str],
    scales: Sequence[float],
    minutes: float,
    real: RealReference,
) -> dict[str, object]:
    """Per guidance scale w (key f"{w:g}"), accuracy and joint speed of one stream per action;
    and what guidance costs ("cost", guidance_cost)."""
    model = bench.model
    frames = round(minutes * 60 * model.config.fps)
    walk = real.medians["walk"]
    out: dict[str, object] = {}
    for w in scales:
        sampler = bench.sampler()
        streams = [
            sampler.start(bench.seed + i, labels=ids(model, a), guidance=w)
            for i, a in enumerate(actions)
        ]
        motions = run_streams(sampler, streams, frames, f"guidance {w:g}")
        acc = [
            float(label_accuracy(bench.classifier, m, a).action or 0)
            for a, m in zip(actions, motions, strict=True)
        ]
        speed = [float(root_relative_speed(m).mean()) / walk for m in motions]
        out[f"{w:g}"] = {
            "action_accuracy_mean": round(statistics.fmean(acc), 3),
            "per_action": {a: round(x, 3) for a, x in zip(actions, acc, strict=True)},
            "speed_vs_walk_min": round(min(speed), 3),
            "speed_vs_walk": {a: round(x, 3) for a, x in zip(actions, speed, strict=True)},
        }
        log.info("guidance %s %s", f"{w:g}", json.dumps(out[f"{w:g}"]))
    out["cost"] = guidance_cost(bench, actions)
    return out


COST_KINDS = {  # name -> (labelled, guidance scale w)
    "no labels": (False, 1.0),
    "labels, w = 1": (True, 1.0),
    "labels, w = 2": (True, 2.0),
}


def guidance_cost(
    bench: LabelBench, actions: Sequence[str], steps: int = COST_STEPS
) -> dict[str, object]:
    """Milliseconds per step of one batch of streams (one per action) of each COST_KINDS kind,
    the median of `steps` steps measured interleaved, and its ratio to no labels."""
    batches = {name: _streaming(bench, actions, *kind) for name, kind in COST_KINDS.items()}
    times: dict[str, list[float]] = {name: [] for name in COST_KINDS}
    for _ in range(steps):  # interleaved, so that load on the machine hits every kind alike
        for name, (sampler, streams) in batches.items():
            started = time.perf_counter()
            sampler.step(streams)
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


def _streaming(
    bench: LabelBench, actions: Sequence[str], labelled: bool, w: float
) -> tuple[RollingSampler, list[Stream]]:
    """A sampler and one stream per action, warmed up to the staircase."""
    model = bench.model
    sampler = bench.sampler()
    streams = [
        sampler.start(bench.seed + i, labels=ids(model, a) if labelled else None, guidance=w)
        for i, a in enumerate(actions)
    ]
    while not all(torch.equal(st.levels, sampler.stairs) for st in streams):
        sampler.step(streams)
    return sampler, streams
