"""The app factory: one server, its middleware and its routes (docs/protocol.md, the API).

`create_app()` puts a model (loaded unless given), one engine thread, the clip library and the
metrics into a `ServerState` (state.py) and wires the routers of routes/ around it; the
lifespan starts the engine, expires idle sessions, runs crash recovery (TEDI_STATE_DIR,
recovery.py) and closes every session at shutdown.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator
from importlib import resources
from pathlib import Path

import torch
from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles
from starlette.middleware.cors import CORSMiddleware

from tedi_core.model.checkpoint import TediModel, load_model
from tedi_core.sampling.footlock import FootLockConfig
from tedi_server import errors, redact
from tedi_server.clips import ClipLibrary
from tedi_server.engine import Engine
from tedi_server.hardware import serving, thread_counts
from tedi_server.limits import BodyLimit
from tedi_server.metrics import Metrics
from tedi_server.recovery import Recovery
from tedi_server.routes import ROUTERS
from tedi_server.settings import Settings
from tedi_server.state import ServerState

__all__ = ["ServerState", "create_app"]
log = logging.getLogger("tedi_server")


def create_app(settings: Settings | None = None, model: TediModel | None = None) -> FastAPI:
    settings = settings or Settings()
    if settings.max_lag_s > settings.history_s:
        raise ValueError("TEDI_MAX_LAG_S must not exceed TEDI_HISTORY_S")
    torch.set_num_threads(thread_counts(settings.threads)[0])  # the network's: Engine below
    state = _state(settings, model or load_model(settings.model, device=settings.device))
    app = FastAPI(
        title="TEDi Stream",
        version="1",
        summary="Endless motion from a rolling diffusion buffer, streamed per session.",
        lifespan=lifespan,
        responses=errors.responses(408, 413),
    )
    app.state.tedi = state
    # crash recovery: sessions kept in TEDI_STATE_DIR, adopted from dead replicas
    app.state.recovery = None if settings.state_dir is None else Recovery(state, settings.state_dir)
    errors.install(app)
    redact.install()  # uvicorn logs WebSocket URLs, which carry browsers' tokens
    app.add_middleware(
        BodyLimit, max_bytes=settings.max_upload_bytes, timeout_s=settings.body_timeout_s
    )
    app.add_middleware(
        CORSMiddleware,
        allow_methods=["GET", "POST", "PUT", "DELETE"],
        allow_headers=["Authorization", "Content-Type", "X-API-Key"],
        **state.origins.cors(),
    )
    for router in ROUTERS:
        app.include_router(router)
    viewer = Path(str(resources.files("tedi_viewer")))
    app.mount("/viewer", StaticFiles(directory=viewer, html=True), name="viewer")
    return app


def _state(settings: Settings, model: TediModel) -> ServerState:
    metrics = Metrics()
    precision, backend = serving(settings)
    engine = Engine(
        model,
        metrics,
        device=settings.device,
        max_batch=settings.max_batch,
        lookahead=settings.lookahead_frames,
        warmup_steps=settings.warmup_steps,
        foot_lock=FootLockConfig() if settings.foot_lock else None,
        precision=precision,
        warm_pool=settings.warm_pool,
        backend=backend,
        threads=thread_counts(settings.threads)[1],
        capacity_budget=settings.capacity_budget,
        control_rate=settings.control_rate,
    )
    return ServerState(settings, model, engine, ClipLibrary(model, settings.clips_dir), metrics)


@contextlib.asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    """Run the engine and the idle-session reaper while the app serves; close every session."""
    state: ServerState = app.state.tedi
    state.engine.start(asyncio.get_running_loop(), calibrate=bool(state.settings.capacity_budget))
    log.info("%s", state.capacity_line())
    reaper = asyncio.create_task(state.expire_idle())
    recovery: Recovery | None = app.state.recovery
    if recovery is not None:
        await recovery.start()  # before the first request: a restarted replica's sessions
    try:
        yield
    finally:
        reaper.cancel()
        if recovery is not None:
            await recovery.stop()  # a last write, the files kept: another replica continues
        for session_id in list(state.engine.sessions):
            state.close(session_id)
        state.engine.stop()
