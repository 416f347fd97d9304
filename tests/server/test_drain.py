"""Replica tags, the admin routes and drain-and-move, on two real servers in this process.

The same flow through nginx and two tedi-serve processes is tests/server/test_nginx.py.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection

from tedi_server.frames import decode_message
from tests.helpers.server import LiveServer, connect, frames, make_server

KEY = "k" * 24


def until_closed(ws: ClientConnection) -> tuple[list[dict[str, Any]], int, str]:
    """Every frame left on the connection, then its close code and reason."""
    out = []
    try:
        while True:
            msg = decode_message(ws.recv(timeout=20))
            if msg["type"] == "frame":
                out.append(msg)
    except ConnectionClosed as closed:
        assert closed.rcvd is not None
        return out, closed.rcvd.code, closed.rcvd.reason


@pytest.fixture
def pair() -> Iterator[tuple[LiveServer, LiveServer]]:
    a = make_server(replica="a", admin_key=KEY)
    b = make_server(replica="b", admin_key=KEY)
    yield next(a), next(b)
    for server in (a, b):
        server.close()


def drain(server: LiveServer, to: str, key: str = KEY) -> dict[str, Any]:
    r = server.http.post("/admin/drain", json={"to": to}, headers={"X-Admin-Key": key})
    assert r.status_code == 200, r.text
    return dict(r.json())


def test_a_replica_tags_its_ids_and_refuses_unknown_handshakes_with_404(
    pair: tuple[LiveServer, LiveServer],
) -> None:
    a, _ = pair
    s = a.create(seed=1)
    assert s["id"].startswith("a-") and s["stream"] == f"/sessions/{s['id']}/stream"
    with pytest.raises(InvalidStatus) as err:
        connect(f"{a.ws_url}/sessions/a-00000000deadbeef/stream?token=x", open_timeout=10)
    assert err.value.response.status_code == 404


def test_admin_routes_need_the_key_and_are_off_without_it(
    pair: tuple[LiveServer, LiveServer], live: LiveServer
) -> None:
    a, _ = pair
    body = {"to": "http://127.0.0.1:9"}
    assert a.http.post("/admin/drain", json=body).status_code == 401
    wrong = a.http.post("/admin/drain", json=body, headers={"X-Admin-Key": "nope"})
    assert wrong.status_code == 403
    off = live.http.post("/admin/drain", json=body, headers={"X-Admin-Key": KEY})
    assert off.status_code == 404 and "TEDI_ADMIN_KEY" in off.json()["message"]


def test_drain_moves_sessions_keeping_id_token_and_history(
    pair: tuple[LiveServer, LiveServer],
) -> None:
    a, b = pair
    s = a.create(seed=5)
    with connect(a.stream_url(s, pace="fast")) as ws:
        seen = frames(ws, 40)
        report = drain(a, b.url)
        rest, code, reason = until_closed(ws)
    assert report == {"to": b.url, "moved": [s["id"]], "failed": []}
    seen += rest
    last = seen[-1]["seq"]
    assert [m["seq"] for m in seen] == list(range(last + 1))
    assert code == 1012 and reason.endswith(f"resume={last}")
    # The session now lives on b under its id and token; a no longer has it.
    assert a.http.get(f"/sessions/{s['id']}", headers=a.auth(s)).status_code == 404
    status = b.http.get(f"/sessions/{s['id']}", headers=b.auth(s))
    assert status.status_code == 200 and status.json()["next_seq"] == last + 1
    with connect(b.stream_url(s, pace="fast", resume=last)) as ws:
        assert decode_message(ws.recv(timeout=20))["next_seq"] == last + 1
        after = frames(ws, 30)
    assert [m["seq"] for m in after] == list(range(last + 1, last + 31))
    # The history came along: frames a sent before the move are resent exactly by b.
    with connect(b.stream_url(s, pace="fast", resume=9)) as ws:
        again = frames(ws, 10)
    assert again == seen[10:20]
    assert "tedi_sessions_moved_total 1.0" in a.http.get("/metrics").text
    assert "process_resident_memory_bytes" in a.http.get("/metrics").text
    # A drained replica takes no new sessions and says so on /healthz.
    assert a.http.post("/sessions", json={}).status_code == 503
    health = a.http.get("/healthz")
    assert health.status_code == 503 and health.json()["status"] == "draining"


def test_a_session_the_target_refuses_stays_and_goes_on(
    pair: tuple[LiveServer, LiveServer],
) -> None:
    a, b = pair
    s = a.create(seed=2)
    r = b.http.post(
        "/admin/sessions",
        json={"id": s["id"], "token": s["token"], "snapshot": {"format": "nope"}},
        headers={"X-Admin-Key": KEY},
    )
    assert r.status_code == 422
    report = drain(a, "http://127.0.0.1:9")  # nothing listens there
    assert report["moved"] == [] and [f["id"] for f in report["failed"]] == [s["id"]]
    with connect(a.stream_url(s, pace="fast")) as ws:
        assert [m["seq"] for m in frames(ws, 20)] == list(range(20))
    assert a.http.get(f"/sessions/{s['id']}", headers=a.auth(s)).status_code == 200


def test_a_session_being_moved_answers_503_and_closes_new_streams_with_1012(
    pair: tuple[LiveServer, LiveServer],
) -> None:
    a, _ = pair
    s = a.create(seed=3)
    state = a.app.state.tedi
    session = state.engine.sessions.pop(s["id"])  # what a drain does before the snapshot
    state.moving.add(s["id"])
    r = a.http.get(f"/sessions/{s['id']}", headers=a.auth(s))
    assert r.status_code == 503 and r.headers["retry-after"] and "moving" in r.json()["message"]
    with connect(a.stream_url(s)) as ws:
        _, code, reason = until_closed(ws)
    assert code == 1012 and "moving" in reason
    state.moving.discard(s["id"])
    state.engine.add(session)  # and a failed move puts it back
    assert a.http.get(f"/sessions/{s['id']}", headers=a.auth(s)).status_code == 200
