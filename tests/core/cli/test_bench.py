from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from tedi_core.cli.bench import main
from tests.helpers.checkpoints import save_model, tiny_checkpoint
from tests.helpers.models import tiny_conditioned_model

REPORT_KEYS = {"gflop_per_frame", "parameters", "window", "device", "threads", "torch", "results"}
ROW_KEYS = {
    "batch",
    "frames_per_step",
    "ms_per_step_p50",
    "ms_per_step_p99",
    "frames_per_s_total",
    "frames_per_s_per_session",
    "gflop_per_frame",
}
FAST = ["--steps", "3", "--warmup", "1"]


@pytest.fixture()
def checkpoint(tmp_path: Path) -> str:
    tiny_checkpoint(tmp_path / "m.pt")  # K = 16, trained for frames_per_step (1, 2)
    return str(tmp_path / "m.pt")


def test_json_has_exactly_the_documented_keys_and_one_row_per_pair(
    checkpoint: str, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["model", "--checkpoint", checkpoint, "--batch", "1", "2", "--frames-per-step", "1", "2"]
    assert main([*argv, *FAST, "--json"]) == 0
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert set(report) == REPORT_KEYS
    assert all(set(row) == ROW_KEYS for row in report["results"])
    pairs = sorted((row["batch"], row["frames_per_step"]) for row in report["results"])
    assert pairs == [(1, 1), (1, 2), (2, 1), (2, 2)]
    assert report["window"] == 16 and report["torch"] == torch.__version__
    assert "batch 2, frames-per-step 2" in captured.err  # progress goes to stderr


def test_json_rates_are_consistent_with_the_median(
    checkpoint: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["model", "--checkpoint", checkpoint, "--batch", "3", *FAST, "--json"]) == 0
    for row in json.loads(capsys.readouterr().out)["results"]:
        total = row["batch"] * row["frames_per_step"] / (row["ms_per_step_p50"] / 1e3)
        assert row["frames_per_s_total"] == pytest.approx(total)
        assert row["ms_per_step_p99"] >= row["ms_per_step_p50"]


def test_threads_flag_sets_torch_threads(
    checkpoint: str, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["model", "--checkpoint", checkpoint, "--batch", "1", "--threads", "2", *FAST, "--json"]
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["threads"] == 2


def test_table_states_whether_the_targets_hold(
    checkpoint: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["model", "--checkpoint", checkpoint, "--batch", "1", "8", *FAST]) == 0
    out = capsys.readouterr().out
    assert "p50 ms" in out and "fps total" in out
    assert "targets" in out and "one session at 60 fps" in out and "8 sessions" in out


def test_table_without_target_rows_says_targets_were_not_checked(
    checkpoint: str, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["model", "--checkpoint", checkpoint, "--batch", "2", "--frames-per-step", "2", *FAST]
    assert main(argv) == 0
    assert "targets: not checked" in capsys.readouterr().out


def test_an_untrained_frames_per_step_is_exit_code_2(
    checkpoint: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["model", "--checkpoint", checkpoint, "--frames-per-step", "4", *FAST]) == 2
    captured = capsys.readouterr()
    assert "frames-per-step [4] not trained for" in captured.err and captured.out == ""


def test_a_missing_checkpoint_is_exit_code_2_with_a_message(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["model", "--checkpoint", str(tmp_path / "nope.pt")]) == 2
    assert "no checkpoint file at" in capsys.readouterr().err


def test_a_missing_default_model_is_exit_code_2_with_a_message(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr("tedi_core.model.checkpoint.DEFAULT_MODEL", "absent-for-this-test.pt")
    assert main(["model"]) == 2
    assert "bundled default model is missing" in capsys.readouterr().err


def test_help_lists_the_model_options(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["model", "--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    for option in (
        "--checkpoint",
        "--batch",
        "--frames-per-step",
        "--steps",
        "--warmup",
        "--threads",
        "--device",
        "--json",
    ):
        assert option in out


def test_help_lists_the_model_subcommand(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "model" in capsys.readouterr().out


def test_sampler_bench_reports_streaming_rows(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tiny_checkpoint(tmp_path / "m.pt")
    args = [
        "sampler",
        "--checkpoint",
        str(tmp_path / "m.pt"),
        "--streams",
        "1",
        "3",
        "--steps",
        "3",
        "--json",
    ]
    assert main(args) == 0
    report = json.loads(capsys.readouterr().out)
    rows = report["results"]
    assert [(r["streams"], r["frames_per_step"]) for r in rows] == [(1, 1), (3, 1), (1, 2), (3, 2)]
    for r in rows:
        assert r["frames_per_s_total"] == pytest.approx(
            r["streams"] * r["frames_per_step"] / (r["ms_per_step_p50"] / 1e3), rel=0.01
        )


def test_response_reports_every_case_and_writes_its_section_and_figures(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = save_model(tiny_conditioned_model(), tmp_path / "cond.pt")
    page = tmp_path / "evaluation.md"
    page.write_text("# Evaluation\n\n## Metric definitions\n")
    argv = ["response", "--checkpoint", path, "--seeds", "1", "--json"]
    argv += ["--markdown", str(page), "--figures", str(tmp_path / "figs"), "--threads", "1"]
    assert main(argv) == 0  # no --data: no verdict, so no failure either
    report = json.loads(capsys.readouterr().out)
    assert report["passed"] is None and report["threads"] == 1
    assert {r["case"] for r in report["summary"]} >= {"walk-run", "turn-90", "reversal"}
    text = page.read_text()
    assert "<!-- kept: written by tedi-bench response -->" in text
    assert "| walk-run | command |" in text
    assert "--seeds 1" in text and text.index("## Response") < text.index("## Metric definitions")
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == [
        "response-paths.png",
        "response-stop.png",
        "response-turn.png",
    ]


def test_response_refuses_a_model_without_a_speed_table(
    checkpoint: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["response", "--checkpoint", checkpoint]) == 2
    assert "gait speed table" in capsys.readouterr().err
