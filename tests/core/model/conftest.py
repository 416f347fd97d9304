"""A synthetic corpus and the tiny training config, for the tests that train (tests/helpers)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.helpers.synthetic import write_corpus
from tests.helpers.training import TINY


@pytest.fixture()
def run_setup(tmp_path: Path) -> tuple[Path, Path]:
    """(data folder of 8 synthetic clips, tiny.toml holding TINY)."""
    data = write_corpus(tmp_path / "data", clips=8, fps=30.0)
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    return data, config
