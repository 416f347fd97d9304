"""Admin routes, for draining a replica into another (drain.py, docs/deploy.md).

    POST /admin/drain     {"to": URL}                  on the replica to empty
    POST /admin/sessions  {"id", "token", "snapshot"}  on the replica that takes a session

Both need `X-Admin-Key: TEDI_ADMIN_KEY`; without the setting they answer 404.
"""

from __future__ import annotations

from fastapi import APIRouter, Depends

from tedi_server import drain, errors
from tedi_server.routes.deps import StateDep, check_admin_key
from tedi_server.schemas import AdoptSession, DrainReport, DrainRequest, SessionCreated

REFUSED = errors.responses(401, 403, 404, 422)  # 404: the admin routes are off

router = APIRouter(prefix="/admin", tags=["admin"], dependencies=[Depends(check_admin_key)])


@router.post("/drain", response_model=DrainReport, responses=REFUSED)
async def drain_route(state: StateDep, body: DrainRequest) -> DrainReport:
    """Stop taking sessions and move every live one to `to` (docs/deploy.md)."""
    return await drain.drain(state, body.to)


@router.post(
    "/sessions",
    status_code=201,
    response_model=SessionCreated,
    responses={**REFUSED, **errors.responses(409, 429, 503)},
)
async def adopt(state: StateDep, body: AdoptSession) -> SessionCreated:
    """Continue a session moved from another replica, under its own id and token."""
    return drain.adopt(state, body)
