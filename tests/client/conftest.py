"""Loopback servers for the client tests, and a TCP proxy that can drop every connection.

`live` is the server tests' server (tests/helpers/server.py): a tiny untrained model whose
skeleton's top joint is its root. `carrier` runs the same kind of model on a skeleton with a
carrier joint above the root (as the bundled model's joint_Root above Hips), so a recording
must fold the carrier's offset and rotation into the root's BVH translation.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.helpers.models import carrier_model
from tests.helpers.proxy import DropProxy
from tests.helpers.server import LiveServer, make_server
from tests.helpers.synthetic import write_corpus


@pytest.fixture
def live() -> Iterator[LiveServer]:
    yield from make_server()


@pytest.fixture
def carrier() -> Iterator[LiveServer]:
    yield from make_server(carrier_model())


@pytest.fixture
def clips_dir(tmp_path: Path) -> Path:
    """clip_00 (20 frames) and clip_01 (30 frames) of the tiny model's skeleton."""
    return write_corpus(tmp_path / "clips", 2, 30.0, base_frames=20)


@pytest.fixture
def with_clips(clips_dir: Path) -> Iterator[LiveServer]:
    yield from make_server(clips_dir=str(clips_dir))


@pytest.fixture
def proxy(live: LiveServer) -> Iterator[DropProxy]:
    p = DropProxy(int(live.url.rsplit(":", 1)[1]))
    yield p
    p.stop()
