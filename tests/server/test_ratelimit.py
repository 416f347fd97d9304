"""Rate limits (server/ratelimit.py): REST calls per session token get 429 with Retry-After
beyond their bucket; live commands beyond TEDI_CONTROL_RATE are coalesced, the newest wins."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from tedi_server.ratelimit import CommandSlot, TokenBucket
from tedi_server.schemas import ControlInput
from tests.helpers.server import LiveServer, connect, error, frames, hello, make_server


def metric(live: LiveServer, name: str) -> float:
    for line in live.http.get("/metrics").text.splitlines():
        if line.startswith(name + " "):
            return float(line.split()[-1])
    raise AssertionError(f"no metric {name}")


def test_a_bucket_gives_its_burst_then_its_rate() -> None:
    bucket = TokenBucket(rate=10.0, burst=3)
    assert [bucket.take(0.0) for _ in range(3)] == [0.0, 0.0, 0.0]
    assert bucket.take(0.0) == pytest.approx(0.1)  # nothing spent by a refusal
    assert bucket.take(0.05) == pytest.approx(0.05)
    assert bucket.take(0.1) == 0.0 and bucket.take(0.1) > 0
    assert [bucket.take(10.0) for _ in range(4)][-1] > 0  # refilled to the burst, no more


def test_a_slot_keeps_the_newest_command_and_paces_them() -> None:
    slot, rate = CommandSlot(), 10.0  # one every 0.1 s
    a, b, c = (ControlInput(velocity=(float(i), 0.0)) for i in range(3))
    assert slot.offer(a) == (False, True) and slot.offer(b) == (True, False)
    assert slot.take_due(0.0, rate) is b and slot.dropped == 1
    slot.offer(c)
    assert slot.take_due(0.05, rate) is None and slot.due_in(0.05, rate) == pytest.approx(0.05)
    assert slot.take_due(0.1, rate) is c and slot.take_due(0.5, rate) is None


def test_a_rest_command_waits_for_its_slot_unless_a_newer_one_replaces_it() -> None:
    slot, rate = CommandSlot(), 10.0
    a, b, ws = (ControlInput(velocity=(float(i), 0.0)) for i in range(3))
    assert slot.submit(a, 0.0, rate) == (0.0, False) and slot.claim(a, 0.0, rate) == "apply"
    assert slot.submit(b, 0.02, rate) == (pytest.approx(0.08), False)
    assert slot.claim(b, 0.05, rate) == "wait"
    assert slot.take_due(0.2, rate) is None  # the engine leaves a REST command to its route
    assert slot.claim(b, 0.1, rate) == "apply"
    slot.submit(a, 0.12, rate)
    assert slot.offer(ws) == (True, True)  # it replaced a REST one: no engine wake waits
    assert slot.claim(a, 0.2, rate) == "superseded" and slot.take_due(0.2, rate) is ws


@pytest.fixture
def limited() -> Iterator[LiveServer]:
    yield from make_server(rest_rate=5.0, rest_burst=3, warm_pool=0)


def test_rest_calls_beyond_the_bucket_get_429_with_retry_after(limited: LiveServer) -> None:
    s, other = limited.create(seed=1), limited.create(seed=2)
    path = f"/sessions/{s['id']}"
    for _ in range(5):  # a stranger's wrong token does not spend the session's calls
        assert limited.http.get(path, headers={"Authorization": "Bearer nope"}).status_code == 403
    for _ in range(3):
        assert limited.http.get(path, headers=limited.auth(s)).status_code == 200
    r = limited.http.get(path, headers=limited.auth(s))
    body = error(r, 429)
    assert body["error"] == "rate_limited" and "TEDI_REST_RATE" in str(body["message"])
    assert r.headers["Retry-After"] == "1"  # whole seconds, at least 1
    wait = float(str(body["retry_after_s"]))
    assert 0 < wait <= 0.2
    # another session's token has its own bucket, and the refused one's stream goes on
    assert limited.http.get(f"/sessions/{other['id']}", headers=limited.auth(other)).is_success
    with connect(limited.stream_url(s, pace="fast")) as ws:
        hello(ws)
        assert [m["seq"] for m in frames(ws, 5)] == [0, 1, 2, 3, 4]
    time.sleep(wait + 0.01)
    assert limited.http.get(path, headers=limited.auth(s)).status_code == 200
    assert metric(limited, "tedi_rest_rate_limited_total") == 1.0
    assert limited.http.post("/sessions", json={}).status_code == 201  # no token: not limited


@pytest.fixture
def paced() -> Iterator[LiveServer]:
    yield from make_server(control_rate=4.0, warm_pool=0)


def control(
    live: LiveServer, s: dict[str, Any], vx: float, http: httpx.Client | None = None
) -> Any:
    http = http or live.http
    return http.put(
        f"/sessions/{s['id']}/control", headers=live.auth(s), json={"velocity": [vx, 0.0]}
    )


def test_a_websocket_flood_is_coalesced_and_the_newest_wins(paced: LiveServer) -> None:
    size = paced.http.get("/control").json()["size"]
    s = paced.create(seed=3)
    sent = 60
    with connect(paced.stream_url(s, pace="fast")) as ws:
        hello(ws)
        frames(ws, 3)
        start = time.monotonic()
        for i in range(sent):  # far more than 4 a second
            command = {"type": "control", "velocity": [size * (i + 1) / sent, 0.0]}
            ws.send(json.dumps(command))
        deadline = time.monotonic() + 10
        while (
            metric(paced, "tedi_controls_applied_total")
            + metric(paced, "tedi_controls_dropped_total")
            < sent
        ):
            assert time.monotonic() < deadline, "the newest command was never applied"
            frames(ws, 1)
        elapsed = time.monotonic() - start
    applied = metric(paced, "tedi_controls_applied_total")
    assert 1 <= applied <= 2 + 4 * elapsed  # at most one per 0.25 s, and the last one
    assert metric(paced, "tedi_control_messages_total") == sent
    state = paced.http.get(f"/sessions/{s['id']}", headers=paced.auth(s)).json()
    assert state["control"]["velocity"] == [pytest.approx(size), 0.0]  # the newest won


def test_rest_commands_wait_for_their_slot_and_a_newer_one_supersedes(paced: LiveServer) -> None:
    s = paced.create(seed=4)
    assert control(paced, s, 1.0).status_code == 200
    start = time.monotonic()
    r = control(paced, s, 2.0)  # at once: it waits out the 0.25 s between two commands
    assert r.status_code == 200 and r.json()["velocity"] == [2.0, 0.0]
    assert time.monotonic() - start >= 0.24
    answers: dict[float, Any] = {}

    def send(vx: float) -> None:
        with httpx.Client(base_url=paced.url, timeout=10) as http:
            answers[vx] = control(paced, s, vx, http)

    first = threading.Thread(target=send, args=(3.0,))
    first.start()
    slot = paced.app.state.tedi.engine.sessions[s["id"]].commands
    while not slot.pending():  # 3.0 waits for its slot; 4.0 arrives meanwhile and replaces it
        time.sleep(0.005)
    send(4.0)
    first.join()
    assert answers[3.0].status_code == 202
    assert answers[3.0].json() == {"superseded": True, "velocity": [3.0, 0.0], "facing": None}
    assert answers[4.0].status_code == 200 and answers[4.0].json()["velocity"] == [4.0, 0.0]
    assert metric(paced, "tedi_controls_dropped_total") == 1.0
    assert metric(paced, "tedi_controls_applied_total") == 3.0
