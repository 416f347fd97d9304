"""Long labelled streams, styles and guidance (evaluation/labelruns.py), scored by a classifier
whose verdict is fixed (conftest.sure_classifier), on a tiny model at 2 fps (a minute is 120
frames)."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest
import torch

from tedi_core.data.motion import Motion, root_relative_speed
from tedi_core.data.rotations import euler_to_matrix
from tedi_core.evaluation.classifier import MotionClassifier
from tedi_core.evaluation.labelruns import (
    COST_KINDS,
    LabelBench,
    guidance_cost,
    guidance_runs,
    long_runs,
    minute_rows,
    speed_per_minute,
    style_runs,
)
from tedi_core.evaluation.realdata import RealReference
from tedi_core.evaluation.streams import ids, run_streams
from tedi_core.model.checkpoint import TediModel

FPS = 2.0
MINUTE = 120  # frames at FPS
GROUND = 30.0  # cm/s, the root's speed in `held_then_swinging`
SureClassifier = Callable[[TediModel, str], MotionClassifier]  # conftest.sure_classifier


def reference(model: TediModel) -> RealReference:
    """Real medians that make the ratios easy to read: the root's GROUND speed is 1."""
    ground = GROUND / model.skeleton.size()
    return RealReference(
        medians={"walk": 0.5, "run": 1.0},
        roots={"walk": ground, "run": 2 * ground},
        jerk={"p95": 100.0, "window_peak_median": 200.0},
        walk_styles={"happy": 0.25},
        action_jerk={"walk": 50.0, "run": 80.0},
        turns={"walk": 2.0, "run": 1.0},
    )


def held_then_swinging(model: TediModel) -> Motion:
    """A minute of the rest pose, then a minute of the left leg swinging (and 10 frames more),
    the root going straight at GROUND cm/s throughout."""
    n, skeleton = 2 * MINUTE + 10, model.skeleton
    t = torch.arange(n, dtype=torch.float64) / FPS
    angles = torch.zeros(n, skeleton.num_joints, 3, dtype=torch.float64)
    swing = 0.6 * torch.sin(math.pi * (t - MINUTE / FPS))  # 0 at frame MINUTE
    angles[MINUTE:, skeleton.index("UpperLeg_L"), 1] = swing[MINUTE:]
    root = torch.stack([GROUND * t, torch.full_like(t, 90.0), torch.zeros_like(t)], dim=-1)
    return Motion(skeleton, euler_to_matrix(angles, "ZXY"), root, FPS)


@pytest.fixture()
def model(labelled_model: Callable[[float], TediModel]) -> TediModel:
    return labelled_model(FPS)


def test_minute_rows_read_a_held_minute_as_frozen_and_a_moving_one_at_its_pace(
    model: TediModel, sure_classifier: SureClassifier
) -> None:
    bench = LabelBench(model, 1, sure_classifier(model, "walk"), seed=0)
    motion = held_then_swinging(model)
    real = reference(model)
    held, moving = minute_rows(bench, motion, "walk", real)  # the last 10 frames: no row
    swing = float(root_relative_speed(motion)[MINUTE : 2 * MINUTE].mean())
    assert held == {
        "minute": 1,
        "speed_vs_walk": 0.0,
        "speed_vs_own": 0.0,
        "frozen_share": 1.0,
        "root_speed_vs_own": 1.0,
        "action_accuracy": 1.0,
    }
    assert moving["frozen_share"] == 0.0
    assert moving["speed_vs_walk"] == round(swing / 0.5, 3) > 0
    assert moving["root_speed_vs_own"] == 1.0
    assert speed_per_minute(motion, 0.5) == [0.0, moving["speed_vs_walk"]]
    run = minute_rows(bench, motion, "run", real)
    assert [r["action_accuracy"] for r in run] == [0.0, 0.0]  # the classifier says walk
    assert [r["root_speed_vs_own"] for r in run] == [0.5, 0.5]


def test_long_runs_stream_each_action_from_its_seed_for_whole_minutes(
    model: TediModel, sure_classifier: SureClassifier
) -> None:
    bench = LabelBench(model, 1, sure_classifier(model, "run"), seed=4)
    real = reference(model)
    out = long_runs(bench, ["walk", "run"], 2.0, real)
    sampler = bench.sampler()
    streams = [sampler.start(4 + i, labels=ids(model, a)) for i, a in enumerate(["walk", "run"])]
    motions = dict(zip(["walk", "run"], run_streams(sampler, streams, 2 * MINUTE), strict=True))
    for action, accuracy in (("walk", 0.0), ("run", 1.0)):
        result = out[action]
        assert isinstance(result, dict)
        speeds = [r["speed_vs_walk"] for r in result["minutes"]]
        assert speeds == speed_per_minute(motions[action], 0.5)
        assert result["min_speed_vs_walk"] == min(speeds)
        assert result["action_accuracy"] == accuracy
        assert result["finite"] is True


def test_style_runs_score_each_style_and_their_mean(
    model: TediModel, sure_classifier: SureClassifier
) -> None:
    bench = LabelBench(model, 1, sure_classifier(model, "walk"), seed=0)
    out = style_runs(bench, ["happy", "tired"], 0.5, reference(model))
    happy, tired = out["happy"], out["tired"]
    assert isinstance(happy, dict) and isinstance(tired, dict)
    # every window reads walk and the first style, happy
    assert (happy["action"], happy["style"], tired["style"]) == (1.0, 1.0, 0.0)
    assert happy["real_speed_vs_walk"] == 0.5  # the real happy walks over all real walks
    assert tired["real_speed_vs_walk"] is None  # no real tired walk
    assert out["mean"] == {"action": 1.0, "style": 0.5}


def test_guidance_runs_score_every_scale_and_say_what_guidance_costs(
    model: TediModel, sure_classifier: SureClassifier
) -> None:
    bench = LabelBench(model, 1, sure_classifier(model, "walk"), seed=0)
    out = guidance_runs(bench, ["walk", "run"], [0.0, 2.0], 0.5, reference(model))
    assert list(out) == ["0", "2", "cost"]
    for w in ("0", "2"):
        row = out[w]
        assert isinstance(row, dict)
        assert row["per_action"] == {"walk": 1.0, "run": 0.0}
        assert row["action_accuracy_mean"] == 0.5
        assert row["speed_vs_walk_min"] == min(row["speed_vs_walk"].values())


def test_guidance_cost_times_every_kind_against_no_labels(
    model: TediModel, sure_classifier: SureClassifier
) -> None:
    bench = LabelBench(model, 1, sure_classifier(model, "walk"), seed=0)
    cost = guidance_cost(bench, ["walk", "run", "walk-turn-left"], steps=3)
    assert cost["streams"] == 3
    assert cost["threads"] == torch.get_num_threads()
    rows = [cost[name] for name in COST_KINDS]
    assert all(isinstance(row, dict) and row["step_ms_median"] > 0 for row in rows)
    no_labels = cost["no labels"]
    assert isinstance(no_labels, dict) and no_labels["ratio"] == 1.0  # the base of the ratios
