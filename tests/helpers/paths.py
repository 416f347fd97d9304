"""Where the tests find files outside tests/: the repository and the shared motion data."""

from __future__ import annotations

import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]  # tests/helpers/paths.py -> the repository root


def shared_data_dir() -> Path:
    """The shared motion data next to the repository, or $TEDI_SHARED_DATA."""
    env = os.environ.get("TEDI_SHARED_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"
