"""A real uvicorn server on loopback, running a tiny untrained model, for the server tests."""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import httpx
import pytest
import torch
import uvicorn
from fastapi import FastAPI

from tedi_core.data.features import FeatureLayout
from tedi_core.data.labels import Vocabulary
from tedi_core.data.normalizer import Normalizer
from tedi_core.data.skeleton import Skeleton
from tedi_core.model.advice import SamplingAdvice
from tedi_core.model.checkpoint import TediModel
from tedi_core.model.config import ModelConfig
from tedi_core.model.unet import Unet1D, UnetConfig
from tedi_server.app import create_app
from tedi_server.settings import Settings
from tests.synthetic import conditioned, synthetic_clip

K = 16


def tiny_model(window: int = K, skeleton: Skeleton | None = None, smoothing: int = 0) -> TediModel:
    """An untrained model of the synthetic skeleton (or `skeleton`); contacts centred on 0.5;
    `smoothing` is the sampling advice its metadata carries (RollingSampler)."""
    skel = skeleton or synthetic_clip(4, 30.0, 0).skeleton
    layout = FeatureLayout(skel.num_joints)
    unet = UnetConfig(
        channels=layout.channels,
        num_levels=window,
        width=16,
        multipliers=(1, 2),
        res_blocks=1,
        level_embed_dim=32,
        norm_groups=4,
    )
    config = ModelConfig(window=window, frames_per_step=(1, 2, 4), unet=unet, target="v")
    torch.manual_seed(0)
    network = Unet1D(unet).eval()
    mean = torch.zeros(layout.channels)
    mean[layout.root_height] = 90.0
    mean[layout.contacts] = 0.5
    norm = Normalizer(mean, torch.ones(layout.channels))
    metadata: dict[str, Any] = {"data_fingerprint": "tiny"}
    advice = SamplingAdvice(smoothing=smoothing)
    return TediModel(config, network, skel, layout, norm, 7, metadata, advice)


VOCAB = Vocabulary(("run", "walk", "wave"), ("happy", "tired"))


def tiny_conditioned_model(guidance: float | None = None, smoothing: int = 0) -> TediModel:
    """tiny_model() conditioned on VOCAB, its label tables random (as if trained: a label
    changes the frames); `guidance` the default scale its metadata advises."""
    base = conditioned(tiny_model(smoothing=smoothing), VOCAB)
    metadata = {**base.metadata, "data_fingerprint": "tiny-conditioned"}
    advice = base.advice
    if guidance is not None:
        advice = dataclasses.replace(advice, guidance=guidance)
    return dataclasses.replace(base, metadata=metadata, advice=advice)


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
    config = uvicorn.Config(
        app, host="127.0.0.1", port=0, log_level="warning", ws="websockets-sansio"
    )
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
    settings = {"history_s": 10.0, "max_lag_s": 5.0, **settings}
    app = create_app(Settings(**settings), model or tiny_model())
    for url in run_server(app):
        with httpx.Client(base_url=url, timeout=10) as http:
            yield LiveServer(url, app, http)


@pytest.fixture
def live() -> Iterator[LiveServer]:
    yield from make_server()
