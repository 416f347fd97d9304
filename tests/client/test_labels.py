"""Labels through the Python client and tedi-client, against a loopback conditioned server."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tedi_client import (
    KEEP,
    AsyncClient,
    Client,
    Conflict,
    Invalid,
    LabelChange,
    Labels,
    ModelLabels,
    Session,
)
from tedi_client.cli import main
from tests.helpers.models import K, tiny_conditioned_model
from tests.helpers.server import LiveServer, make_server


@pytest.fixture
def cond() -> Iterator[LiveServer]:
    yield from make_server(tiny_conditioned_model(guidance=1.5))


@pytest.fixture
def client(cond: LiveServer) -> Iterator[Client]:
    with Client(cond.url) as c:
        yield c


def idle(session: Session) -> int:
    """next_seq once the session has made its first frame (no client: it then waits)."""
    deadline = time.monotonic() + 10
    while (nxt := session.status().next_seq) < 1:
        assert time.monotonic() < deadline, "the session never made its first frame"
        time.sleep(0.01)
    return nxt


def test_labels_sessions_and_switches_as_records(client: Client) -> None:
    assert client.labels() == ModelLabels(True, ("run", "walk", "wave"), ("happy", "tired"), 1.5)
    session = client.create_session(seed=3, action="walk", style="happy", guidance=2.0)
    nxt = idle(session)
    status = session.status()
    assert (status.labels, status.planned, status.guidance) == (Labels("walk", "happy"), (), 2.0)
    quick = session.set_labels(action="wave")  # quick by default: from the next frames
    assert (quick.frame, quick.planned_from, quick.transition) == (nxt + 1, nxt + 1, "quick")
    session.set_labels(action="walk", frame=nxt + 1)
    out = session.set_labels(action="run", transition="planned")
    assert (out.action, out.style, out.guidance) == ("run", "happy", 2.0)
    assert out.frame == nxt + K and out.planned_from == out.frame - K + 1 and out.pace is None
    later = session.set_labels(style=None, frame=out.frame + 20, guidance=3.0)
    assert (later.action, later.style, later.guidance) == ("run", None, 3.0)
    assert session.status().planned == (
        LabelChange(out.frame, "run", "happy"),
        LabelChange(out.frame + 20, "run", None),
    )
    with session.frames(pace="fast", count=out.frame + 21) as stream:
        seen = {f.seq: (f.action, f.style) for f in stream}
    assert seen[out.frame - 1] == ("walk", "happy") and seen[out.frame] == ("run", "happy")
    assert seen[out.frame + 20] == ("run", None)


def test_label_errors_raise_their_exceptions(client: Client, live: LiveServer) -> None:
    session = client.create_session(seed=1)
    nxt = idle(session)
    with pytest.raises(Invalid, match="this model knows: run, walk, wave"):
        session.set_labels(action="fly")
    with pytest.raises(Invalid, match="this model knows: happy, tired"):
        client.create_session(style="grumpy")
    late = session.set_labels(action="run", frame=0, transition="planned")
    assert late.frame == nxt  # a frame already generated is moved to the earliest
    with pytest.raises(ValueError, match="transition"):
        session.set_labels(action="run", transition="sudden")  # type: ignore[arg-type]
    with pytest.raises(Invalid):
        session.set_labels(guidance=11.0)
    with pytest.raises(ValueError, match="finite"):
        session.set_labels(guidance=float("nan"))
    assert session.set_labels(action=KEEP, style=KEEP, guidance=0.5).guidance == 0.5
    with Client(live.url) as plain:
        assert plain.labels() == ModelLabels(False, (), (), 1.0)
        other = plain.create_session(seed=1)
        with pytest.raises(Conflict, match="without action or style labels"):
            other.set_labels(action="run")
        assert other.status().labels is None


def test_the_async_api_does_the_same(cond: LiveServer) -> None:
    async def run() -> None:
        async with AsyncClient(cond.url) as client:
            assert (await client.labels()).actions == ("run", "walk", "wave")
            session = await client.create_session(seed=2, action="wave")
            out = await session.set_labels(style="tired", frame=5)
            assert (out.frame, out.action, out.style) == (5, "wave", "tired")
            async with session.frames(pace="fast", count=8) as stream:
                seen = [(f.action, f.style) async for f in stream]
            assert seen == [("wave", None)] * 5 + [("wave", "tired")] * 3

    asyncio.run(run())


def test_cli_lists_labels_records_with_them_and_switches(
    cond: LiveServer, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["--url", cond.url, "labels"]) == 0
    assert capsys.readouterr().out == (
        "actions: run, walk, wave\nstyles: happy, tired\nguidance: 1.5 (default)\n"
    )
    out = tmp_path / "run.bvh"
    argv = ["--url", cond.url, "record", "--seconds", "1", "--out", str(out), "--fast"]
    argv += ["--action", "run", "--style", "tired", "--guidance", "2", "--keep", "--json"]
    assert main([*argv, "--quiet"]) == 0
    summary = json.loads(capsys.readouterr().out)
    sid, token = summary["session"], summary["token"]
    status = cond.http.get(f"/sessions/{sid}", params={"token": token}).json()
    assert status["labels"] == {"action": "run", "style": "tired"} and status["guidance"] == 2.0
    switch = ["--url", cond.url, "switch", sid, f"--token={token}"]
    assert main([*switch, "--style", "", "--frame", "100", "--planned"]) == 0
    assert capsys.readouterr().out == (
        "action run, style (none), guidance 2: in force from frame 100 (planned from 85)\n"
    )
    assert main([*switch, "--guidance", "0.5", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["guidance"] == 0.5
    assert main([*switch, "--action", "fly"]) == 2
    assert "this model knows: run, walk, wave" in capsys.readouterr().err
    assert main(switch) == 2
    assert "give --action, --style or --guidance" in capsys.readouterr().err


def test_cli_on_an_unconditioned_server(
    live: LiveServer, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["--url", live.url, "labels"]) == 0
    assert capsys.readouterr().out == "this server's model takes no action or style labels\n"
    argv = ["--url", live.url, "record", "--seconds", "1", "--out", str(tmp_path / "x.bvh")]
    assert main([*argv, "--action", "run", "--quiet"]) == 2
    assert "409 conflict" in capsys.readouterr().err
