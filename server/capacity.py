"""Capacity: how many sessions this machine streams in real time, from its own step times.

Cost model. A session of s frames per step needs fps / s steps a second. One step of the R
network rows of a group of sessions of one s costs t_s(R) = a_s + b_s R seconds (a stream
with labels and a guidance scale other than 0 and 1 is two rows, every other stream one:
tedi_core/sampling/sampler.py, "Classifier-free guidance"). The engine thread is then busy

    L = sum_s (fps / s) t_s(R_s)                   seconds per second,

and the decoder thread, which turns the popped frames of a step into poses while the next
step runs (engine.py), D = sum_s (fps / s) (c + d N_s s) for N_s sessions of s frames per step.
On two cores or more the two overlap, so the bound is max(L, D); on one they add up. A session
is admitted while the bound with it stays under BUDGET: the rest is left to the event loop,
the Python between passes and a noisy neighbour's bursts.

Calibration (`fit`): at start-up the engine times a few steady steps per s at R = 1, 4, 8, 16
and the decoding of 1 and 8 sessions' frames (engine.py, `calibrate`: a few dozen passes, so
start-up stays short; the time is in docs/reliability.md), fitted by least squares. Kept
current (`observe`): every steady step the engine times is compared with the fit, and a slow
moving mean of that ratio scales every t_s, so a machine that gets slower (a busy neighbour,
thermal limits) admits fewer sessions, and one that gets faster admits more.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

BUDGET = 0.8  # the share of a second the engine and the decoder may be busy
CALIBRATION_ROWS = (1, 4, 8, 16)
DRIFT_RATE = 0.02  # weight of one observed step in the running ratio (about 50 steps)
DRIFT_RANGE = (0.5, 4.0)  # the ratio is kept within these: one odd step cannot swing it far


@dataclass(frozen=True)
class Line:
    """seconds = intercept + slope * x, never below 0."""

    intercept: float
    slope: float

    def __call__(self, x: float) -> float:
        return max(0.0, self.intercept + self.slope * x)

    @staticmethod
    def fit(xs: Sequence[float], ys: Sequence[float]) -> Line:
        """Least squares through (xs, ys); a flat line through their mean for one point."""
        if not xs or len(xs) != len(ys):
            raise ValueError("a fit needs as many xs as ys, and at least one")
        mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
        var = sum((x - mx) ** 2 for x in xs)
        slope = (
            0.0 if var == 0 else sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / var
        )
        return Line(my - slope * mx, slope)


@dataclass(frozen=True)
class Group:
    """The sessions of one frames-per-step: how many, and how many network rows they take."""

    sessions: int = 0
    rows: int = 0

    def plus(self, rows: int) -> Group:
        return Group(self.sessions + 1, self.rows + rows)


Load = Mapping[int, Group]  # frames per step -> its sessions


def network_rows(conditioned: bool, labelled: bool, guidance: float) -> int:
    """Rows a stream takes in each pass: with labels at a guidance other than 0 and 1, two (the
    labelled and the unlabelled pass of classifier-free guidance), else one."""
    if not conditioned:
        return 1
    return int(labelled and guidance != 0) + int(not labelled or guidance != 1)


@dataclass
class Capacity:
    """What the engine's measured step times allow at `fps` frames a second per session."""

    fps: float
    steps: dict[int, Line] = field(default_factory=dict)  # s -> seconds of a step of R rows
    decode: Line = field(default_factory=lambda: Line(0.0, 0.0))  # seconds per F frames
    cores: int = field(default_factory=lambda: len(os.sched_getaffinity(0)))
    budget: float = BUDGET
    drift: float = 1.0  # measured step time over the fit's, a running mean

    @property
    def calibrated(self) -> bool:
        return bool(self.steps)

    def fit(
        self,
        steps: Mapping[int, Sequence[tuple[int, float]]],
        decode: Sequence[tuple[int, float]],
    ) -> None:
        """Fit from timings: per s, (rows, seconds of a step); (frames, seconds of a decode)."""
        self.steps = {
            s: Line.fit([r for r, _ in xs], [t for _, t in xs]) for s, xs in steps.items()
        }
        self.decode = Line.fit([f for f, _ in decode], [t for _, t in decode])
        self.drift = 1.0

    def observe(self, s: int, rows: int, seconds: float) -> None:
        """A steady step the engine timed: the running ratio to the fit moves towards it."""
        line = self.steps.get(s)
        if line is None or rows < 1 or not math.isfinite(seconds):
            return
        expected = line(rows)
        if expected <= 0:
            return
        ratio = min(max(seconds / expected, DRIFT_RANGE[0]), DRIFT_RANGE[1])
        drift = (1 - DRIFT_RATE) * self.drift + DRIFT_RATE * ratio
        self.drift = min(max(drift, DRIFT_RANGE[0]), DRIFT_RANGE[1])

    # -- the bound --------------------------------------------------------------------------
    def busy(self, load: Load) -> float:
        """The share of a second the engine (and decoder) are busy with `load`."""
        engine = decoder = 0.0
        for s, group in load.items():
            if group.sessions == 0:
                continue
            line = self.steps.get(s)
            if line is None:
                continue
            per_second = self.fps / s
            engine += per_second * self.drift * line(group.rows)
            decoder += per_second * self.decode(group.sessions * s)
        return max(engine, decoder) if self.cores >= 2 else engine + decoder

    def holds(self, load: Load) -> bool:
        """Whether `load` is within the budget (always, before calibration)."""
        return not self.calibrated or self.busy(load) <= self.budget

    def fits(self, load: Load, s: int, rows: int) -> bool:
        """Whether one more session of `rows` rows at `s` keeps `load` within the budget; an
        engine that is not calibrated admits every session (TEDI_MAX_SESSIONS still bounds)."""
        if not self.calibrated:
            return True
        if s not in self.steps:
            return False
        grown = dict(load)
        grown[s] = grown.get(s, Group()).plus(rows)
        return self.busy(grown) <= self.budget

    def place(self, load: Load, rows: int, wanted: Sequence[int]) -> int | None:
        """The first s of `wanted` at which a session of `rows` rows fits; None if none does."""
        return next((s for s in wanted if self.fits(load, s, rows)), None)

    def sessions_at(self, s: int, rows: int = 1, load: Load | None = None) -> int:
        """How many more sessions of `rows` rows at `s` fit beside `load` (alone: none), by
        bisection: the bound only grows with every session added."""
        if not self.calibrated or s not in self.steps:
            return 0
        base = dict(load or {})

        def fit(count: int) -> bool:
            group = base.get(s, Group())
            grown = {**base, s: Group(group.sessions + count, group.rows + count * rows)}
            return self.busy(grown) <= self.budget

        low, high = 0, 1
        while high <= 4096 and fit(high):
            low, high = high, high * 2
        while high - low > 1:  # fit(low), not fit(high)
            mid = (low + high) // 2
            low, high = (mid, high) if fit(mid) else (low, mid)
        return min(low, 4096)

    def headroom(self, load: Load) -> float:
        """The share of the budget still free with `load` (0: full; can go below 0)."""
        return round(1 - self.busy(load) / self.budget, 3)
