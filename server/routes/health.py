"""The server itself: probes for orchestrators and load balancers, and metrics for Prometheus.

    GET /livez      liveness: 200 while the process and its engine thread run (draining too);
                    503 once the engine thread died (restart the replica)
    GET /readyz     readiness: 200 while the replica takes sessions; 503 while it drains, when
                    the engine died, or when full (no room for one more session)
    GET /healthz    the older probe, kept for existing deployments: 503 when the engine died
                    or while draining, 200 otherwise (readiness without the capacity check)
    GET /metrics    Prometheus text (metrics.py)

Two probes because a restart and a detour are different cures: a draining or full replica is
healthy (restarting it would drop its sessions) but should get no new ones. "Full" means a
session created with the defaults (one network row at the smallest frames per step, the
costliest) would get 429 now: TEDI_MAX_SESSIONS live, or no capacity left for it (capacity.py).
None of them needs a token or key.
"""

from __future__ import annotations

from fastapi import APIRouter, Response
from fastapi.responses import PlainTextResponse

from tedi_server.routes.deps import StateDep
from tedi_server.schemas import Health
from tedi_server.state import ServerState

router = APIRouter(tags=["server"])


@router.get(
    "/livez",
    response_model=Health,
    responses={503: {"model": Health, "description": "the engine thread died (degraded)"}},
)
async def livez(state: StateDep, response: Response) -> Health:
    """Liveness: 200 while the engine thread runs, also while draining or full."""
    health = state.health()
    if not state.engine.alive():  # dead while draining too: health() says draining then
        health = health.model_copy(update={"status": "degraded"})
        response.status_code = 503
    return health


@router.get(
    "/readyz",
    response_model=Health,
    responses={503: {"model": Health, "description": "draining, full, or the engine died"}},
)
async def readyz(state: StateDep, response: Response) -> Health:
    """Readiness: 200 while a new session with the defaults would be admitted."""
    health = state.health()
    if health.status == "ok" and not has_room(state):
        health = health.model_copy(update={"status": "full"})
    if health.status != "ok":
        response.status_code = 503
    return health


@router.get(
    "/healthz",
    response_model=Health,
    responses={503: {"model": Health, "description": "the engine died, or draining"}},
    description="The older probe, kept as an alias of readiness as it behaved before /readyz: "
    "503 when the engine died or while draining, but 200 when full. Prefer /livez for "
    "restarts and /readyz for routing.",
)
async def healthz(state: StateDep, response: Response) -> Health:
    health = state.health()
    if health.status != "ok":
        response.status_code = 503
    return health


def has_room(state: ServerState) -> bool:
    """Whether one more session of one network row at the smallest frames per step fits
    (TEDI_MAX_SESSIONS, then the measured capacity where TEDI_CAPACITY_BUDGET is set)."""
    engine = state.engine
    if len(engine.sessions) >= state.settings.max_sessions:
        return False
    if not state.settings.capacity_budget:
        return True
    return engine.fits(min(engine.samplers), 1)


@router.get("/metrics", response_class=PlainTextResponse)
async def metrics(state: StateDep) -> PlainTextResponse:
    """Prometheus text: sessions, frames, step latency, batch size, lookahead and lag."""
    return PlainTextResponse(
        state.metrics.render(state.refresh_metrics), media_type="text/plain; version=0.0.4"
    )
