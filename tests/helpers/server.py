"""A real uvicorn server on loopback running a tiny model, and reading its WebSocket stream."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import httpx
import uvicorn
from fastapi import FastAPI
from websockets.exceptions import ConnectionClosed
from websockets.sync import client
from websockets.sync.client import ClientConnection

from tedi_core.model.checkpoint import TediModel
from tedi_server.app import create_app
from tedi_server.cli import uvicorn_options
from tedi_server.frames import decode_message
from tedi_server.settings import Settings
from tests.helpers.models import tiny_model


@dataclass
class LiveServer:
    url: str
    app: FastAPI
    http: httpx.Client

    @property
    def ws_url(self) -> str:
        return "ws" + self.url[4:]

    def create(self, **body: Any) -> dict[str, Any]:
        r = self.http.post("/sessions", json=body)
        assert r.status_code == 201, r.text
        return dict(r.json())

    def auth(self, session: dict[str, Any]) -> dict[str, str]:
        return {"Authorization": f"Bearer {session['token']}"}

    def stream_url(self, session: dict[str, Any], **query: Any) -> str:
        params = "&".join(f"{k}={v}" for k, v in {"token": session["token"], **query}.items())
        return f"{self.ws_url}{session['stream']}?{params}"


def run_server(app: FastAPI) -> Iterator[str]:
    """Serve `app` with tedi-serve's own uvicorn options (its WebSocket message limit
    included), on loopback at a free port."""
    options = uvicorn_options(app.state.tedi.settings, "warning", access_log=False)
    config = uvicorn.Config(app, **{**options, "host": "127.0.0.1", "port": 0})
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.01)
    port = server.servers[0].sockets[0].getsockname()[1]
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=10)


def make_server(model: TediModel | None = None, **settings: Any) -> Iterator[LiveServer]:
    """A server of `model` (tiny_model() by default) with 10 s of history and 5 s of lag
    allowed, unless `settings` say otherwise; a generator, for fixtures to `yield from`."""
    settings = {"history_s": 10.0, "max_lag_s": 5.0, **settings}
    app = create_app(Settings(**settings), model or tiny_model())
    for url in run_server(app):
        with httpx.Client(base_url=url, timeout=10) as http:
            yield LiveServer(url, app, http)


def connect(url: str, **kwargs: Any) -> Closing:
    """websockets' sync connect (refused at once, as it is), closed on exit while reading on.

    The client stops reading the socket while its queue of unread messages is full, so a
    plain close with frames still arriving waits for the server's close frame behind them until
    close_timeout (10 s); reading and dropping them meanwhile lets the close through at once
    (as tedi_client's stream does). A test that must not read (a slow reader) still does not:
    this only happens on exit."""
    opening = client.connect(url, **kwargs)
    return Closing(opening, opening.__enter__())


class Closing:
    def __init__(self, opening: Any, ws: ClientConnection) -> None:
        self.opening, self.ws = opening, ws

    def __enter__(self) -> ClientConnection:
        return self.ws

    def __exit__(self, *exc: object) -> None:
        closer = threading.Thread(target=self.ws.close)
        closer.start()
        with contextlib.suppress(ConnectionClosed, TimeoutError):
            while closer.is_alive():
                self.ws.recv(timeout=0.1)
        closer.join()
        self.opening.__exit__(None, None, None)


def frames(ws: ClientConnection, n: int) -> list[dict[str, Any]]:
    """The next `n` frame messages of a stream, other messages skipped."""
    out = []
    while len(out) < n:
        msg = decode_message(ws.recv(timeout=20))
        if msg["type"] == "frame":
            out.append(msg)
    return out


def hello(ws: ClientConnection) -> dict[str, Any]:
    """A stream's first message, which must be its hello."""
    msg = decode_message(ws.recv(timeout=20))
    assert msg["type"] == "hello"
    return msg


def error(r: object, status: int) -> dict[str, object]:
    """The body of an error response, checked to have `status` and the error contract."""
    assert getattr(r, "status_code") == status, getattr(r, "text")  # noqa: B009
    body = getattr(r, "json")()  # noqa: B009
    assert isinstance(body["error"], str) and isinstance(body["message"], str)
    return dict(body)
