"""The server itself: a health probe for load balancers and metrics for Prometheus.

    GET /healthz    200 while the engine runs; 503 once it died or while the replica drains
    GET /metrics    Prometheus text (metrics.py)

Neither needs a token or key.
"""

from __future__ import annotations

from fastapi import APIRouter, Response
from fastapi.responses import PlainTextResponse

from tedi_server.routes.deps import StateDep
from tedi_server.schemas import Health

router = APIRouter(tags=["server"])


@router.get(
    "/healthz",
    response_model=Health,
    responses={503: {"model": Health, "description": "the engine died, or draining"}},
)
async def healthz(state: StateDep, response: Response) -> Health:
    health = state.health()
    if health.status != "ok":
        response.status_code = 503
    return health


@router.get("/metrics", response_class=PlainTextResponse)
async def metrics(state: StateDep) -> PlainTextResponse:
    """Prometheus text: sessions, frames, step latency, batch size, lookahead and lag."""
    return PlainTextResponse(
        state.metrics.render(state.refresh_metrics), media_type="text/plain; version=0.0.4"
    )
