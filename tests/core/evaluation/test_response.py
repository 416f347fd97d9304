"""The response benchmark (tedi_core/evaluation/response.py) on the tiny conditioned model: a
command writes the root, so its speed answers within the bars whatever the network; the rows,
the worst-of-seeds summary and the verdict's absence without real data."""

from __future__ import annotations

from typing import Any

import pytest

from tedi_core.evaluation.response import BARS, CASES, MODES, response_bench
from tedi_core.model.checkpoint import TediModel
from tests.helpers.models import tiny_conditioned_model, tiny_model


@pytest.fixture(scope="module")
def report() -> dict[str, Any]:
    return response_bench(tiny_conditioned_model(), seeds=(1,))


def test_every_case_mode_and_seed_has_a_row(report: dict[str, Any]) -> None:
    expected = {(c.name, m) for c in CASES for m in MODES if not (m == "label" and c.turn)}
    assert {(r["case"], r["mode"]) for r in report["summary"]} == expected
    assert len(report["cases"]) == len(expected)
    assert report["real"] is None and report["passed"] is None  # no data: no verdict


def test_commands_answer_within_the_bars_and_hold_the_commanded_speed(
    report: dict[str, Any],
) -> None:
    for row in report["summary"]:
        if row["mode"] == "command":
            assert row["half"] is not None and row["half"] <= BARS["half"], row
            assert row["ninety"] is not None and row["ninety"] <= BARS["ninety"], row
    moving = [r for r in report["cases"] if r["mode"] == "command" and r["speed_commanded"]]
    assert all(r["steady_error"] < 1e-3 for r in moving)


def test_the_summary_follows_the_cases_in_order(report: dict[str, Any]) -> None:
    names = [c.name for c in CASES]
    order = [(names.index(r["case"]), MODES.index(r["mode"])) for r in report["summary"]]
    assert order == sorted(order) and all(r["seeds"] == 1 for r in report["summary"])


def test_a_model_without_a_speed_table_is_refused() -> None:
    model: TediModel = tiny_model()
    with pytest.raises(ValueError, match="gait speed table"):
        response_bench(model)
