"""tedi-serve's uvicorn options (server/cli.py): uvicorn's WebSocket limit follows the server's
own message limit, so an over-size message is refused before uvicorn buffers it."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from websockets.exceptions import ConnectionClosed

from tedi_server.cli import WS_MAX_SIZE_MARGIN, uvicorn_options
from tedi_server.settings import Settings
from tests.helpers.server import LiveServer, connect, hello, make_server

LIMIT = 2048


@pytest.fixture
def small() -> Iterator[LiveServer]:
    yield from make_server(max_message_bytes=LIMIT)


def test_ws_max_size_is_the_message_limit_plus_a_margin() -> None:
    options = uvicorn_options(Settings(max_message_bytes=100_000), "info", access_log=False)
    assert options["ws_max_size"] == 100_000 + WS_MAX_SIZE_MARGIN
    assert WS_MAX_SIZE_MARGIN <= 4096  # far below uvicorn's own 16 MiB
    assert options["ws"] == "websockets-sansio" and options["ws_per_message_deflate"] is False
    assert uvicorn_options(Settings(), "info", False)["ws_max_size"] == 65536 + WS_MAX_SIZE_MARGIN


def close_of(live: LiveServer, message: str) -> tuple[int, str]:
    s = live.create(seed=1)
    with connect(live.stream_url(s, pace="fast")) as ws:
        hello(ws)
        ws.send(message)
        with pytest.raises(ConnectionClosed) as closed:
            while True:
                ws.recv(timeout=20)
    rcvd = closed.value.rcvd
    assert rcvd is not None
    return rcvd.code, rcvd.reason


def test_an_over_size_message_is_closed_with_1009_by_the_server_or_by_uvicorn(
    small: LiveServer,
) -> None:
    # over the server's limit, within uvicorn's: the stream closes it with its own reason
    assert close_of(small, "x" * (LIMIT + 10)) == (1009, f"message over {LIMIT} bytes")
    # far over it: uvicorn refuses it from the frame header, before reading a megabyte
    code, reason = close_of(small, "x" * (1 << 20))
    assert code == 1009 and reason != f"message over {LIMIT} bytes"
    assert str(LIMIT + WS_MAX_SIZE_MARGIN) in reason
