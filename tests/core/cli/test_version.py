"""Every console script answers --version with its name and tedi_core's version."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import pytest

import tedi_core
from tedi_core.cli import bench, data, eval, export, generate, train
from tedi_server import cli as server_cli

Main = Callable[[Sequence[str] | None], int]
SCRIPTS: dict[str, Main] = {
    "tedi-data": data.main,
    "tedi-train": train.main,
    "tedi-generate": generate.main,
    "tedi-bench": bench.main,
    "tedi-eval": eval.main,
    "tedi-export": export.main,
    "tedi-serve": server_cli.main,
    "tedi-drain": server_cli.drain_main,
}


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_version_prints_the_script_and_package_version(
    name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as done:
        SCRIPTS[name](["--version"])
    assert done.value.code == 0
    assert capsys.readouterr().out == f"{name} {tedi_core.__version__}\n"
