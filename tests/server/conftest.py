"""The server tests' server: a real uvicorn server on loopback running a tiny untrained model
(tests/helpers/server.py)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.helpers.server import LiveServer, make_server


@pytest.fixture
def live() -> Iterator[LiveServer]:
    yield from make_server()
