"""Loopback servers for the client tests, and a TCP proxy that can drop every connection.

`live` is the server tests' server (tests/server/conftest.py): a tiny untrained model whose
skeleton's top joint is its root. `carrier` runs the same kind of model on a skeleton with a
carrier joint above the root (as the bundled model's joint_Root above Hips), so a recording
must fold the carrier's offset and rotation into the root's BVH translation.
"""

from __future__ import annotations

import contextlib
import socket
import threading
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
import torch

from tedi_core.data.features import FeatureLayout
from tedi_core.data.normalizer import Normalizer
from tedi_core.data.skeleton import Skeleton
from tedi_core.model.checkpoint import TediModel
from tedi_core.model.config import ModelConfig
from tedi_core.model.unet import Unet1D, UnetConfig
from tedi_server.app import create_app
from tedi_server.settings import Settings
from tests.server.conftest import K, LiveServer, make_server, run_server, tiny_model
from tests.synthetic import synthetic_clip, write_corpus

CARRIER_OFFSET = (3.0, 0.0, -7.0)


def carrier_skeleton() -> Skeleton:
    """The synthetic skeleton (tests/synthetic.py) under a carrier joint_Root; root = Hips."""
    base = synthetic_clip(4, 30.0, 0).skeleton
    offsets = np.vstack([CARRIER_OFFSET, [0.8, 90.0, -4.0], base.offsets[1:]])
    parents = (-1, 0, *(p + 1 for p in base.parents[1:]))
    return Skeleton(("joint_Root", *base.names), parents, offsets, (None,) * 8, root=1)


def carrier_model() -> TediModel:
    """tests/server/conftest.py's tiny_model() on carrier_skeleton()."""
    skeleton = carrier_skeleton()
    layout = FeatureLayout(skeleton.num_joints)
    reference = tiny_model().config.unet
    unet = UnetConfig(
        channels=layout.channels,
        num_levels=K,
        width=reference.width,
        multipliers=reference.multipliers,
        res_blocks=reference.res_blocks,
        level_embed_dim=reference.level_embed_dim,
        norm_groups=reference.norm_groups,
    )
    config = ModelConfig(window=K, frames_per_step=(1, 2, 4), unet=unet, target="v")
    torch.manual_seed(0)
    network = Unet1D(unet).eval()
    mean = torch.zeros(layout.channels)
    mean[layout.root_height] = 90.0
    norm = Normalizer(mean, torch.ones(layout.channels))
    return TediModel(config, network, skeleton, layout, norm, 7, {"data_fingerprint": "carrier"})


@pytest.fixture
def live() -> Iterator[LiveServer]:
    yield from make_server()


@pytest.fixture
def carrier() -> Iterator[LiveServer]:
    app = create_app(Settings(history_s=10.0, max_lag_s=5.0), carrier_model())
    for url in run_server(app):
        with httpx.Client(base_url=url, timeout=10) as http:
            yield LiveServer(url, app, http)


@pytest.fixture
def clips_dir(tmp_path: Path) -> Path:
    """clip_00 (20 frames) and clip_01 (30 frames) of the tiny model's skeleton."""
    return write_corpus(tmp_path / "clips", 2, 30.0, base_frames=20)


@pytest.fixture
def with_clips(clips_dir: Path) -> Iterator[LiveServer]:
    yield from make_server(clips_dir=str(clips_dir))


class DropProxy:
    """A TCP proxy on loopback in front of `port`.

    `cut()` drops every open connection at once, as a network failure would (no WebSocket
    close frame); `stop()` also refuses new connections, as a server gone for good would.
    """

    def __init__(self, port: int) -> None:
        self.target = port
        self._listener = socket.create_server(("127.0.0.1", 0))
        self._listener.settimeout(0.05)
        self.port = self._listener.getsockname()[1]
        self._open: list[socket.socket] = []
        self._lock = threading.Lock()
        self._running = True
        self._thread = threading.Thread(target=self._accept, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def _accept(self) -> None:
        while self._running:
            try:
                near, _ = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            near.settimeout(None)
            far = socket.create_connection(("127.0.0.1", self.target))
            with self._lock:
                self._open += [near, far]
            for src, dst in ((near, far), (far, near)):
                threading.Thread(target=_pump, args=(src, dst), daemon=True).start()

    def cut(self) -> None:
        with self._lock:
            dropped, self._open = self._open, []
        for s in dropped:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()

    def stop(self) -> None:
        self._running = False
        self._thread.join(timeout=5)
        self._listener.close()
        self.cut()


def _pump(src: socket.socket, dst: socket.socket) -> None:
    try:
        while data := src.recv(65536):
            dst.sendall(data)
        dst.shutdown(socket.SHUT_WR)
    except OSError:
        pass  # cut, or the other side is gone


@pytest.fixture
def proxy(live: LiveServer) -> Iterator[DropProxy]:
    p = DropProxy(int(live.url.rsplit(":", 1)[1]))
    yield p
    p.stop()
