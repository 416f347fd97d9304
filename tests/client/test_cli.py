"""tedi-client end to end, in-process, against the loopback server."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import pytest

from tedi_client import Client
from tedi_client.cli import build_parser, main
from tedi_core.data.bvh import read_bvh
from tests.helpers.server import LiveServer
from tests.helpers.synthetic import clip_bvh


def write_clip(path: Path, frames: int, seed: int = 0, fps: float = 30.0) -> Path:
    path.write_text(clip_bvh(frames, seed, fps))
    return path


def test_record_ten_seconds_with_a_primer_a_guide_and_a_trajectory(
    live: LiveServer, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    primer = write_clip(tmp_path / "primer.bvh", 20, seed=1, fps=60.0)
    guide = write_clip(tmp_path / "wave@home.bvh", 12, seed=2)  # an @ in the name is fine
    traj = tmp_path / "path.json"
    traj.write_text(json.dumps({"start": 80, "xz": [[i, 0] for i in range(30)]}))
    out = tmp_path / "walk.bvh"
    argv = ["--url", live.url, "record", "--seconds", "10", "--out", str(out), "--fast"]
    argv += ["--primer", str(primer), "--guide", f"{guide}@40", "--trajectory", str(traj)]
    assert main([*argv, "--seed", "3", "--frames-per-step", "2", "--json"]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert summary["frames"] == 300 and summary["seconds"] == 10.0
    assert summary["first_seq"] == 0 and "token" not in summary
    assert "guide " in captured.err and "frames 40..51" in captured.err
    assert "trajectory: frames 80..109" in captured.err
    assert "recording" in captured.err  # the progress bar
    bvh = read_bvh(out)
    skeleton = live.http.get("/skeleton").json()
    assert bvh.num_frames == 300
    assert bvh.names == [j["name"] for j in skeleton["joints"]]
    assert list(bvh.parents) == [j["parent"] for j in skeleton["joints"]]
    assert live.http.get("/healthz").json()["sessions"] == 0  # deleted after recording


def test_record_with_named_clips_and_keep(
    with_clips: LiveServer, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "named.bvh"
    argv = ["--url", with_clips.url, "record", "--seconds", "2", "--out", str(out), "--fast"]
    argv += ["--primer-clip", "clip_01", "--guide-clip", "clip_00@30", "--keep", "--quiet"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert captured.err == ""  # --quiet
    assert captured.out.startswith(f"wrote {out}: 60 frames (2.0 s) of session ")
    session_id, token = captured.out.split(" (kept: --session ")[1].split(" --token=")
    token = token.rstrip(")\n")
    assert read_bvh(out).num_frames == 60
    # the token is printed as --token=T: it may begin with "-", which --token T would misread
    assert main(["--url", with_clips.url, "status", session_id, f"--token={token}"]) == 0
    status = json.loads(capsys.readouterr().out)
    assert status["id"] == session_id and status["primer"] == "clip_01"
    assert main(["--url", with_clips.url, "clips"]) == 0
    listing = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in listing] == ["clip_00", "clip_01"]
    assert main(["--url", with_clips.url, "clips", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)[0] == {
        "name": "clip_00",
        "frames": 20,
        "seconds": pytest.approx(20 / 30),
        "source": "clips_dir",
    }


def test_a_late_guide_exits_2_and_says_the_earliest_frame(
    live: LiveServer, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    guide = write_clip(tmp_path / "g.bvh", 12)
    out = tmp_path / "late.bvh"
    argv = ["--url", live.url, "record", "--seconds", "1", "--out", str(out), "--fast"]
    assert main([*argv, "--guide", f"{guide}@1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tedi-client: error: 409 conflict:") and "earliest frame: " in err
    assert not out.exists()
    assert live.http.get("/healthz").json()["sessions"] == 0  # the session was deleted


def test_server_connection_and_input_errors_exit_2(
    live: LiveServer, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        dead = f"http://127.0.0.1:{s.getsockname()[1]}"
        assert main(["--url", dead, "--timeout", "2", "clips"]) == 2
    assert "ConnectError" in capsys.readouterr().err
    out = str(tmp_path / "x.bvh")
    record = ["--url", live.url, "record", "--seconds", "1", "--out", out]
    assert main([*record, "--primer", str(tmp_path / "missing.bvh")]) == 2
    assert "cannot read" in capsys.readouterr().err
    assert main([*record, "--primer-clip", "nope"]) == 2
    assert "404 not_found" in capsys.readouterr().err
    assert main([*record, "--frames-per-step", "3"]) == 2
    assert "422 invalid" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text('{"xz": []}')
    assert main([*record, "--trajectory", str(bad)]) == 2
    assert "trajectory" in capsys.readouterr().err
    assert main(["--url", live.url, "status", "nope", "--token", "t"]) == 2
    assert "unknown session" in capsys.readouterr().err
    session_id = live.create(seed=1)["id"]
    assert main(["--url", live.url, "status", session_id, "--token=-looks-like-an-option"]) == 2
    assert "403 forbidden" in capsys.readouterr().err  # parsed as a token, refused as one
    with pytest.raises(SystemExit) as usage:
        main([*record, "--guide", "no-frame"])
    assert usage.value.code == 2 and "FILE@FRAME" in capsys.readouterr().err
    with pytest.raises(SystemExit) as half:
        main(["--url", live.url, "watch", "--session", "abc"])
    assert half.value.code == 2 and "both --session and --token" in capsys.readouterr().err


def test_watch_prints_frame_rate_and_latency(
    live: LiveServer, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["--url", live.url, "watch", "--seconds", "2.5", "--json"]) == 0
    reports = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert all(
        r.keys() == {"seq", "t", "fps", "latency_ms", "max_latency_ms", "reconnects"}
        for r in reports
    )
    assert len(reports) >= 2 and 25 < reports[1]["fps"] < 35  # a whole second in realtime
    assert 0 <= reports[1]["latency_ms"] <= reports[1]["max_latency_ms"] < 1000
    with Client(live.url) as client:  # an existing session, printed as text
        session = client.create_session(seed=1)
        argv = ["--url", live.url, "watch", "--session", session.id, f"--token={session.token}"]
        assert main([*argv, "--seconds", "1.5", "--fast"]) == 0
        assert "fps  latency" in capsys.readouterr().out
        assert session.status().id == session.id  # not deleted: it was not ours


def test_help_documents_every_command_and_option(capsys: pytest.CaptureFixture[str]) -> None:
    parser = build_parser()
    assert "--api-key" in parser.format_help() and "--url" in parser.format_help()
    for command, options in {
        "record": [
            "--seconds",
            "--out",
            "--primer",
            "--primer-clip",
            "--guide",
            "--guide-clip",
            "--trajectory",
            "--seed",
            "--frames-per-step",
            "--fast",
            "--keep",
        ],
        "watch": ["--session", "--token", "--seconds", "--fast", "--json"],
        "clips": ["--json"],
        "status": ["--token"],
    }.items():
        with pytest.raises(SystemExit) as done:
            main([command, "--help"])
        assert done.value.code == 0
        text = capsys.readouterr().out
        for option in options:
            assert option in text, (command, option)
