"""`tedi-export onnx`: a checkpoint in, the graph and the sidecar out; bad input is a message
and exit code 2, never a traceback."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import onnxruntime as ort
import pytest

from tedi_core.cli.export import main
from tedi_core.portable.export import FORMAT
from tests.helpers.checkpoints import tiny_checkpoint


def test_export_writes_the_graph_and_the_sidecar(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tiny_checkpoint(tmp_path / "m.pt")
    out = tmp_path / "engine" / "model"  # created as needed
    assert main(["onnx", "--checkpoint", str(tmp_path / "m.pt"), "--out", str(out)]) == 0
    summary = capsys.readouterr().out.strip()
    assert len(summary.splitlines()) == 1 and "K=16, C=49, s=[1, 2]" in summary
    assert sorted(p.name for p in out.iterdir()) == ["denoiser.json", "denoiser.onnx"]
    assert json.loads((out / "denoiser.json").read_text())["format"] == FORMAT
    session = ort.InferenceSession(str(out / "denoiser.onnx"), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["x", "levels"]  # unconditioned


def test_a_missing_checkpoint_is_a_clear_error(tmp_path: Path) -> None:
    script = shutil.which("tedi-export", path=str(Path(sys.executable).parent))  # the venv's bin
    assert script is not None, "pip install -e . installs the tedi-export script"
    missing = tmp_path / "nope.pt"
    run = subprocess.run(
        [script, "onnx", "--checkpoint", str(missing), "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert run.returncode == 2
    assert run.stderr == f"tedi-export: error: no such file: {missing}\n"  # no traceback
    assert not (tmp_path / "out").exists()


def test_a_file_that_is_no_checkpoint_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "m.pt").write_text("not a checkpoint")
    assert main(["onnx", "--checkpoint", str(tmp_path / "m.pt"), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tedi-export: error: ") and "not a safe tedi checkpoint" in err
