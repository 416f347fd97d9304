"""Switching the action mid-stream (evaluation/switching.py): the circuit through every ordered
pair, the switch windows, and the runs, scored by a classifier whose verdict is fixed."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from itertools import pairwise, permutations

import pytest

from tedi_core.evaluation.classifier import MotionClassifier
from tedi_core.evaluation.labelruns import LabelBench
from tedi_core.evaluation.switching import (
    AFTER_SWITCH,
    CALM_GAP,
    SwitchRow,
    euler_circuit,
    first_affected,
    min_hold,
    switch_plans,
    switch_runs,
    switch_span,
    switch_summary,
)
from tedi_core.model.checkpoint import TediModel
from tedi_core.sampling.sampler import RollingSampler
from tests.helpers.models import K

SureClassifier = Callable[[TediModel, str], MotionClassifier]  # conftest.sure_classifier
REAL_JERK = {"p95": 100.0, "window_peak_median": 150.0}


@pytest.mark.parametrize("n", [2, 3, 4, 8])
def test_euler_circuit_visits_every_ordered_pair_once_and_comes_back(n: int) -> None:
    circuit = euler_circuit(n)
    steps = Counter(pairwise(circuit))
    assert circuit[0] == circuit[-1] == 0
    assert len(circuit) == n * (n - 1) + 1
    assert steps == Counter(permutations(range(n), 2))  # each pair a != b exactly once


def test_switch_plans_chain_streams_that_together_switch_every_pair_once() -> None:
    actions = ["walk", "run", "dash", "walk-back"]
    plans = switch_plans(actions)
    assert all(len(plan) <= len(actions) for plan in plans)
    assert all(a[-1] == b[0] for a, b in pairwise(plans))  # each starts where the last ended
    switches = Counter(pair for plan in plans for pair in pairwise(plan))
    assert switches == Counter(permutations(actions, 2))


def test_the_switch_windows_reach_back_over_the_buffer_and_the_smoothing(
    labelled_model: Callable[[], TediModel],
) -> None:
    sampler = RollingSampler(labelled_model(), 1, smoothing=3)
    assert first_affected(sampler) == K - 1 + 3
    assert switch_span(sampler) == K - 1 + 3 + AFTER_SWITCH
    assert min_hold(sampler) == switch_span(sampler) + AFTER_SWITCH + CALM_GAP + K - 1 + 3


def test_switch_runs_refuse_a_hold_too_short_for_a_steady_window_before_running(
    labelled_model: Callable[[], TediModel], sure_classifier: SureClassifier
) -> None:
    model = labelled_model()
    bench = LabelBench(model, 1, sure_classifier(model, "walk"), seed=0)
    shortest = min_hold(bench.sampler())
    with pytest.raises(ValueError, match=f"at least {shortest} frames"):
        switch_runs(bench, ["walk", "run"], shortest - 1, REAL_JERK)


def test_switch_runs_switch_each_pair_at_its_frame_and_time_the_agreement(
    labelled_model: Callable[[], TediModel], sure_classifier: SureClassifier
) -> None:
    model = labelled_model()
    bench = LabelBench(model, 1, sure_classifier(model, "walk"), seed=0)
    hold = min_hold(bench.sampler())
    runs = switch_runs(bench, ["walk", "run"], hold, REAL_JERK)
    assert runs.plans == [["walk", "run"], ["run", "walk"]]
    assert [m.num_frames for m in runs.motions] == [2 * hold, 2 * hold]
    rows = runs.report["switches"]
    assert isinstance(rows, list)
    assert [(r["from"], r["to"], r["frame"]) for r in rows] == [
        ("walk", "run", hold),
        ("run", "walk", hold),
    ]
    # the classifier says walk of every window: at once after a switch to walk, never to run
    assert [r["frames_until_agreement"] for r in rows] == [None, 0]
    assert runs.report["summary"] == switch_summary(rows, switch_span(bench.sampler()), REAL_JERK)


def row(to: str, agree: int | None, peak: float, steady: float = 10.0) -> SwitchRow:
    return {
        "from": "walk",
        "to": to,
        "frame": 450,
        "frames_until_agreement": agree,
        "peak_jerk": peak,
        "steady_peak_jerk": steady,
    }


def test_switch_summary_counts_agreements_and_peaks_under_the_real_p95() -> None:
    rows = [row("run", 10, 50.0), row("dash", None, 150.0, 30.0), row("walk-back", 30, 100.0)]
    summary = switch_summary(rows, span=135, real_jerk=REAL_JERK)
    assert summary == {
        "switches": 3,
        "agreed": 2,
        "frames_until_agreement_median": 20.0,
        "frames_until_agreement_p90": pytest.approx(28.0),
        "peak_jerk_median": 100.0,
        "peak_jerk_max": 150.0,
        "steady_peak_jerk_median": 10.0,
        "span": 135,
        "real_jerk_p95": 100.0,
        "real_window_peak_median": 150.0,
        "under_real_p95": 2,  # 50 and 100: at or under the real p95
    }
    none = switch_summary([row("run", None, 50.0)], span=135, real_jerk=REAL_JERK)
    assert none["frames_until_agreement_median"] is None
    assert none["frames_until_agreement_p90"] is None
