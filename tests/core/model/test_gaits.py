"""The actions' real speed table (tedi_core/model/gaits.py): the gait of a speed, with
hysteresis, the table from a corpus and from a checkpoint, and what it refuses."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

import tedi_core
from tedi_core.bench.model import count_gflop_per_frame, staircase_conditioning
from tedi_core.model.checkpoint import CheckpointError, load_model
from tedi_core.model.gaits import Gaits, gaits_of
from tests.helpers.checkpoints import save_model
from tests.helpers.models import tiny_conditioned_model

TABLE = Gaits({"walk": 1.2, "run": 2.6, "dash": 3.2, "bow": 0.1})


def test_a_speed_picks_the_nearest_gait_on_a_log_scale() -> None:
    assert TABLE.gaits == [("walk", 1.2), ("run", 2.6), ("dash", 3.2)]
    assert [TABLE.action_for(v) for v in (0.0, 0.5, 0.8, 1.5, 2.2, 3.0, 9.0)] == [
        None,
        None,
        "walk",
        "walk",
        "run",
        "dash",
        "dash",
    ]


def test_a_gait_in_force_is_kept_near_a_switch() -> None:
    switch = (1.2 * 2.6) ** 0.5  # walk and run meet at their geometric mean
    assert TABLE.action_for(switch * 1.05) == "run"
    assert TABLE.action_for(switch * 1.05, "walk") == "walk"
    assert TABLE.action_for(switch * 1.15, "walk") == "run"
    assert TABLE.action_for(0.62) is None and TABLE.action_for(0.62, "walk") == "walk"


def test_speeds_of_actions_and_of_standing() -> None:
    assert TABLE.speed_of("bow") == 0.1 and TABLE.speed_of(None) == 0.0
    assert TABLE.speed_of("fly") is None


def test_what_a_table_refuses() -> None:
    with pytest.raises(ValueError, match="one of the gaits"):
        Gaits({"bow": 0.1})
    with pytest.raises(ValueError, match=">= 0"):
        Gaits({"walk": -1.0})
    with pytest.raises(ValueError, match="must be a number"):
        Gaits.from_dict({"walk": "fast"})


def test_a_checkpoint_carries_its_table_and_a_bad_one_fails_at_load(tmp_path: Path) -> None:
    model = tiny_conditioned_model()
    path = save_model(model, tmp_path / "m.pt")
    table = gaits_of(load_model(path).metadata)
    assert table is not None and table.to_dict() == model.metadata["gaits"]
    bad = tiny_conditioned_model()
    bad.metadata["gaits"] = {"walk": "fast"}
    with pytest.raises(CheckpointError, match="must be a number"):
        load_model(save_model(bad, tmp_path / "bad.pt"))
    assert gaits_of({}) is None


def test_the_bundled_model_has_a_table_of_walk_run_and_dash() -> None:
    table = gaits_of(load_model().metadata)
    assert table is not None
    assert [name for name, _ in table.gaits] == ["walk", "run", "dash"]


def test_the_bundled_model_is_a_labelled_network_under_the_flop_budget() -> None:
    """tedi_core/models/default.pt is the small network (docs/model-card.md), at most 0.15
    GFLOP per pass; the previous default, wide.pt, ships beside it with the same labels,
    gaits and sampling advice, and costs more than twice as much."""
    path = Path(tedi_core.__file__).parent / "models" / "wide.pt"
    bundled, wide = load_model(), load_model(path)
    assert bundled.config.vocabulary == wide.config.vocabulary
    assert bundled.advice == wide.advice
    for model in (bundled, wide):
        table = gaits_of(model.metadata)
        assert table is not None and [name for name, _ in table.gaits] == ["walk", "run", "dash"]
    device = torch.device("cpu")
    gflop = [
        count_gflop_per_frame(
            m.network, staircase_conditioning(m.network, m.config.window, 1, device), 1, device
        )
        for m in (bundled, wide)
    ]
    assert gflop[0] <= 0.15 < 2 * gflop[0] < gflop[1]
