"""Shared fixtures: where the shared motion data lives, skipping cleanly where it is absent."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from tests.helpers.paths import shared_data_dir


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"shared motion data not found at {path} (set TEDI_SHARED_DATA)")
    return path


@pytest.fixture(scope="session")
def bandai_dir() -> Path:
    return _need(shared_data_dir() / "bandai-namco")


@pytest.fixture(scope="session")
def bandai_files(bandai_dir: Path) -> list[Path]:
    return sorted(bandai_dir.rglob("*.bvh"))


@pytest.fixture(scope="session")
def cmu_files() -> list[Path]:
    return sorted(_need(shared_data_dir() / "cmu-sample" / "bvh").glob("*.bvh"))


@pytest.fixture(autouse=True)
def one_torch_thread(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Every test runs torch on one thread: shared 2-core machines stall 2-thread OpenMP badly
    when another process holds a core, and one thread keeps results bit-for-bit repeatable."""
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
