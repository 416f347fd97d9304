"""Isolation: one session's token opens no other session, the API key guards creation,
tokens are compared in constant time and never logged, and browser origins are allow-listed."""

from __future__ import annotations

import hmac
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus

from tedi_server.origins import OriginPolicy
from tedi_server.process import ServerProcess
from tests.helpers.checkpoints import save_model
from tests.helpers.models import tiny_model
from tests.helpers.server import LiveServer, connect, error, frames, hello, make_server
from tests.helpers.synthetic import clip_bvh

KEY = "the-api-key"


@pytest.fixture
def keyed() -> Iterator[LiveServer]:
    for live in make_server(api_key=KEY):
        live.http.headers["X-API-Key"] = KEY
        yield live


def _routes(b: dict[str, Any]) -> list[tuple[str, str, dict[str, Any] | None]]:
    """Every REST route of session b, with a body where it takes one."""
    sid = b["id"]
    return [
        ("GET", f"/sessions/{sid}", None),
        ("GET", f"/sessions/{sid}/snapshot", None),
        ("GET", f"/sessions/{sid}/guides", None),
        ("POST", f"/sessions/{sid}/guides", {"frame": 60, "bvh": clip_bvh()}),
        ("DELETE", f"/sessions/{sid}/guides/1", None),
        ("POST", f"/sessions/{sid}/trajectory", {"start": 60, "xz": [[0.0, 0.0]]}),
        ("PUT", f"/sessions/{sid}/primer", {"bvh": clip_bvh(20)}),
        ("PUT", f"/sessions/{sid}/labels", {"guidance": 2.0}),
        ("DELETE", f"/sessions/{sid}", None),
    ]


def test_a_token_of_one_session_neither_reads_nor_changes_another(keyed: LiveServer) -> None:
    a, b = keyed.create(seed=1), keyed.create(seed=2)
    g = keyed.http.post(
        f"/sessions/{b['id']}/guides", headers=keyed.auth(b), json={"frame": 90, "bvh": clip_bvh()}
    )
    assert g.status_code == 201
    before = keyed.http.get(f"/sessions/{b['id']}", headers=keyed.auth(b)).json()
    for method, path, body in _routes(b):
        header = keyed.http.request(method, path, headers=keyed.auth(a), json=body)
        query = keyed.http.request(method, path, params={"token": a["token"]}, json=body)
        for r in (header, query):
            assert error(r, 403)["message"] == "wrong token for this session", (method, path)
    after = keyed.http.get(f"/sessions/{b['id']}", headers=keyed.auth(b)).json()
    assert after["guides"] == before["guides"] and after["trajectory"] is None
    assert after["primer"] is None
    with connect(keyed.stream_url(b, token=a["token"])) as ws, pytest.raises(ConnectionClosed) as e:
        ws.recv(timeout=5)
    assert e.value.rcvd is not None and e.value.rcvd.code == 4403


def test_creating_a_session_needs_the_api_key_and_nothing_else_does(keyed: LiveServer) -> None:
    plain = httpx.Client(base_url=keyed.url, timeout=10)
    assert error(plain.post("/sessions", json={}), 401)["error"] == "unauthorized"
    wrong = plain.post("/sessions", json={}, headers={"X-API-Key": "not-it"})
    assert error(wrong, 403)["message"] == "wrong API key"
    made = plain.post("/sessions", json={}, headers={"X-API-Key": KEY})
    assert made.status_code == 201
    session = made.json()
    auth = {"Authorization": f"Bearer {session['token']}"}
    assert plain.get(f"/sessions/{session['id']}", headers=auth).status_code == 200
    assert plain.get("/skeleton").status_code == 200 and plain.get("/healthz").status_code == 200
    plain.close()


def test_tokens_and_keys_are_compared_in_constant_time(
    keyed: LiveServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[tuple[bytes, bytes]] = []
    real = hmac.compare_digest

    def spy(given: bytes, expected: bytes) -> bool:
        seen.append((given, expected))
        return real(given, expected)

    monkeypatch.setattr(hmac, "compare_digest", spy)  # the module every check calls
    s = keyed.create(seed=3)
    keyed.http.get(f"/sessions/{s['id']}", headers=keyed.auth(s))
    with connect(keyed.stream_url(s, pace="fast")) as ws:
        hello(ws)
        frames(ws, 1)
    token = s["token"].encode()
    assert (KEY.encode(), KEY.encode()) in seen  # the API key, at creation
    assert sum(pair == (token, token) for pair in seen) == 2  # REST, then the WebSocket


def test_tokens_never_reach_the_log(tmp_path: Path) -> None:
    args = ("--log-level", "info", "--access-log")  # the most the server ever logs
    checkpoint = save_model(tiny_model(), tmp_path / "tiny.pt")
    with ServerProcess(checkpoint, args=args) as server:
        with httpx.Client(base_url=server.url, timeout=10) as http:
            s = http.post("/sessions", json={}).json()
            http.get(f"/sessions/{s['id']}", params={"token": s["token"]})
            url = f"ws{server.url[4:]}{s['stream']}?token={s['token']}&pace=fast"
            with connect(url) as ws:
                hello(ws)
                frames(ws, 2)
            wrong = url.replace(s["token"], s["token"][::-1])
            with connect(wrong) as ws, pytest.raises(ConnectionClosed):
                ws.recv(timeout=5)
        log = server.log()
    assert "WebSocket" in log and "token=***" in log, log[-1000:]
    assert s["token"] not in log and s["token"][::-1] not in log


def test_origins_are_closed_by_default_except_localhost_and_the_server_itself() -> None:
    default = OriginPolicy.parse("localhost")
    assert default.allows(None, "h:1")  # not a browser
    assert default.allows("http://localhost:5173", "h:1")
    assert default.allows("http://127.0.0.1:8000", "h:1") and default.allows("http://[::1]", None)
    assert default.allows("http://10.0.0.5:8000", "10.0.0.5:8000")  # same origin: the viewer
    assert not default.allows("http://evil.example", "h:1")
    assert not default.allows("http://localhost.evil.example", "h:1")
    listed = OriginPolicy.parse("https://game.example, http://tool.example:8080")
    assert listed.allows("https://game.example/", None) and not listed.allows(
        "http://localhost:3000", None
    )
    assert OriginPolicy.parse("*").allows("http://anything.example", None)


def test_cors_and_websocket_origin_follow_the_allow_list(live: LiveServer) -> None:
    preflight = {"Access-Control-Request-Method": "POST"}
    ok = live.http.options("/sessions", headers={"Origin": "http://localhost:5173", **preflight})
    assert ok.headers["access-control-allow-origin"] == "http://localhost:5173"
    bad = live.http.options("/sessions", headers={"Origin": "http://evil.example", **preflight})
    assert "access-control-allow-origin" not in bad.headers
    s = live.create(seed=4)
    with pytest.raises(InvalidStatus) as refused:
        connect(live.stream_url(s), origin="http://evil.example")
    assert refused.value.response.status_code == 403
    host = live.url.removeprefix("http://")
    for origin in (f"http://{host}", "http://localhost:3000"):
        with connect(live.stream_url(s, pace="fast"), origin=origin) as ws:
            hello(ws)


def test_a_listed_origin_is_allowed_and_localhost_then_is_not() -> None:
    for live in make_server(origins="https://game.example"):
        s = live.create(seed=5)
        with connect(live.stream_url(s, pace="fast"), origin="https://game.example") as ws:
            hello(ws)
        with pytest.raises(InvalidStatus):
            connect(live.stream_url(s), origin="http://localhost:3000")
        preflight = {"Origin": "https://game.example", "Access-Control-Request-Method": "PUT"}
        r = live.http.options("/sessions", headers=preflight)
        assert r.headers["access-control-allow-origin"] == "https://game.example"
