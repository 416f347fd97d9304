"""Faults: clients that never read or keep dropping, session churn, and an engine step
that raises. Through all of them the other sessions stream on and nothing needs a restart."""

from __future__ import annotations

import base64
import os
import socket
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
from websockets.exceptions import ConnectionClosed

from tedi_core.sampling.sampler import RollingSampler
from tests.helpers.probes import HealthProbe, Watcher
from tests.helpers.server import LiveServer, connect, frames, hello, make_server


@pytest.fixture
def faulty() -> Iterator[LiveServer]:
    yield from make_server(history_s=4.0, max_lag_s=2.0)


def _silent(live: LiveServer, session: dict[str, Any], pace: str = "fast") -> socket.socket:
    """A WebSocket handshake on a socket that is then never read (a small receive buffer)."""
    host, port = live.url.removeprefix("http://").split(":")
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect((host, int(port)))
    key = base64.b64encode(os.urandom(16)).decode()
    path = f"{session['stream']}?token={session['token']}&pace={pace}"
    head = (
        f"GET {path} HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
        f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
    )
    sock.sendall(head.encode())
    return sock


def _probes(live: LiveServer) -> tuple[Watcher, HealthProbe]:
    watcher = Watcher(live.stream_url(live.create(seed=99)))
    health = HealthProbe(live.url)
    watcher.start()
    health.start()
    return watcher, health


def test_clients_that_never_read_stall_only_their_own_session(faulty: LiveServer) -> None:
    watcher, health = _probes(faulty)
    silent = [_silent(faulty, faulty.create(seed=i)) for i in range(4)]
    time.sleep(3.0)
    watcher.finish()
    health.finish(slowest_s=1.0)
    assert watcher.max_gap_s < 0.5 and len(watcher.seqs) > 60
    for sock in silent:
        sock.close()


def test_a_watcher_that_never_reads_is_closed_when_it_falls_behind_the_leader(
    faulty: LiveServer,
) -> None:
    s = faulty.create(seed=5)
    sock = _silent(faulty, s, pace="realtime")
    with connect(faulty.stream_url(s, pace="fast")) as leader:
        hello(leader)
        got = frames(leader, 150)  # 5 s of stream: past the 2 s lag limit of the silent one
    assert [m["seq"] for m in got] == list(range(got[0]["seq"], got[0]["seq"] + 150))
    deadline = time.monotonic() + 10
    while (
        time.monotonic() < deadline
        and faulty.http.get(f"/sessions/{s['id']}", headers=faulty.auth(s)).json()["clients"]
    ):
        time.sleep(0.1)
    assert faulty.http.get(f"/sessions/{s['id']}", headers=faulty.auth(s)).json()["clients"] == 0
    assert "tedi_slow_clients_closed_total 1.0" in faulty.http.get("/metrics").text
    sock.close()


def test_a_client_that_drops_every_second_resumes_without_a_gap(faulty: LiveServer) -> None:
    s = faulty.create(seed=6)
    seqs: list[int] = []
    for i in range(6):
        query = {} if not seqs else {"resume": seqs[-1]}
        with connect(faulty.stream_url(s, **query)) as ws:
            hello(ws)
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                seqs += [m["seq"] for m in frames(ws, 1)]
            if i % 2:  # the network gone (else a clean close)
                ws.socket.shutdown(socket.SHUT_RDWR)
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))) and len(seqs) > 120


def test_200_sessions_created_and_deleted_leave_nothing_behind(faulty: LiveServer) -> None:
    state = faulty.app.state.tedi
    threads = threading.active_count()
    for i in range(200):
        s = faulty.create(seed=i)
        if i % 20 == 0:  # some with a client, closed by the delete
            with connect(faulty.stream_url(s, pace="fast")) as ws:
                hello(ws)
                frames(ws, 3)
        assert faulty.http.delete(f"/sessions/{s['id']}", headers=faulty.auth(s)).status_code == 204
    assert not state.engine.sessions
    assert faulty.http.get("/healthz").json()["sessions"] == 0
    metrics = faulty.http.get("/metrics").text
    assert "tedi_sessions 0.0" in metrics and "tedi_clients 0.0" in metrics
    assert "tedi_sessions_created_total 200.0" in metrics
    assert threading.active_count() <= threads + 2  # asyncio.to_thread's pool may grow a little


def test_an_engine_step_that_raises_once_costs_no_frame(
    faulty: LiveServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    watcher, health = _probes(faulty)
    time.sleep(0.5)
    real = RollingSampler.step
    raised = threading.Event()

    def flaky(self: RollingSampler, streams: list[Any]) -> Any:
        if not raised.is_set():
            raised.set()
            raise RuntimeError("injected fault")
        return real(self, streams)

    monkeypatch.setattr(RollingSampler, "step", flaky)
    raised.wait(timeout=5)
    time.sleep(1.0)
    assert raised.is_set()
    watcher.finish()  # gap-free, the stream never broke
    health.finish(slowest_s=1.0)
    assert "tedi_engine_errors_total 1.0" in faulty.http.get("/metrics").text


def test_a_session_whose_step_always_fails_is_closed_and_the_others_continue(
    faulty: LiveServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    bad = faulty.create(seed=7)
    watcher, health = _probes(faulty)
    poisoned = faulty.app.state.tedi.engine.sessions[bad["id"]].stream
    real = RollingSampler.step

    def failing(self: RollingSampler, streams: list[Any]) -> Any:
        if any(st is poisoned for st in streams):
            raise RuntimeError("injected fault in one stream")
        return real(self, streams)

    with connect(faulty.stream_url(bad)) as ws:
        hello(ws)  # watching first: the session is closed within a few ticks once it fails
        monkeypatch.setattr(RollingSampler, "step", failing)
        with pytest.raises(ConnectionClosed) as closed:
            while True:
                ws.recv(timeout=5)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 1011
    time.sleep(1.0)
    watcher.finish()
    health.finish(slowest_s=1.0)
