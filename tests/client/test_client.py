"""The REST side of the client against a real loopback server: records, steering, errors."""

from __future__ import annotations

import asyncio
import json
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from tedi_client import (
    ApiError,
    AsyncClient,
    AtCapacity,
    Client,
    Clip,
    Conflict,
    Forbidden,
    Invalid,
    NotFound,
    ServerUnreachable,
    SessionStatus,
    TooLarge,
    Trajectory,
    Unauthorized,
)
from tedi_client.errors import api_error
from tests.helpers.server import LiveServer, make_server
from tests.helpers.synthetic import clip_bvh


def warmed_up(status: Callable[[], SessionStatus]) -> SessionStatus:
    """The status once a new session has made its first frame in advance (it then waits for a
    client), so that earliest_schedulable holds still."""
    deadline = time.monotonic() + 10
    while (now := status()).next_seq < 1:
        assert time.monotonic() < deadline, "the session never made its first frame"
        time.sleep(0.01)
    return now


@pytest.fixture
def client(live: LiveServer) -> Iterator[Client]:
    with Client(live.url) as c:
        yield c


def test_the_model_routes_as_records(client: Client) -> None:
    skel = client.skeleton()
    assert skel.names[:2] == ("Hips", "Leg_L") and skel.parents[:3] == (-1, 0, 1)
    assert skel.root == 0 and skel.fps == 30.0 and skel.frames_per_step == (1, 2, 4)
    assert skel.offsets.shape == (7, 3) and skel.offsets[2].tolist() == [0.0, -40.0, 0.0]
    assert skel.contacts == ("left_heel", "left_toe", "right_heel", "right_toe")
    assert client.clips() == []
    assert client.health()["status"] == "ok"


def test_a_session_is_steered_inspected_snapshotted_and_deleted(client: Client) -> None:
    session = client.create_session(seed=42, frames_per_step=2)
    assert session.info is not None and session.info.seed == 42
    assert session.info.frames_per_step == 2 and session.info.next_seq == 0
    assert session.token not in repr(session)
    guide = session.add_guide(Clip.bvh(clip_bvh(12, 4)), frame=40)
    assert (guide.id, guide.name, guide.state) == (1, "upload.bvh", "scheduled")
    assert guide.frames == range(40, 52)
    span = session.set_trajectory(Trajectory(60, np.stack([np.arange(30.0), np.zeros(30)], 1)))
    assert (span.start, span.last) == (60, 89) and len(span.frames) == 30
    status = session.status()
    assert status.id == session.id and status.seed == 42 and status.clients == 0
    assert status.guides == (guide,) and status.trajectory == span
    assert status.earliest_schedulable >= 5 and status.primer is None
    cancelled = session.cancel_guide(guide.id)
    assert cancelled.state == "cancelled"
    assert [g.state for g in session.guides()] == ["cancelled"]
    snapshot = session.snapshot()
    copy = client.restore_session(snapshot)
    assert copy.id != session.id and copy.info is not None
    assert copy.info.next_seq == snapshot["next_seq"]
    session.delete()
    with pytest.raises(NotFound):
        session.status()
    again = client.session(copy.id, copy.token)  # attached by id and token
    assert again.status().id == copy.id and again.info is None


def test_a_new_primer_and_clips_by_name(with_clips: LiveServer) -> None:
    with Client(with_clips.url) as client:
        assert [(c.name, c.frames, c.source) for c in client.clips()] == [
            ("clip_00", 20, "clips_dir"),
            ("clip_01", 30, "clips_dir"),
        ]
        session = client.create_session(seed=1, primer=Clip.named("clip_00"))
        assert session.status().primer == "clip_00"
        assert session.add_guide(Clip.named("clip_01"), frame=50).frames == range(50, 80)
        result = session.set_primer(Clip.bvh(clip_bvh(24, 3)))
        assert result.primer_frames == 24 and result.guides_cancelled == 1
        assert result.starts_at == session.status().next_seq
        with pytest.raises(NotFound, match="no-such-clip"):
            session.add_guide(Clip.named("no-such-clip"), frame=100)


def test_a_guide_from_a_file_and_a_trajectory_from_json(client: Client, tmp_path: Path) -> None:
    path = tmp_path / "g.bvh"
    path.write_text(clip_bvh(10, 4))
    session = client.create_session(seed=3)
    assert session.add_guide(Clip.file(path), frame=30).frames == range(30, 40)
    traj = tmp_path / "t.json"
    traj.write_text(json.dumps({"start": 50, "xz": [[0, 0], [1, 0]], "height": [90, 91]}))
    assert session.set_trajectory(Trajectory.from_file(traj)).frames == range(50, 52)
    for bad in ({"start": 1}, {"start": 1.5, "xz": [[0, 0]]}, {"start": 1, "xz": [1, 2]}):
        traj.write_text(json.dumps(bad))
        with pytest.raises(ValueError, match=str(traj)):
            Trajectory.from_file(traj)
    traj.write_text(json.dumps({"start": 1, "xz": [[0, 0]], "height": [1, 2]}))
    with pytest.raises(ValueError, match="one value per xz"):
        Trajectory.from_file(traj)


def test_a_late_or_overlapping_guide_raises_conflict_with_the_earliest_frame(
    client: Client,
) -> None:
    session = client.create_session(seed=2)
    earliest = warmed_up(session.status).earliest_schedulable
    with pytest.raises(Conflict) as late:
        session.add_guide(Clip.bvh(clip_bvh(12, 4)), frame=1)
    assert late.value.status == 409 and late.value.error == "conflict"
    assert late.value.earliest_frame == earliest == 6  # frame 0 made, plus the margin of 5
    assert "too late" in late.value.message
    assert session.add_guide(Clip.bvh(clip_bvh(12, 4)), frame=earliest).start == earliest
    session.add_guide(Clip.bvh(clip_bvh(12, 4)), frame=100)
    with pytest.raises(Conflict) as clash:
        session.add_guide(Clip.bvh(clip_bvh(12, 4)), frame=105)
    assert clash.value.earliest_frame == 112
    with pytest.raises(Conflict) as traj:
        session.set_trajectory(Trajectory(0, np.zeros((3, 2))))
    assert traj.value.earliest_frame is not None and traj.value.earliest_frame >= 5
    with pytest.raises(NotFound):
        session.cancel_guide(99)


def test_unknown_sessions_wrong_tokens_and_bad_input_raise_their_errors(
    client: Client, live: LiveServer
) -> None:
    session = client.create_session(seed=5)
    with pytest.raises(NotFound) as unknown:
        client.session("nope", session.token).status()
    assert unknown.value.status == 404 and "unknown session nope" in str(unknown.value)
    with pytest.raises(Forbidden) as wrong:
        client.session(session.id, "not-the-token").status()
    assert wrong.value.status == 403 and wrong.value.error == "forbidden"
    with pytest.raises(Invalid) as invalid:
        client.create_session(frames_per_step=3)
    assert invalid.value.status == 422 and "frames_per_step" in invalid.value.message
    with pytest.raises(Invalid) as schema:
        session.add_guide(Clip({"clip": "a", "bvh": "b"}, "two sources"), frame=100)
    assert "exactly one of" in schema.value.problems[0]["problem"]
    with pytest.raises(ValueError, match="finite"):
        session.add_guide(Clip.bvh(clip_bvh(12, 4)), frame=100, turn=True, heading=float("nan"))
    with pytest.raises(TooLarge):
        session.add_guide(Clip.bvh(clip_bvh(1000, 4)), frame=100)
    assert isinstance(schema.value, ApiError)


def test_the_api_key_is_sent_when_creating_sessions() -> None:
    for live in make_server(api_key="k3y", max_sessions=1):
        with Client(live.url) as anonymous, pytest.raises(Unauthorized):
            anonymous.create_session()
        with Client(live.url, api_key="nope") as wrong, pytest.raises(Forbidden):
            wrong.create_session()
        with Client(live.url, api_key="k3y") as right:
            right.create_session(seed=1).status()
            with pytest.raises(AtCapacity) as full:
                right.create_session()
            assert full.value.retry_after == 5.0


def test_a_server_that_does_not_answer_raises_server_unreachable() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # bound, never listening: connections are refused
        with (
            Client(f"http://127.0.0.1:{port}", timeout_s=2) as client,
            pytest.raises(ServerUnreachable, match="GET"),
        ):
            client.skeleton()


def test_error_bodies_that_are_not_json_still_raise_with_their_text() -> None:
    err = api_error(502, "Bad Gateway\n")
    assert type(err) is ApiError and err.status == 502 and err.message == "Bad Gateway"
    err = api_error(409, json.dumps({"error": "conflict", "message": "m", "earliest_frame": 7}))
    assert (
        isinstance(err, Conflict)
        and err.earliest_frame == 7
        and err.details == {"earliest_frame": 7}
    )
    with pytest.raises(ValueError, match="http"):
        Client("127.0.0.1:8000")


def test_the_async_api_does_the_same(live: LiveServer) -> None:
    async def scenario() -> None:
        async with AsyncClient(live.url) as client:
            assert (await client.skeleton()).num_joints == 7
            session = await client.create_session(seed=9)
            guide = await session.add_guide(Clip.bvh(clip_bvh(12, 4)), frame=30)
            assert guide.frames == range(30, 42)
            with pytest.raises(Conflict) as late:
                await session.add_guide(Clip.bvh(clip_bvh(12, 4)), frame=0)
            assert late.value.earliest_frame in (5, 6)  # 6 once the first frame is made
            await session.delete()
            with pytest.raises(NotFound):
                await session.status()

    asyncio.run(scenario())
