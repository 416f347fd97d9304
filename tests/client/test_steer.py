"""Live steering through the Python client and tedi-client drive, against the loopback server.

The tiny model is untrained, but a command writes the root's displacement into the buffer, so
the root's ground speed still reaches the commanded one once the ramp is over.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from tedi_client import (
    AsyncClient,
    AsyncSession,
    Client,
    ControlInfo,
    ControlSet,
    ControlState,
    Frame,
    Invalid,
)
from tedi_client.cli import build_parser, main
from tedi_core.data.bvh import read_bvh
from tests.helpers.server import LiveServer

WINDOW = 15  # frames: the last 0.5 s, where the mean ground speed is measured
TOLERANCE = 0.25  # of the commanded speed


def ground_speed(frames: Sequence[Frame], fps: float = 30.0) -> float:
    """The root's mean ground speed over `frames` (units/s): its XZ path over their time."""
    xz = np.stack([f.root[[0, 2]] for f in frames]).astype(np.float64)
    return float(np.linalg.norm(np.diff(xz, axis=0), axis=1).sum() * fps / (len(frames) - 1))


def ground_direction(frames: Sequence[Frame]) -> np.ndarray:
    """The unit direction of the root's XZ displacement over `frames`."""
    d = (frames[-1].root[[0, 2]] - frames[0].root[[0, 2]]).astype(np.float64)
    return d / np.linalg.norm(d)


def test_steer_over_rest_answers_from_a_later_frame_and_the_root_follows(
    live: LiveServer,
) -> None:
    with Client(live.url) as client:
        info = client.control_info()
        size = 10 * 60.61432  # MAX_SPEED sizes/s of the synthetic skeleton (size ~60.6)
        assert info == ControlInfo(pytest.approx(size, rel=1e-3), {}, 30.0, info.units)
        session = client.create_session(seed=1)
        with session.frames(pace="fast") as stream:
            frames = [next(stream) for _ in range(10)]
            before = session.status().next_seq
            out = session.steer(np.array([250.0, 0.0]))  # any 2-sequence, numpy included
            assert out.frame >= before >= frames[-1].seq + 1
            assert out.velocity == (250.0, 0.0) and out.facing is None and out.action is None
            assert out.ramp_frames >= 1
            assert session.status().control == ControlState((250.0, 0.0), None, out.frame)
            while frames[-1].seq < out.frame + out.ramp_frames + 2 * WINDOW:
                frames.append(next(stream))
            last = frames[-WINDOW:]
            assert ground_speed(last) == pytest.approx(250.0, rel=TOLERANCE)
            assert ground_direction(last) @ np.array([1.0, 0.0]) > 0.9
            back = session.steer(None)  # the model's own motion again
        assert (back.velocity, back.facing) == (None, None)
        assert session.status().control is None


def test_bad_commands_raise_before_or_at_the_server(live: LiveServer) -> None:
    with Client(live.url) as client:
        session = client.create_session(seed=2)
        with pytest.raises(Invalid, match="limit") as over:
            session.steer([1e9, 0])  # NaN is not JSON: a finite speed over the limit
        assert over.value.status == 422
        with pytest.raises(ValueError, match="finite"):
            session.steer((float("nan"), 0.0))
        with pytest.raises(ValueError, match=r"\[x, z\]"):
            session.steer([1.0, 2.0, 3.0])
        with pytest.raises(ValueError, match=r"\[x, z\]"):
            session.steer(["fast", 0])  # type: ignore[list-item]
        assert session.status().control is None


async def wait_for_control(session: AsyncSession, velocity: tuple[float, float]) -> int:
    """The frame from which the session's live command is `velocity` (sent on the stream)."""
    deadline = time.monotonic() + 10
    while (control := (await session.status()).control) is None or control.velocity != velocity:
        assert time.monotonic() < deadline, f"the command never arrived: {control}"
        await asyncio.sleep(0.01)
    return control.frame


def test_steer_over_the_websocket_newest_wins_and_the_root_follows(live: LiveServer) -> None:
    async def scenario() -> list[Frame]:
        async with AsyncClient(live.url) as client:
            session = await client.create_session(seed=3)
            async with session.frames(pace="fast") as stream:
                await stream.steer((0.0, 100.0))  # not connected yet: sent after the hello
                frames = [await stream.__anext__()]
                await wait_for_control(session, (0.0, 100.0))
                for speed in range(150, 251, 10):  # a burst: held back, the newest goes
                    await stream.steer([float(speed), 0.0])
                start = await wait_for_control(session, (250.0, 0.0))
                async for frame in stream:
                    frames.append(frame)
                    if frame.seq >= start + 30 + 2 * WINDOW:  # the ramp is at most 24 frames
                        break
                assert stream.last_error is None
            return frames

    frames = asyncio.run(scenario())
    assert [f.seq for f in frames] == list(range(len(frames)))
    assert ground_speed(frames[-WINDOW:]) == pytest.approx(250.0, rel=TOLERANCE)
    assert ground_direction(frames[-WINDOW:]) @ np.array([1.0, 0.0]) > 0.9


def test_a_refused_stream_command_is_surfaced_and_the_frames_go_on(
    live: LiveServer, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING, logger="tedi_client.stream")
    with Client(live.url) as client:
        session = client.create_session(seed=4)
        with session.frames(pace="realtime", format="json") as stream:
            frames = [next(stream) for _ in range(3)]
            stream.steer([1e9, 0])
            while stream.last_error is None:
                assert len(frames) < 300, "no error message in 10 s"
                frames.append(next(stream))
            frames += [next(stream) for _ in range(5)]  # the stream goes on
        assert session.status().control is None  # the refused command changed nothing
    error = stream.last_error
    assert [f.seq for f in frames] == list(range(len(frames)))
    assert error is not None and error.about == "control" and "limit" in error.message
    assert "refused a control message" in caplog.text


def write_script(path: Path, commands: object) -> Path:
    path.write_text(json.dumps(commands))
    return path


def test_drive_sends_each_command_and_prints_the_speed_it_measured(
    live: LiveServer, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    script = write_script(
        tmp_path / "drive.json",
        [{"t": 0, "velocity": [0, 200]}, {"t": 1, "velocity": [150, 0], "facing": [0, 1]}],
    )
    argv = ["--url", live.url, "drive", str(script), "--tail", "1"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    assert len(lines) == 3 and "driving --session " in captured.err
    assert lines[0].startswith("t    0.00 s  velocity [0, 200] (200.0 units/s)  facing free")
    assert lines[1].startswith("t    1.00 s  velocity [150, 0] (150.0 units/s)  facing [0, 1]")
    assert all("ground speed " in line for line in lines[:2])
    assert lines[2].startswith("drove session ") and "61 frames (2.0 s)" in lines[2]
    out = tmp_path / "drive.bvh"
    assert main([*argv, "--rest", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["via"] == "rest" and summary["frames"] == 61 and summary["out"] == str(out)
    first, second = summary["commands"]
    assert (first["t"], first["velocity"], first["asked_speed"]) == (0.0, [0.0, 200.0], 200.0)
    assert second["facing"] == [0.0, 1.0] and second["frame"] >= second["sent_at"]
    assert all(c["speed"] is not None and c["error"] is None for c in summary["commands"])
    assert read_bvh(out).num_frames == 61
    assert live.http.get("/healthz").json()["sessions"] == 0  # both deleted


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("[{", "not JSON"),
        ('{"t": 0}', "a drive script is a non-empty list"),
        ("[]", "a drive script is a non-empty list"),
        ('[{"t": 1, "velocity": [1, 0]}, {"t": 0.5}]', "command 2: t 0.5 does not come after 1"),
        ('[{"t": 0, "velocity": [1]}]', "command 1: velocity must be [x, z]"),
        ('[{"t": 0, "speed": 3}]', "command 1: unknown fields ['speed']"),
        ('[{"velocity": [1, 0]}]', "command 1: no t"),
        ('[{"t": -1}]', "command 1: t must be a number of seconds >= 0"),
        ('[{"t": 0, "facing": [0, 0]}]', "command 1: facing must be a direction"),
        ('[{"t": 0, "velocity": [1e9, 0]}]', "command 1: velocity [1000000000.0, 0.0] is 1e+09"),
    ],
)
def test_a_bad_script_exits_2_with_a_message(
    live: LiveServer,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    content: str,
    message: str,
) -> None:
    script = tmp_path / "bad.json"
    script.write_text(content)
    assert main(["--url", live.url, "drive", str(script)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"tedi-client: error: {script}: ") and message in err, err
    assert live.http.get("/healthz").json()["sessions"] == 0  # refused before any session


def test_drive_usage_errors_and_help(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["drive", str(tmp_path / "missing.json")]) == 2
    assert "cannot read" in capsys.readouterr().err
    with pytest.raises(SystemExit) as half:
        main(["drive", "x.json", "--session", "abc"])
    assert half.value.code == 2 and "both --session and --token" in capsys.readouterr().err
    assert "drive" in build_parser().format_help()
    with pytest.raises(SystemExit) as done:
        main(["drive", "--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    for option in ["SCRIPT", "--tail", "--rest", "--out", "--session", "--token", "--json"]:
        assert option in text, option
    assert "examples/drive.json" in text


def test_a_superseded_command_reads_as_one_never_applied() -> None:
    """The server's 202 for a REST command a newer one replaced (docs/protocol.md, "How many
    commands"); a command applied reads as before."""
    dropped = ControlSet.from_json({"superseded": True, "velocity": [1.0, 0.0], "facing": None})
    assert dropped.superseded and dropped.frame is None and dropped.velocity == (1.0, 0.0)
    applied = ControlSet.from_json(
        {"frame": 4, "velocity": [1.0, 0.0], "facing": None, "action": None, "ramp_frames": 6}
    )
    assert not applied.superseded and applied.frame == 4 and applied.ramp_frames == 6
