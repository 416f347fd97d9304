"""A benchmark's report as JSON: printed, and written to a file where one is asked for."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def write_json(report: dict[str, Any], path: str | Path | None) -> None:
    """Write `report` to `path` (its folders made) when given; print it either way."""
    text = json.dumps(report, indent=2)
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(text + "\n")
    print(text)
