"""tedi-bench soak, the short version: a real server process, realtime sessions, samples."""

from __future__ import annotations

from pathlib import Path

import pytest

from tedi_core.cli.bench import main
from tedi_server.soak import Histogram, Reader, soak
from tests.helpers.checkpoints import save_model
from tests.helpers.models import tiny_model


def test_a_reader_counts_gaps_and_repeats() -> None:
    r = Reader()
    for seq in (4, 5, 7, 7, 8, 11):
        r.take(seq)
    assert (r.received, r.lost, r.duplicated, r.last_seq) == (5, 3, 1, 11)


def test_step_latency_comes_from_the_metrics_histogram_between_two_reads() -> None:
    def text(counts: list[int], total: float) -> str:
        edges = ["0.01", "0.02", "0.05", "+Inf"]
        lines = [
            f'tedi_step_seconds_bucket{{le="{e}"}} {c}.0'
            for e, c in zip(edges, counts, strict=True)
        ]
        return "\n".join(
            [*lines, f"tedi_step_seconds_count {counts[-1]}.0", f"tedi_step_seconds_sum {total}"]
        )

    before = Histogram.parse(text([10, 10, 10, 10], 0.05), "tedi_step_seconds")
    after = Histogram.parse(text([10, 110, 200, 200], 5.05), "tedi_step_seconds")
    mean, p99 = after.since(before)
    assert mean == pytest.approx(5000 / 190) and p99 == pytest.approx(50.0)
    assert before.since(before) == (None, None)


def test_a_short_churning_soak_loses_nothing_memory_stays_flat_and_no_file_is_left(
    tmp_path: Path,
) -> None:
    """Two clients for 6 s, each deleting its session after about a second and making the
    next, the server keeping its sessions in a state dir (crash recovery)."""
    checkpoint = save_model(tiny_model(), tmp_path / "tiny.pt")
    state = tmp_path / "state"
    report = soak(
        2, 0.1, checkpoint, sample_s=0.5, log=lambda _: None, churn_s=1.0, state_dir=str(state)
    )
    assert report["lost"] == 0 and report["duplicated"] == 0, report
    assert not report["client_errors"] and report["server_alive"], report
    assert report["engine_errors"] == 0
    assert len(report["samples"]) == 12
    assert report["frames_received"] > 2 * 30 * 3  # 6 s of two clients, less each new start
    if Path("/proc/self/status").exists():
        assert report["rss_growth_mb"] is not None and report["rss_growth_mb"] <= 32
    assert report["sessions_created"] >= 6  # each session lives about 1 s
    assert report["state_files_max"] >= 1  # the server did write its sessions there
    assert report["state_files_left"] == 0
    assert report["targets"]["no session file left after every session is deleted"]
    (state / "x.json").write_text("{}")
    with pytest.raises(ValueError, match="not empty"):
        soak(1, 0.05, checkpoint, state_dir=str(state))


def test_the_soak_command_writes_its_report_and_plot(tmp_path: Path) -> None:
    out, png = tmp_path / "soak.json", tmp_path / "soak.png"
    argv = ["soak", "--sessions", "1", "--minutes", "0.05", "--sample-seconds", "1"]
    checkpoint = save_model(tiny_model(), tmp_path / "tiny.pt")
    argv += ["--checkpoint", checkpoint, "--out", str(out), "--plot", str(png)]
    code = main([*argv, "--json"])
    assert out.exists() and png.read_bytes()[:4] == b"\x89PNG"
    assert code in (0, 1)  # 1: a target missed, e.g. fps on a loaded machine
