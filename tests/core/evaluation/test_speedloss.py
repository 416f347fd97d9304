"""Where a stream's speed goes (evaluation/speedloss.py), on a tiny labelled model."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from tedi_core.data.motion import root_relative_speed
from tedi_core.evaluation.classifier import MotionClassifier, label_accuracy
from tedi_core.evaluation.markdown import _baselines, _pace
from tedi_core.evaluation.realdata import RealReference, root_speed
from tedi_core.evaluation.speedloss import SpeedRow, markdown, speed_rows, summary
from tedi_core.evaluation.streams import ids, run_streams
from tedi_core.model.checkpoint import TediModel
from tedi_core.sampling.sampler import RollingSampler

SureClassifier = Callable[[TediModel, str], MotionClassifier]  # conftest.sure_classifier

REAL = RealReference(
    medians={"walk": 0.5, "run": 1.0},
    roots={"walk": 0.2, "run": 0.4},
    jerk={"p95": 100.0, "window_peak_median": 200.0},
    walk_styles={},
    action_jerk={"walk": 50.0, "run": 80.0},
    turns={"walk": 2.0, "run": 1.0},
)


def test_every_variant_draws_the_same_seeded_streams_and_reads_them_against_real(
    labelled_model: Callable[[float], TediModel], sure_classifier: SureClassifier
) -> None:
    model = labelled_model(30.0)  # its advice is the raw network's: no smoothing, w = 1, T = 1
    variants = {"shipped": "", "raw network": "temperature=1,smoothing=0,guidance=1"}
    clf = sure_classifier(model, "run")
    rows = speed_rows(model, "tiny", variants, ["walk", "run"], [3, 4], 64, REAL, classifier=clf)
    assert [(r.variant, r.action, r.seed) for r in rows] == [
        (v, a, s) for v in variants for a in ("walk", "run") for s in (3, 4)
    ]
    shipped, raw = rows[:4], rows[4:]
    figures = [(r.root, r.joints, r.joints_locked, r.jerk) for r in shipped]
    assert figures == [(r.root, r.joints, r.joints_locked, r.jerk) for r in raw]
    sampler = RollingSampler(model, 1)
    walk = run_streams(sampler, [sampler.start(3, labels=ids(model, "walk"))], 64)[0]
    first = shipped[0]  # walk, seed 3: the stream run_streams gives, foot-locked as sent
    assert first.joints_locked == round(float(root_relative_speed(walk).double().mean()) / 0.5, 3)
    assert first.root == round(float(root_speed(walk).mean()) / 0.2, 3)  # the lock keeps the root
    assert first.jerk > 0 and first.joints > 0
    assert len({r.root for r in shipped}) > 1  # seeds and labels give different streams
    assert [r.accuracy for r in shipped] == [0.0, 0.0, 1.0, 1.0]  # it calls every window run


def test_summary_spreads_the_seed_means_over_actions_and_markdown_tabulates_them() -> None:
    def row(variant: str, action: str, seed: int, value: float) -> SpeedRow:
        return SpeedRow("m", variant, action, seed, value, value, value, 2 * value, None)

    rows = [
        row("shipped", "walk", 0, 0.4),
        row("shipped", "walk", 1, 0.6),
        row("shipped", "run", 0, 0.9),
        row("guidance 1", "walk", 0, 0.7),
    ]
    shipped, guided = summary(rows)
    assert shipped["actions"]["walk"]["root"] == pytest.approx(0.5)
    assert shipped["root"] == {"min": 0.5, "mean": 0.7, "max": 0.9}
    assert shipped["jerk"]["max"] == pytest.approx(1.8)
    assert guided["variant"] == "guidance 1" and guided["root"]["min"] == 0.7
    table = markdown([shipped, guided])
    assert "| m | shipped | 0.50-0.90 (0.70) |" in table
    assert shipped["accuracy"] == {"min": None, "mean": None, "max": None}  # no classifier
    assert "| m | walk | 0.50 | 0.50 | 0.50 | 1.00 | - |" in table  # per action, shipped only
    assert "| m | walk | 0.70" not in table


def test_the_report_writes_the_pace_table_and_what_the_baselines_were_trained_with() -> None:
    pace = {
        "seconds": 60.0,
        "actions": {
            "walk": {
                "ground_ratio": 0.9,
                "real_ground": 1.2,
                "joints_ratio": 1.05,
                "real_joints": 0.6,
                "jerk_ratio": 2.5,
            }
        },
    }
    assert "| walk | 0.90 | 1.20 | 1.05 | 0.60 | 2.50 |" in _pace(pace)
    assert _pace(None) == []  # an unlabelled model has no pace table
    trained = {"parameters_m": 1.65, "steps": 3000, "batch_size": 32, "curriculum_steps": 3000}
    ablation = {**trained, "p_random": 0.0, "curriculum_steps": 0}
    lines = _baselines({"outpaint": {**trained, "p_random": 1.0}, "ablation": ablation})
    assert "| outpaint | 1.65 | 3000 | 32 | 1.0 | 3000 |" in lines
    assert any("--steps 3000 \\" in line for line in lines)


def test_a_motion_shorter_than_the_classifiers_window_has_no_windows(
    labelled_model: Callable[[float], TediModel], sure_classifier: SureClassifier
) -> None:
    model = labelled_model(30.0)
    clf = sure_classifier(model, "walk")
    sampler = RollingSampler(model, 1)
    short = run_streams(sampler, [sampler.start(0)], clf.config.window - 5)[0]
    assert len(clf.classify(short).starts) == 0  # it used to raise from torch.arange
    with pytest.raises(ValueError, match="shorter than a window"):
        label_accuracy(clf, short, "walk")
