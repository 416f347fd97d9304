"""Switching a conditioned model's action mid-stream: how soon it follows, how hard it jerks.

Every ordered pair of actions is switched once: an Eulerian circuit through them
(`euler_circuit`), cut into streams of `hold` frames per action, each switch planned in the
buffer (set_labels at its frame, scheduled K frames ahead). Per switch: frames from the switch
until the classifier agrees with the new action, AGREE_HOLD windows in a row
(classifier.frames_until_agreement), and the peak jerk (PJ) from the first frame that shares
the buffer with the switch to AFTER_SWITCH frames after it, against a window as long in the
same stream with no switch near, and the real data's jerk (realdata.py).
"""

from __future__ import annotations

import json
import logging
import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypedDict

import torch

from tedi_core.data.motion import Motion
from tedi_core.evaluation.classifier import frames_until_agreement
from tedi_core.evaluation.labelruns import LabelBench
from tedi_core.evaluation.metrics import jerk
from tedi_core.evaluation.streams import ids, run_streams
from tedi_core.sampling.sampler import RollingSampler

log = logging.getLogger(__name__)

AFTER_SWITCH = 60  # frames after a switch that its transition window reaches
AGREE_HOLD = 10  # the classifier must say the new action for this many windows in a row
CALM_GAP = 20  # frames between a transition window and the steady one after it

SwitchRow = TypedDict(
    "SwitchRow",
    {
        "from": str,
        "to": str,
        "frame": int,  # the switch frame n: frames from n on carry the new action
        "frames_until_agreement": int | None,  # None: the classifier never agreed
        "peak_jerk": float,  # sizes/s^3, over the transition window
        "steady_peak_jerk": float,  # over a window as long, no switch near
    },
)


@dataclass(frozen=True)
class SwitchRuns:
    """The switching streams: their report (JSON), their motions and their action plans."""

    report: dict[str, object]  # "summary", "switches" (SwitchRow each) and "hold"
    motions: list[Motion]  # per stream
    plans: list[list[str]]  # per stream, its actions in order, `hold` frames each
    hold: int  # frames per action: switch j of a stream is at frame j * hold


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


def switch_plans(actions: Sequence[str]) -> list[list[str]]:
    """The circuit through `actions` cut into streams of len(actions) - 1 switches each (the
    last may hold fewer); each stream starts with the action the one before ended on."""
    circuit = [actions[i] for i in euler_circuit(len(actions))]
    per_stream = len(actions) - 1
    return [circuit[i : i + per_stream + 1] for i in range(0, len(circuit) - 1, per_stream)]


def first_affected(sampler: RollingSampler) -> int:
    """Frames before a switch that it may change: the buffer's K - 1 and the smoothing's w."""
    return sampler.k - 1 + sampler.smoothing


def switch_span(sampler: RollingSampler) -> int:
    """Frames of a switch's transition window, in which its peak jerk is taken."""
    return first_affected(sampler) + AFTER_SWITCH


def min_hold(sampler: RollingSampler) -> int:
    """The fewest frames per action that leave a steady window between two switches."""
    return switch_span(sampler) + AFTER_SWITCH + CALM_GAP + first_affected(sampler)


def switch_runs(
    bench: LabelBench, actions: Sequence[str], hold: int, real_jerk: dict[str, float]
) -> SwitchRuns:
    """Every ordered pair of `actions` switched once, `hold` frames per action; `real_jerk`
    as RealReference.jerk. Raises ValueError for a `hold` under min_hold."""
    model = bench.model
    sampler = bench.sampler()
    if hold < min_hold(sampler):
        raise ValueError(f"hold must be at least {min_hold(sampler)} frames, got {hold}")
    plans = switch_plans(actions)
    streams = []
    for i, plan in enumerate(plans):
        stream = sampler.start(bench.seed + i, labels=ids(model, plan[0]))
        for j, action in enumerate(plan[1:], start=1):
            sampler.set_labels(stream, ids(model, action), frame=j * hold)
        streams.append(stream)
    frames = hold * len(actions)
    motions = run_streams(sampler, streams, frames, "switching streams")
    rows = [
        row
        for plan, motion in zip(plans, motions, strict=True)
        for row in _switch_rows(bench, sampler, plan, motion, hold)
    ]
    summary = switch_summary(rows, switch_span(sampler), real_jerk)
    log.info("switches %s", json.dumps(summary))
    report: dict[str, object] = {"summary": summary, "switches": rows, "hold": hold}
    return SwitchRuns(report, motions, plans, hold)


def _switch_rows(
    bench: LabelBench, sampler: RollingSampler, plan: list[str], motion: Motion, hold: int
) -> list[SwitchRow]:
    """One row per switch of a stream that holds each action of `plan` for `hold` frames."""
    before, span = first_affected(sampler), switch_span(sampler)
    j_curve = jerk(motion).double()
    rows: list[SwitchRow] = []
    for j in range(1, len(plan)):
        n = j * hold
        until = n + hold if j + 1 < len(plan) else None
        agree = frames_until_agreement(bench.classifier, motion, n, plan[j], AGREE_HOLD, until)
        lo, hi = max(0, n - before), min(j_curve.numel(), n + AFTER_SWITCH)
        calm = n + AFTER_SWITCH + CALM_GAP  # a window as long, inside the segment, no switch near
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
    return rows


def switch_summary(
    rows: Sequence[SwitchRow], span: int, real_jerk: dict[str, float]
) -> dict[str, object]:
    """The switches' figures together: agreement, peak jerk against the steady and real."""
    agreed = [a for r in rows if (a := r["frames_until_agreement"]) is not None]
    peaks = [float(r["peak_jerk"]) for r in rows]
    steady = [float(r["steady_peak_jerk"]) for r in rows]
    p90 = torch.quantile(torch.tensor(agreed, dtype=torch.float64), 0.9) if agreed else None
    return {
        "switches": len(rows),
        "agreed": len(agreed),
        "frames_until_agreement_median": statistics.median(agreed) if agreed else None,
        "frames_until_agreement_p90": None if p90 is None else float(p90),
        "peak_jerk_median": statistics.median(peaks),
        "peak_jerk_max": max(peaks),
        "steady_peak_jerk_median": statistics.median(steady),
        "span": span,
        "real_jerk_p95": round(real_jerk["p95"], 1),
        "real_window_peak_median": round(real_jerk["window_peak_median"], 1),
        "under_real_p95": sum(p <= real_jerk["p95"] for p in peaks),
    }
