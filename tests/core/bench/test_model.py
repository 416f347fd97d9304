from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import pytest

from tedi_core.bench.model import (
    ModelBenchReport,
    ModelBenchRow,
    Target,
    bench_model,
    check_targets,
)
from tedi_core.model.checkpoint import TediModel, load_model
from tests.helpers.checkpoints import tiny_checkpoint


@pytest.fixture()
def model(tmp_path: Path) -> TediModel:
    tiny_checkpoint(tmp_path / "m.pt")  # K = 16, trained for frames_per_step (1, 2)
    return load_model(tmp_path / "m.pt")


def _report(
    model: TediModel,
    batches: Sequence[int],
    frames_per_step: Sequence[int] | None = None,
    on_row: Callable[[ModelBenchRow], None] | None = None,
) -> ModelBenchReport:
    return bench_model(model, batches, frames_per_step, steps=3, warmup=1, on_row=on_row)


def test_one_row_per_batch_and_frames_per_step(model: TediModel) -> None:
    report = _report(model, batches=(1, 3), frames_per_step=(1, 2))
    assert [(r.batch, r.frames_per_step) for r in report.results] == [
        (1, 1),
        (3, 1),
        (1, 2),
        (3, 2),
    ]
    assert report.window == 16 and report.threads == 1 and report.device == "cpu"
    assert report.parameters == model.network.num_parameters()


def test_frames_per_step_defaults_to_the_trained_values(model: TediModel) -> None:
    report = _report(model, batches=(1,))
    assert [r.frames_per_step for r in report.results] == [1, 2]


def test_frame_rates_follow_from_the_median_step_time(model: TediModel) -> None:
    for r in _report(model, batches=(1, 4), frames_per_step=(1, 2)).results:
        seconds = r.ms_per_step_p50 / 1e3
        assert r.frames_per_s_total == pytest.approx(r.batch * r.frames_per_step / seconds)
        assert r.frames_per_s_per_session == pytest.approx(r.frames_per_s_total / r.batch)
        assert r.ms_per_step_p99 >= r.ms_per_step_p50 > 0


def test_gflop_per_frame_is_positive_and_halves_when_s_doubles(model: TediModel) -> None:
    report = _report(model, batches=(1,), frames_per_step=(1, 2))
    one, two = (r.gflop_per_frame for r in report.results)
    assert one > 0
    assert two == pytest.approx(one / 2, rel=0.01)
    assert report.gflop_per_frame == pytest.approx(one)


def test_top_level_gflop_is_the_s1_figure_when_only_s2_is_measured(model: TediModel) -> None:
    full = _report(model, batches=(1,), frames_per_step=(1,))
    only_two = _report(model, batches=(1,), frames_per_step=(2,))
    assert only_two.gflop_per_frame == pytest.approx(full.gflop_per_frame, rel=0.01)


def test_an_untrained_frames_per_step_is_refused(model: TediModel) -> None:
    with pytest.raises(ValueError, match=r"frames-per-step \[4\] not trained for.*\[1, 2\]"):
        _report(model, batches=(1,), frames_per_step=(1, 4))


def test_non_positive_batch_or_steps_are_refused(model: TediModel) -> None:
    with pytest.raises(ValueError, match="batch sizes must be positive"):
        _report(model, batches=(0,))
    with pytest.raises(ValueError, match="steps must be >= 1"):
        bench_model(model, batches=(1,), steps=0)


def test_rows_are_reported_as_they_are_measured(model: TediModel) -> None:
    seen: list[ModelBenchRow] = []
    report = _report(model, batches=(1, 2), frames_per_step=(1,), on_row=seen.append)
    assert tuple(seen) == report.results


def _row(batch: int, s: int, p50_ms: float) -> ModelBenchRow:
    fps = batch * s / (p50_ms / 1e3)
    return ModelBenchRow(batch, s, p50_ms, p50_ms, fps, fps / batch, 1.0)


def test_targets_are_checked_only_for_measured_rows() -> None:
    rows = (_row(1, 1, 10.0), _row(8, 1, 40.0))  # 100 fps alone; 200 fps total for 8
    report = ModelBenchReport(1.0, 10, 16, "cpu", 1, "x", rows)
    checks = check_targets(report)
    assert [(c.target.batch, c.met) for c in checks] == [(1, True), (8, False)]
    assert checks[1].value == pytest.approx(200.0)
    assert check_targets(report, [Target("absent", 32, 1, "total", 1.0)]) == []
