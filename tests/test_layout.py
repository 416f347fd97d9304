"""The layout docs/architecture.md describes: the data path runs one way through tedi_core's
subpackages, the server is never imported by the core's modules at import time, and no test
module imports another test module."""

from __future__ import annotations

import ast
from pathlib import Path

from tests.helpers.paths import REPO

CORE = REPO / "tedi_core"
# what each subpackage may import of tedi_core (besides itself)
ALLOWED = {
    "data": set(),
    "model": {"data"},
    "sampling": {"data", "model"},
    "evaluation": {"data", "model", "sampling"},
}


def imported(path: Path) -> list[tuple[str, int]]:
    """(module, line) of every import in a file, top-level or nested."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.module, node.lineno))
        elif isinstance(node, ast.Import):
            out += [(alias.name, node.lineno) for alias in node.names]
    return out


def test_tedi_core_keeps_at_most_four_loose_modules() -> None:
    loose = sorted(p.name for p in CORE.glob("*.py") if p.name != "__init__.py")
    assert len(loose) <= 4, loose


def test_the_data_path_runs_one_way_through_tedi_core() -> None:
    wrong = []
    for package, allowed in ALLOWED.items():
        for path in sorted((CORE / package).glob("*.py")):
            for module, line in imported(path):
                parts = module.split(".")
                upstream = parts[0] == "tedi_core" and len(parts) > 1
                if parts[0] == "tedi_server" or (
                    upstream and parts[1] != package and parts[1] not in allowed
                ):
                    wrong.append(f"{path.relative_to(REPO)}:{line} imports {module}")
    assert not wrong, "\n".join(wrong)


def test_no_test_module_imports_another_test_module() -> None:
    wrong = []
    for path in sorted((REPO / "tests").rglob("*.py")):
        for module, line in imported(path):
            if module.startswith("tests.") and not module.startswith("tests.helpers"):
                wrong.append(f"{path.relative_to(REPO)}:{line} imports {module}")
    assert not wrong, "\n".join(wrong)
