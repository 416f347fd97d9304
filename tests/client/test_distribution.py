"""The client as its own distribution: `pip install ./clients/python` into a fresh venv, with no
torch and no server in it, streams and records (BVH and binary glTF) from a running server."""

from __future__ import annotations

import json
import subprocess
import sys
import venv
from pathlib import Path

import pytest

from tests.helpers.paths import REPO
from tests.helpers.server import LiveServer

SCRIPT = """
import importlib.util, json, sys
from tedi_client import Client

url, out, glb = sys.argv[1:4]
with Client(url) as client:
    session = client.create_session(seed=3)
    frames = list(session.frames(pace="fast", count=300))
    session.record(out, count=300)
    session.record(glb, count=300)
    session.delete()
print(json.dumps({
    "frames": len(frames),
    "seqs": [frames[0].seq, frames[-1].seq],
    "torch": importlib.util.find_spec("torch") is not None,
    "server": importlib.util.find_spec("tedi_server") is not None,
    "core": importlib.util.find_spec("tedi_core") is not None,
}))
"""


@pytest.fixture(scope="module")
def client_venv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv (no system site-packages) with only clients/python installed in it."""
    root = tmp_path_factory.mktemp("client-venv")
    venv.create(root, with_pip=True)
    python = root / "bin" / "python"
    run = subprocess.run(
        [str(python), "-m", "pip", "install", "--quiet", str(REPO / "clients" / "python")],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    if run.returncode != 0:
        if "Could not find a version" in run.stderr or "No matching distribution" in run.stderr:
            pytest.skip(f"the client's dependencies cannot be installed here: {run.stderr[-300:]}")
        raise AssertionError(run.stderr)
    return python


def test_the_client_distribution_streams_and_records_alone(
    client_venv: Path, live: LiveServer, tmp_path: Path
) -> None:
    out, glb = tmp_path / "walk.bvh", tmp_path / "walk.glb"
    run = subprocess.run(
        [str(client_venv), "-c", SCRIPT, live.url, str(out), str(glb)],
        cwd=tmp_path,  # not the repository: its folders would be importable from there
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    assert report["frames"] == 300 and report["seqs"][1] - report["seqs"][0] == 299
    assert not report["torch"] and not report["server"] and not report["core"]
    text = out.read_text()
    assert text.startswith("HIERARCHY") and "Frames: 300" in text
    assert glb.read_bytes()[:4] == b"glTF"
    cli = client_venv.parent / "tedi-client"
    assert subprocess.run([str(cli), "--help"], capture_output=True, check=False).returncode == 0


def test_the_main_project_and_the_client_declare_the_same_websockets() -> None:
    """The client imports websockets.asyncio (13.0 and later): both declare it."""
    import tomllib

    main = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    client_file = REPO / "clients" / "python" / "pyproject.toml"
    client = tomllib.loads(client_file.read_text())["project"]["dependencies"]
    assert "websockets>=13" in main and "websockets>=13" in client
    assert "tedi-stream-client" in main  # the main project depends on the client
    assert not any(d.startswith(("torch", "fastapi")) for d in client)
    assert sys.version_info >= (3, 11)
