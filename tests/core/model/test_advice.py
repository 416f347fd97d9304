"""Tests for tedi_core.model.advice: the sampling advice a checkpoint carries."""

from __future__ import annotations

from pathlib import Path

import pytest

from tedi_core.model.advice import SamplingAdvice
from tedi_core.model.checkpoint import (
    CheckpointError,
    load_model,
    model_payload,
    read_checkpoint,
    save_checkpoint,
)
from tests.helpers.checkpoints import tiny_checkpoint


def test_a_missing_advice_is_the_plain_sampler() -> None:
    advice = SamplingAdvice.from_dict({})
    assert advice == SamplingAdvice(1.0, 0, 0, None, 1.0)
    assert advice.to_dict() == {"temperature": 1.0, "hot_from": 0, "smoothing": 0, "guidance": 1.0}


def test_the_advice_round_trips_through_plain_numbers() -> None:
    advice = SamplingAdvice(temperature=1.25, hot_from=20, smoothing=6, smoothing_cutoff=5.0)
    assert SamplingAdvice.from_dict(advice.to_dict()) == advice
    assert SamplingAdvice.from_dict({"smoothing_cutoff": 0}).smoothing_cutoff is None  # Gaussian
    assert SamplingAdvice.from_dict({"smoothing": 3.0}).smoothing == 3


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"temprature": 1.2}, "unknown sampling advice"),
        ({"guidance": "3"}, "must be a number"),
        ({"smoothing": True}, "must be a number"),
        ({"smoothing": 2.5}, "whole number"),
        ({"guidance": 11.0}, "guidance must lie"),
        ({"temperature": 0.0}, "temperature must be positive"),
        ({"smoothing": -1}, "smoothing must be at least 0"),
        ({"smoothing_cutoff": float("nan")}, "smoothing_cutoff must be positive"),
    ],
)
def test_bad_advice_is_refused_with_its_key(data: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        SamplingAdvice.from_dict(data)


def test_overridden_replaces_only_the_named_fields() -> None:
    advice = SamplingAdvice(temperature=1.25, smoothing=6, smoothing_cutoff=5.0)
    new = advice.overridden("guidance=4, smoothing=3")
    assert new == SamplingAdvice(temperature=1.25, smoothing=3, smoothing_cutoff=5.0, guidance=4)
    with pytest.raises(ValueError, match="KEY=VALUE"):
        advice.overridden("speed=2")
    with pytest.raises(ValueError, match="not a number"):
        advice.overridden("guidance=high")


def test_the_checkpoint_saves_and_loads_the_advice(tmp_path: Path) -> None:
    tiny_checkpoint(tmp_path / "plain.pt")
    model = load_model(tmp_path / "plain.pt")
    assert model.advice == SamplingAdvice()
    advice = SamplingAdvice(temperature=1.5, hot_from=10, guidance=2.0)
    weights = model.network.state_dict()
    payload = model_payload(
        model.config, model.skeleton, model.normalizer, weights, 3, {"x": 1}, advice
    )
    save_checkpoint(tmp_path / "advised.pt", payload)
    assert read_checkpoint(tmp_path / "advised.pt")["metadata"]["sampling"] == advice.to_dict()
    loaded = load_model(tmp_path / "advised.pt")
    assert loaded.advice == advice and loaded.metadata == {"x": 1}
    payload["metadata"]["sampling"] = {"temperature": -1.0}
    save_checkpoint(tmp_path / "bad.pt", payload)
    with pytest.raises(CheckpointError, match="temperature must be positive"):
        load_model(tmp_path / "bad.pt")
