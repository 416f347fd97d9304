"""The probes (server/routes/health.py): /livez for restarts, /readyz for routing, and /healthz
as it was; each answers the same body, with 200 or 503."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tedi_server.capacity import Capacity
from tests.helpers.server import LiveServer, make_server


@pytest.fixture
def one() -> Iterator[LiveServer]:
    """A server that takes one session at most."""
    yield from make_server(max_sessions=1, warm_pool=0)


def probes(live: LiveServer) -> dict[str, tuple[int, str]]:
    """Each probe's status code and body status."""
    out = {}
    for path in ("/livez", "/readyz", "/healthz"):
        r = live.http.get(path)
        out[path] = (r.status_code, r.json()["status"])
    return out


def test_a_full_replica_is_live_but_not_ready(one: LiveServer) -> None:
    assert probes(one) == {"/livez": (200, "ok"), "/readyz": (200, "ok"), "/healthz": (200, "ok")}
    s = one.create()  # TEDI_MAX_SESSIONS reached
    full = {"/livez": (200, "ok"), "/readyz": (503, "full"), "/healthz": (200, "ok")}
    assert probes(one) == full
    one.http.delete(f"/sessions/{s['id']}", headers=one.auth(s))
    assert probes(one)["/readyz"] == (200, "ok")
    # no session fits the measured capacity at s = 1: 30 steps of 30 ms are over the budget
    engine = one.app.state.tedi.engine
    slow = Capacity(30.0, cores=2)
    rows = [(r, 0.030) for r in (1, 4, 8, 16)]
    slow.fit({1: rows, 2: rows, 4: rows}, [(1, 0.0005), (8, 0.0012)])
    engine.capacity = slow
    assert probes(one) == full
    assert one.http.post("/sessions", json={}).status_code == 429  # what full means


def test_draining_is_live_and_a_dead_engine_is_neither(
    one: LiveServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    state = one.app.state.tedi
    state.draining = True
    draining = {
        "/livez": (200, "draining"),
        "/readyz": (503, "draining"),
        "/healthz": (503, "draining"),
    }
    assert probes(one) == draining
    state.draining = False
    monkeypatch.setattr(state.engine, "alive", lambda: False)
    assert probes(one) == {
        "/livez": (503, "degraded"),
        "/readyz": (503, "degraded"),
        "/healthz": (503, "degraded"),
    }
    r = one.http.get("/readyz").json()
    assert {"sessions", "capacity", "headroom", "backend"} <= set(r)


def test_the_probes_are_in_the_openapi_schema(one: LiveServer) -> None:
    paths = one.http.get("/openapi.json").json()["paths"]
    assert {"/livez", "/readyz", "/healthz"} <= set(paths)
    assert "alias of readiness" in paths["/healthz"]["get"]["description"]
    assert {"200", "503"} <= set(paths["/readyz"]["get"]["responses"])
