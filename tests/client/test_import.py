"""tedi_client is installed by game tools without torch: it must never import it."""

from __future__ import annotations

import subprocess
import sys

BLOCKED = ("torch", "tedi_core", "tedi_server")

CODE = f"""
import sys
for name in {BLOCKED!r}:
    sys.modules[name] = None  # any import of these now raises ImportError
import tedi_client, tedi_client.cli
try:
    tedi_client.cli.main(["record", "--help"])
except SystemExit as done:
    assert done.code == 0, done.code
for name in {BLOCKED!r}:
    del sys.modules[name]
print(sorted(m for m in sys.modules if m.split(".")[0] in {BLOCKED!r}))
"""


def test_the_client_and_its_cli_import_and_run_without_torch_or_the_server() -> None:
    done = subprocess.run(
        [sys.executable, "-c", CODE], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "[]"


def test_a_plain_import_leaves_torch_unloaded() -> None:
    code = "import sys, tedi_client, tedi_client.cli; print('torch' in sys.modules)"
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert done.stdout.strip() == "False"
