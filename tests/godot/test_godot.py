"""The Godot 3 client (clients/godot) run headless by godot3-server against a real server.

Each test starts a server on loopback with a tiny model, runs the project with a frame budget,
and reads back what it printed (clients/godot/README.md, "Headless"):

    TEDI_GODOT_FRAME seq=S bone=NAME quat=w,x,y,z root=x,y,z leaf=NAME pos=x,y,z
    TEDI_GODOT_CONTROL seq=S velocity=x,z|none        (each control message, steer.gd)
    TEDI_GODOT_OK frames=N bones=J seconds=S first_seq=A last_seq=B [max_error=E] [controls=C]

Skips where godot3-server is not on PATH (Debian: apt-get install godot3-server).
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest

from tedi_core.data.skeleton import Skeleton
from tests.helpers.models import tiny_conditioned_model, tiny_model
from tests.helpers.paths import REPO
from tests.helpers.server import LiveServer, make_server

GODOT = shutil.which("godot3-server")
PROJECT = REPO / "clients" / "godot"
RUN_TIMEOUT_S = 60.0  # the whole godot3-server process, start-up included

pytestmark = pytest.mark.skipif(
    GODOT is None, reason="godot3-server is not on PATH (Debian: apt-get install godot3-server)"
)


@dataclass(frozen=True)
class GodotRun:
    returncode: int
    stdout: str
    stderr: str
    frames: list[dict[str, str]]  # the fields of each TEDI_GODOT_FRAME line
    summary: dict[str, str] | None  # the fields of the TEDI_GODOT_OK line

    def numbers(self, line: int, field: str) -> list[float]:
        return [float(v) for v in self.frames[line][field].split(",")]


def run_godot(url: str, *args: str, data_home: Path) -> GodotRun:
    """Run the project headless against `url`; TEDI_* variables of this process are left out so
    that only `args` configure it."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("TEDI_")}
    env["LANG"] = "en_US.UTF-8"  # under the C locale godot3 prints locale errors
    env["XDG_DATA_HOME"] = str(data_home)  # its user:// folder
    assert GODOT is not None
    proc = subprocess.run(
        [GODOT, "--path", str(PROJECT), f"--tedi-url={url}", *args],
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
        env=env,
    )
    lines = proc.stdout.splitlines()
    oks = [fields(x) for x in lines if x.startswith("TEDI_GODOT_OK ")]
    assert len(oks) <= 1, proc.stdout
    return GodotRun(
        proc.returncode,
        proc.stdout,
        proc.stderr,
        [fields(x) for x in lines if x.startswith("TEDI_GODOT_FRAME ")],
        oks[0] if oks else None,
    )


def fields(line: str) -> dict[str, str]:
    """`TAG k=v k=v ...` as {k: v}."""
    return dict(token.split("=", 1) for token in line.split()[1:])


@pytest.fixture
def live() -> Iterator[LiveServer]:
    yield from make_server()


def carrier_server() -> Iterator[LiveServer]:
    """A server whose skeleton has a static carrier joint above the root (index 1), offset from
    it, like the bundled model's joint_Root above Hips."""
    model = tiny_model()
    skel = model.skeleton
    offsets = np.concatenate([[[3.0, 0.0, -2.0]], skel.offsets[:-1]])
    offsets[1] = [1.0, 90.0, -40.0]
    carried = Skeleton(
        ("joint_Root", *skel.names[:-1]),
        (-1, *(p + 1 for p in skel.parents[:-1])),
        offsets,
        (None,) * 7,
        1,
    )
    yield from make_server(dataclasses.replace(model, skeleton=carried))


def test_headless_client_poses_90_frames_in_5_s(live: LiveServer, tmp_path: Path) -> None:
    """A game's run: realtime JSON frames, at least 90 within 5 s of the WebSocket opening,
    each applied to a Skeleton of every /skeleton joint; it deletes its session and exits 0."""
    skeleton = live.http.get("/skeleton").json()
    joints = skeleton["joints"]
    run = run_godot(
        live.url,
        "--tedi-frames=90",
        "--tedi-print-every=10",
        "--tedi-timeout=30",
        data_home=tmp_path,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    assert "TEDI_GODOT_FAIL" not in run.stdout + run.stderr
    assert run.summary is not None, run.stdout
    assert int(run.summary["frames"]) >= 90
    assert int(run.summary["bones"]) == len(joints)
    assert float(run.summary["seconds"]) <= 5.0
    assert (run.summary["first_seq"], run.summary["last_seq"]) == ("0", "89")
    assert [int(f["seq"]) for f in run.frames] == [0, *range(9, 90, 10)]
    assert {f["bone"] for f in run.frames} == {joints[skeleton["root"]]["name"]}
    assert run.numbers(0, "quat") != run.numbers(-1, "quat")  # the root bone's pose moved
    assert run.numbers(0, "pos") != run.numbers(-1, "pos")
    assert live.app.state.tedi.engine.sessions == {}


@pytest.mark.parametrize("carrier", [False, True], ids=["root_on_top", "carrier_above_root"])
def test_skeleton_joints_match_the_servers_positions(carrier: bool, tmp_path: Path) -> None:
    """With ?positions=true the client measures every bone's global position in its Skeleton
    against the server's forward kinematics, on every frame: the quaternion order, the rest
    offsets, the root translation and the carriers' rotations all agree to float precision."""
    for live in carrier_server() if carrier else make_server():
        joints = live.http.get("/skeleton").json()["joints"]
        run = run_godot(
            live.url, "--tedi-frames=60", "--tedi-pace=fast", "--tedi-check", data_home=tmp_path
        )
        assert run.returncode == 0, run.stdout + run.stderr
        assert run.summary is not None
        assert (run.summary["frames"], run.summary["bones"]) == ("60", str(len(joints)))
        assert float(run.summary["max_error"]) < 1e-3  # cm
        built = next(x for x in run.stdout.splitlines() if x.startswith("TEDI_GODOT_SKELETON "))
        assert fields(built)["carriers"] == ("1" if carrier else "0")


def test_client_fails_when_its_session_is_deleted(live: LiveServer, tmp_path: Path) -> None:
    """The session is deleted mid-stream: the server closes the stream with 1001 and the client
    reports it and exits 1 without a summary. With pace=fast: under realtime pacing the server
    now drops the connection without a close frame, which the client reports as such."""

    def delete_after_20_frames() -> None:
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while time.monotonic() < deadline:
            for session in list(live.app.state.tedi.engine.sessions.values()):
                if session.next_seq > 20:
                    auth = {"Authorization": f"Bearer {session.token}"}
                    httpx.delete(f"{live.url}/sessions/{session.id}", headers=auth)
                    return
            time.sleep(0.02)

    deleter = threading.Thread(target=delete_after_20_frames, daemon=True)
    deleter.start()
    run = run_godot(live.url, "--tedi-frames=1000000", "--tedi-pace=fast", data_home=tmp_path)
    deleter.join(timeout=5)
    assert run.returncode == 1, run.stdout + run.stderr
    assert run.summary is None
    assert "TEDI_GODOT_FAIL the server closed the stream after " in run.stderr
    assert "(code 1001: session closed)" in run.stderr
    assert "TEDI_GODOT_WARNING" not in run.stderr  # it knows the session is gone


def test_client_fails_without_a_server(tmp_path: Path) -> None:
    with socket.socket() as s:  # a loopback port that nothing listens on once closed
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    run = run_godot(f"http://127.0.0.1:{port}", "--tedi-timeout=20", data_home=tmp_path)
    assert run.returncode == 1
    assert "TEDI_GODOT_FAIL GET /skeleton: no answer" in run.stderr


def test_headless_client_asks_for_labels_and_prints_them(tmp_path: Path) -> None:
    for live in make_server(tiny_conditioned_model()):
        run = run_godot(
            live.url,
            "--tedi-frames=20",
            "--tedi-print-every=10",
            "--tedi-pace=fast",
            "--tedi-action=walk",
            "--tedi-style=tired",
            data_home=tmp_path,
        )
        assert run.returncode == 0, run.stdout + run.stderr
        assert run.frames and all(
            (f["action"], f["style"]) == ("walk", "tired") for f in run.frames
        )
        refused = run_godot(live.url, "--tedi-action=fly", data_home=tmp_path)
        assert refused.returncode == 1
        assert "unknown action 'fly'" in refused.stderr


def test_headless_client_steers_with_its_input_actions(live: LiveServer, tmp_path: Path) -> None:
    """--tedi-steer holds tedi_right (D, the right arrow, the stick right) for 60 frames, as a
    player would: one control message to the camera's right (+x: main.tscn's camera looks down
    -z) at walk speed, the root goes that way at about that speed, and letting go sends a stop."""
    run = run_godot(
        live.url,
        "--tedi-frames=105",
        "--tedi-print-every=5",
        "--tedi-timeout=30",
        "--tedi-steer=tedi_right",
        "--tedi-steer-frames=60",
        data_home=tmp_path,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    assert "TEDI_GODOT_WARNING" not in run.stderr
    lines = run.stdout.splitlines()
    speeds = next(fields(x) for x in lines if x.startswith("TEDI_GODOT_STEER "))
    assert speeds == {"walk": "120.0", "run": "260.0"}  # no speed table: the fallbacks
    sent = [fields(x) for x in lines if x.startswith("TEDI_GODOT_CONTROL ")]
    assert [c["velocity"] for c in sent] == ["120.0,0.0", "0.0,0.0"]  # a held key sends once
    assert int(sent[1]["seq"]) >= 55  # let go after 60 frames (the seq it had reached)
    assert run.summary is not None and run.summary["controls"] == "2"
    root = {int(f["seq"]): [float(v) for v in f["root"].split(",")] for f in run.frames}
    vx, vz = root[59][0] - root[29][0], root[59][2] - root[29][2]  # over 1 s, past the ramp
    assert 60 < vx < 180 and abs(vz) < 0.3 * vx, (vx, vz)
    still = math.dist(root[104][::2], root[94][::2]) * 3  # units/s over the last 1/3 s
    assert still < 30, f"still moving at {still:.0f} units/s after the stop"

    refused = run_godot(live.url, "--tedi-steer=tedi_jump", data_home=tmp_path)
    assert refused.returncode == 1
    assert "TEDI_GODOT_FAIL --tedi-steer: no input action tedi_jump" in refused.stderr
