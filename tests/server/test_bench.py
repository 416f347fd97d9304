"""tedi-bench server: one short run on a tiny model, and its memory probes."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from tedi_server.bench import PeakRss, bench_server, rss_mb
from tests.helpers.checkpoints import save_model
from tests.helpers.models import tiny_model


def test_rss_is_read_from_proc_and_its_peak_is_sampled() -> None:
    if not Path("/proc/self/status").exists():
        pytest.skip("RSS is read from Linux /proc")
    now = rss_mb(os.getpid())
    assert now is not None and now > 1
    with PeakRss(os.getpid(), every_s=0.01) as peak:
        block = bytearray(64 * 1024 * 1024)  # touched: resident
        block[::4096] = b"x" * len(block[::4096])
        deadline = time.monotonic() + 5
        while (peak.peak is None or peak.peak < now + 48) and time.monotonic() < deadline:
            time.sleep(0.01)
    assert peak.peak is not None and peak.peak >= now + 48
    assert rss_mb(2**22 + 12345) is None  # no such process


def test_a_short_server_bench_reports_memory_against_sessions(tmp_path: Path) -> None:
    path = save_model(tiny_model(), tmp_path / "tiny.pt")
    report = bench_server(2, 0.5, path, threads=1, fast_seconds=0.5, log=lambda _: None)
    assert report["lost"] == 0 and report["duplicated"] == 0
    assert report["backend"] == "onnx"  # TEDI_BACKEND auto on a float32 CPU: server and raw sampler
    assert len(report["overhead_rounds"]) == 5
    assert (
        min(report["overhead_rounds"]) <= report["overhead_ratio"] <= max(report["overhead_rounds"])
    )
    if Path("/proc/self/status").exists():
        assert report["rss_mb"] >= report["rss_mb_idle"] > 10
        per = (report["rss_mb"] - report["rss_mb_idle"]) / 2
        assert report["rss_mb_per_session"] == pytest.approx(per, abs=0.06)
