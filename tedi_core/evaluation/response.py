"""How fast a stream does what it is asked: live commands and label switches, measured.

Each case runs one stream (the model's sampling advice, foot lock on, as the server sends it):
LEAD frames in a steady state, then one request just before frame T = LEAD leaves the buffer,
then AFTER frames more. Cases (the "from" state, then the request):

    walk-run, run-walk     walking (running), asked to run (walk)
    walk-stand, stand-walk walking, asked to stop; standing, asked to walk
    turn-90, reversal      walking, asked to walk at 90 (180) degrees to the left

each either by live command (`RollingSampler.steer` with the gait its speed picks, as the
server does for a session whose client set no action) or by label (a quick switch,
`RollingSampler.switch_labels`: the action relabelled at once and the root paced at its real
speed). Turns have no label: the vocabulary carries no direction.

Per case, from the request on (frame T):
    - `half`, `ninety`: frames until the ground speed has gone half-way (90 %) from its value
      before the request to the new one, and stays past it for HOLD frames; for turns, the
      direction of travel. Speeds are means over a centred SPEED_WINDOW frames (a step of a
      walk), directions those of the root's displacement over the same window. The new speed
      is the command's, or for a label the stream's own in the steady span after the switch.
    - `peak_jerk`: the highest jerk (metrics.jerk) in the JERK_SPAN frames from T, against the
      real data's 95th percentile over every clip and over the clips of the actions involved
      (a run jerks more than a walk: real runs' p95 is about twice real walks');
    - `skating`: the foot skating ratio (metrics.foot_skate) over the same span, against the
      real clips of the actions involved;
    - `steady_error`: |steady speed - commanded| / commanded over the STEADY span (commands
      that move only).
The real references need the data the model was trained on; without it they are null.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from tedi_core.data.dataset import Corpus
from tedi_core.data.features import decode_motion
from tedi_core.data.labels import ACTION_KEY
from tedi_core.data.motion import Motion
from tedi_core.evaluation.metrics import foot_skate, jerk
from tedi_core.evaluation.realdata import MIN_FRAMES, root_speed
from tedi_core.model.checkpoint import TediModel
from tedi_core.model.gaits import Gaits
from tedi_core.sampling.footlock import FootLockConfig
from tedi_core.sampling.generate import decode_generated
from tedi_core.sampling.sampler import RollingSampler, Stream

LEAD = 240  # frames of the "from" state before the request
AFTER = 150  # frames after it
SPEED_WINDOW = 15  # frames of a centred mean of speed and direction (about one step)
HOLD = 5  # frames a crossing must hold to count
JERK_SPAN = 60  # frames from the request over which jerk and skating are taken (2 s)
STEADY = (90, 150)  # frames after the request: the steady state
BARS = {"half": 15, "ninety": 45, "steady_error": 0.15, "jerk_ratio": 1.5, "skating_ratio": 1.5}


@dataclass(frozen=True)
class Case:
    name: str
    before: str | None  # gait before the request (None: standing)
    after: str | None  # gait after it
    turn: float = 0.0  # degrees to the left of the first direction


CASES = (
    Case("walk-run", "walk", "run"),
    Case("run-walk", "run", "walk"),
    Case("walk-stand", "walk", None),
    Case("stand-walk", None, "walk"),
    Case("turn-90", "walk", "walk", 90.0),
    Case("reversal", "walk", "walk", 180.0),
)
MODES = ("command", "label")


@dataclass(frozen=True)
class RealGaits:
    """Per action of the real data: 95th percentile of jerk, mean skating ratio."""

    jerk_p95: dict[str, float]
    jerk_p95_all: float
    skating: dict[str, float]


def real_gaits(corpus: Corpus, actions: set[str]) -> RealGaits:
    """The references of `actions` from the clips of at least MIN_FRAMES frames."""
    jerks: dict[str, list[Tensor]] = {}
    every: list[Tensor] = []
    skates: dict[str, list[float]] = {}
    for clip, feats in zip(corpus.clips, corpus.features, strict=True):
        if feats.shape[0] < MIN_FRAMES:
            continue
        motion = decode_motion(feats.double(), corpus.skeleton, corpus.fps)
        j = jerk(motion).double()
        every.append(j)
        action = clip.labels.get(ACTION_KEY, "")
        if action in actions:
            jerks.setdefault(action, []).append(j)
            skates.setdefault(action, []).append(foot_skate(motion))
    return RealGaits(
        jerk_p95={a: float(torch.quantile(torch.cat(v), 0.95)) for a, v in jerks.items()},
        jerk_p95_all=float(torch.quantile(torch.cat(every), 0.95)),
        skating={a: statistics.mean(v) for a, v in skates.items()},
    )


def response_bench(
    model: TediModel,
    seeds: tuple[int, ...] = (5,),
    corpus: Corpus | None = None,
    cases: tuple[Case, ...] = CASES,
    modes: tuple[str, ...] = MODES,
    on_case: Callable[[dict[str, Any]], None] | None = None,
    on_motion: Callable[[Case, str, int, Motion], None] | None = None,
) -> dict[str, Any]:
    """The report of every case, mode and seed (the module doc), all streams stepped as one
    batch; `corpus`: the real data (None: no real references, no verdict); `on_case` is given
    each row, `on_motion` each stream's motion (case, mode, seed, motion: the request at
    frame LEAD)."""
    sampler = RollingSampler(model, 1)
    gaits = sampler.gaits
    if gaits is None or not model.config.vocabulary:
        raise ValueError("the response bench needs a conditioned model with a gait speed table")
    involved = {g for c in cases for g in (c.before, c.after) if g is not None}
    real = None if corpus is None else real_gaits(corpus, involved)
    runs = [
        (c, m, seed)
        for seed in seeds
        for c in cases
        for m in modes
        if not (m == "label" and c.turn)
    ]
    streams, requests = [], []
    for case, mode, seed in runs:
        st, request = _setup(sampler, gaits, case, mode, seed)
        streams.append(st)
        requests.append(request)
    started = time.perf_counter()
    features = _step(sampler, streams, requests)
    seconds = time.perf_counter() - started
    rows = []
    for (case, mode, seed), feats in zip(runs, features, strict=True):
        motion = decode_generated(model, feats, None, FootLockConfig())
        row = {"seed": seed, **_measure(model, gaits, case, mode, motion, real)}
        rows.append(row)
        if on_case is not None:
            on_case(row)
        if on_motion is not None:
            on_motion(case, mode, seed, motion)
    summary = _summary(rows)
    return {
        "seeds": list(seeds),
        "frames_per_step": 1,
        "lead_frames": LEAD,
        "after_frames": AFTER,
        "bars": BARS,
        "real": None if real is None else _real_json(real),
        "summary": summary,
        "cases": rows,
        "extra_forward_passes_per_command": 0,
        "seconds": round(seconds, 1),
        "passed": all(r["passed"] for r in summary) if real is not None else None,
    }


def _summary(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per case and mode, the worst over seeds of each figure (None: a crossing never came)."""
    out = []
    keys = sorted({(r["case"], r["mode"]) for r in rows}, key=lambda k: _order(*k))
    for case, mode in keys:
        group = [r for r in rows if (r["case"], r["mode"]) == (case, mode)]
        worst: dict[str, Any] = {"case": case, "mode": mode, "seeds": len(group)}
        for key in ("half", "ninety"):
            values = [r[key] for r in group]
            worst[key] = None if None in values else max(values)
        for key in (
            "steady_error",
            "jerk_ratio",
            "jerk_ratio_all_data",
            "skating_ratio",
            "jerk_ratio_before",
            "skating_ratio_before",
        ):
            values = [r[key] for r in group if r.get(key) is not None]
            worst[key] = max(values) if values else None
        worst["passed"] = all(r["passed"] for r in group)
        out.append(worst)
    return out


def _order(case: str, mode: str) -> tuple[int, int]:
    return [c.name for c in CASES].index(case), list(MODES).index(mode)


def _velocity(speed: float, angle: float) -> tuple[float, float]:
    """(x, z) of `speed` in direction `angle` (radians, atan2(x, z))."""
    return speed * math.sin(angle), speed * math.cos(angle)


def _setup(
    sampler: RollingSampler, gaits: Gaits, case: Case, mode: str, seed: int
) -> tuple[Stream, Callable[[Stream], None]]:
    """The stream in the case's "from" state and the request made at frame LEAD."""
    model = sampler.model
    vocab = model.config.vocabulary
    size = model.skeleton.size()

    def ids(action: str | None) -> Tensor:
        return vocab.encode(action, None)

    def speed(gait: str | None) -> float:
        return (gaits.speed_of(gait) or 0.0) * size

    stream = sampler.start(seed, labels=ids(case.before), warmup_stride=8)
    if mode == "command":
        sampler.steer(stream, _velocity(speed(case.before), 0.0))

        def command(st: Stream) -> None:
            angle = math.radians(case.turn)
            if case.before is None:  # standing: set off the way the body faces
                yaw = sampler.steering.read(st.head + 1, st.command, st.buffer, 1)[2]
                angle += yaw or 0.0
            frame = sampler.steer(st, _velocity(speed(case.after), angle))
            if case.after != case.before:
                sampler.set_labels(st, ids(gaits.action_for(speed(case.after) / size)), frame)

        return stream, command
    sampler.switch_labels(stream, ids(case.before))

    def switch(st: Stream) -> None:
        sampler.switch_labels(st, ids(case.after))

    return stream, switch


def _step(
    sampler: RollingSampler, streams: list[Stream], requests: list[Callable[[Stream], None]]
) -> list[Tensor]:
    """(LEAD + AFTER, C) raw features per stream, each request made when frame LEAD is next."""
    total = LEAD + AFTER
    kept: list[list[Tensor]] = [[] for _ in streams]
    counts = [0] * len(streams)
    asked = [False] * len(streams)
    while min(counts) < total:
        for i, st in enumerate(streams):
            if not asked[i] and st.head == LEAD:
                requests[i](st)
                asked[i] = True
        for i, out in enumerate(sampler.step(streams)):
            if out.emitted:
                kept[i].append(out.frames)
                counts[i] += out.frames.shape[0]
    denormalize = sampler.model.normalizer.denormalize
    return [denormalize(torch.cat(parts)[:total]) for parts in kept]


def _centred(values: Tensor, window: int) -> Tensor:
    """(N,) centred moving mean (edges: the window cut to the data)."""
    kernel = torch.ones(1, 1, window, dtype=values.dtype)
    pad = window // 2
    ones = torch.ones_like(values)
    num = torch.nn.functional.conv1d(values[None, None], kernel, padding=pad)[0, 0]
    den = torch.nn.functional.conv1d(ones[None, None], kernel, padding=pad)[0, 0]
    return num / den


def _crossing(progress: Tensor, level: float) -> int | None:
    """Frames from the request until progress (from frame T on) reaches `level` for HOLD."""
    above = progress >= level
    for f in range(int(above.numel()) - HOLD + 1):
        if bool(above[f : f + HOLD].all()):
            return f
    return None


def _measure(
    model: TediModel,
    gaits: Gaits,
    case: Case,
    mode: str,
    motion: Motion,
    real: RealGaits | None,
) -> dict[str, Any]:
    size = model.skeleton.size()
    speed = _centred(root_speed(motion) * size, SPEED_WINDOW)  # (N - 1,) units/s
    t = LEAD
    before = float(speed[t - 45 : t].mean())
    steady = float(speed[t + STEADY[0] : t + STEADY[1]].mean())
    commanded = (gaits.speed_of(case.after) or 0.0) * size
    row: dict[str, Any] = {"case": case.name, "mode": mode}
    if case.turn:
        xz = motion.root_positions[:, [0, 2]].double()
        disp = xz[1:] - xz[:-1]
        mean_x, mean_z = (_centred(disp[:, i], SPEED_WINDOW) for i in (0, 1))
        direction = torch.atan2(mean_x, mean_z)
        steps = torch.cumsum(_wrapped(direction.diff()), 0)
        unwrapped = torch.cat([direction[:1], direction[:1] + steps])
        start = float(unwrapped[t - 15 : t].mean())
        turned = unwrapped[t:] - start
        if case.turn >= 180.0:  # a reversal may go round either way
            turned = turned.abs()
        progress = turned / math.radians(case.turn)
        after = float(unwrapped[t + STEADY[0] : t + STEADY[1]].mean()) - start
        row["heading_after_deg"] = round(math.degrees(after), 1)
    else:
        target = commanded if mode == "command" else steady
        span = target - before
        progress = (speed[t:] - before) / span if abs(span) > 1e-6 else torch.ones_like(speed[t:])
    row["half"] = _crossing(progress, 0.5)
    row["ninety"] = _crossing(progress, 0.9)
    row["speed_before"] = round(before, 1)
    row["speed_steady"] = round(steady, 1)
    if mode == "command":
        row["speed_commanded"] = round(commanded, 1)
        row["steady_error"] = round(abs(steady - commanded) / commanded, 3) if commanded else None
    span_motion, before_motion = _span(motion, t, t + JERK_SPAN), _span(motion, t - JERK_SPAN, t)
    peak = float(jerk(span_motion).max())
    row["peak_jerk"] = round(peak, 1)
    row["peak_jerk_before"] = round(float(jerk(before_motion).max()), 1)
    skate = foot_skate(span_motion)
    row["skating"] = round(skate, 3)
    row["skating_before"] = round(foot_skate(before_motion), 3)
    involved = [g for g in (case.before, case.after) if g is not None]
    if real is not None:
        ref_jerk = max(real.jerk_p95[g] for g in involved)
        ref_skate = max(real.skating[g] for g in involved)
        row["jerk_ratio"] = round(peak / ref_jerk, 2)
        row["jerk_ratio_all_data"] = round(peak / real.jerk_p95_all, 2)
        row["skating_ratio"] = round(skate / ref_skate, 2)
        row["jerk_ratio_before"] = round(row["peak_jerk_before"] / ref_jerk, 2)
        row["skating_ratio_before"] = round(row["skating_before"] / ref_skate, 2)
    row["passed"] = _passed(row, real is not None)
    return row


def _span(motion: Motion, start: int, stop: int) -> Motion:
    """Frames start..stop of `motion` (3 more at the end: jerk's third difference needs them)."""
    return motion.slice(start, min(stop + 3, motion.num_frames))


def _passed(row: dict[str, Any], with_real: bool) -> bool:
    ok = row["half"] is not None and row["half"] <= BARS["half"]
    ok &= row["ninety"] is not None and row["ninety"] <= BARS["ninety"]
    if row.get("steady_error") is not None:
        ok &= row["steady_error"] <= BARS["steady_error"]
    if with_real:
        ok &= row["jerk_ratio"] <= BARS["jerk_ratio"]
        ok &= row["skating_ratio"] <= BARS["skating_ratio"]
    return bool(ok)


def _wrapped(angle: Tensor) -> Tensor:
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def _real_json(real: RealGaits) -> dict[str, Any]:
    return {
        "jerk_p95": {a: round(v, 1) for a, v in real.jerk_p95.items()},
        "jerk_p95_all_data": round(real.jerk_p95_all, 1),
        "skating": {a: round(v, 3) for a, v in real.skating.items()},
    }


def markdown(report: dict[str, Any], command: str) -> list[str]:
    """The "Response" section of docs/evaluation.md (a kept section: markdown.py)."""
    real = report["real"]
    lines = [
        "## Response to live commands and label switches (the shipped model)",
        "",
        "Written by `tedi-bench response` (kept when `tedi-eval report` rewrites this file):",
        "",
        f"    {command}",
        "",
        f"Seeds {', '.join(str(s) for s in report['seeds'])}, s = {report['frames_per_step']}, "
        "the checkpoint's sampling advice, foot lock on. Each stream walks (runs, stands) for "
        f"{report['lead_frames']} frames, then one request; frames are counted from the "
        "request. The worst seed of each case:",
        "",
        "| case | by | half-way (frames) | 90 % (frames) | steady speed error | peak jerk / real "
        "p95 of the gaits | (of all real data) | (2 s before the request) | skating / real of "
        "the gaits | (2 s before) | bars met |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def cell(value: object) -> str:
        return "-" if value is None else str(value)

    for r in report["summary"]:
        lines.append(
            f"| {r['case']} | {r['mode']} | {cell(r['half'])} | {cell(r['ninety'])} | "
            f"{cell(r['steady_error'])} | {cell(r['jerk_ratio'])} | "
            f"{cell(r['jerk_ratio_all_data'])} | {cell(r['jerk_ratio_before'])} | "
            f"{cell(r['skating_ratio'])} | {cell(r['skating_ratio_before'])} | "
            f"{'yes' if r['passed'] else 'no'} |"
        )
    bars = report["bars"]
    lines += [
        "",
        f"Bars: half-way within {bars['half']} frames, 90 % within {bars['ninety']}, steady "
        f"speed within {bars['steady_error']:.0%} of the command, peak jerk and skating at most "
        f'{bars["jerk_ratio"]}x real. The columns "2 s before" measure the same stream in its '
        "steady state before the request, against the same reference: what the transition adds "
        "is the difference. A command adds no forward pass "
        f"(`extra_forward_passes_per_command`: {report['extra_forward_passes_per_command']}).",
    ]
    if real is not None:
        lines += [
            "",
            "Real references (the clips of each gait): jerk p95 "
            + ", ".join(f"{a} {v:g}" for a, v in sorted(real["jerk_p95"].items()))
            + f" sizes/s^3 (all real data {real['jerk_p95_all_data']:g}); skating "
            + ", ".join(f"{a} {v:g}" for a, v in sorted(real["skating"].items()))
            + ".",
        ]
    return lines
