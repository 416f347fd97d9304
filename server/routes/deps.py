"""What the routes depend on: the server's state, a session by its token, and the keys.

Tokens and keys are compared with `hmac.compare_digest`, in constant time. Every dependency
is `async` although none awaits: FastAPI runs a plain `def` dependency in a worker thread, and
that hop, with the engine and decoder threads holding the GIL, cost the first requests of a
burst of creations 100 ms and more each (docs/reliability.md, "Capacity").
"""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, Header, Query
from starlette.requests import HTTPConnection

from tedi_server.errors import ApiError
from tedi_server.session import Session
from tedi_server.state import ServerState


async def state_of(conn: HTTPConnection) -> ServerState:
    """The state of the server a request (or WebSocket) reached (create_app sets it); async,
    so that FastAPI calls it on the loop rather than in a worker thread."""
    state: ServerState = conn.app.state.tedi
    return state


StateDep = Annotated[ServerState, Depends(state_of)]


async def session_of(
    state: StateDep,
    session_id: str,
    authorization: Annotated[str | None, Header(description="Bearer <session token>")] = None,
    token: Annotated[str | None, Query(description="the session token (browsers)")] = None,
) -> Session:
    """The session named in the path, if the request carries its token."""
    session = state.engine.sessions.get(session_id)
    if session is None:
        raise state.gone(session_id)
    given = token
    if authorization is not None:
        scheme, _, value = authorization.partition(" ")
        if scheme.lower() != "bearer" or not value:
            raise ApiError(401, "the Authorization header must be 'Bearer <token>'")
        given = value
    if given is None:
        raise ApiError(401, "this route needs the session's token (Authorization: Bearer)")
    if not state.token_ok(session, given):
        raise ApiError(403, "wrong token for this session")
    session.touch()
    return session


SessionDep = Annotated[Session, Depends(session_of)]
# What every /sessions/{id} route may answer: no or bad token, unknown id, bad input, moving.
SESSION_ERRORS = (401, 403, 404, 422, 503)


async def check_api_key(
    state: StateDep,
    x_api_key: Annotated[str | None, Header(description="needed when TEDI_API_KEY is set")] = None,
) -> None:
    expected = state.settings.api_key
    if expected is None:
        return
    if x_api_key is None:
        raise ApiError(401, "creating a session needs the X-API-Key header")
    if not hmac.compare_digest(x_api_key.encode(), expected.encode()):
        raise ApiError(403, "wrong API key")


async def check_admin_key(
    state: StateDep,
    x_admin_key: Annotated[str | None, Header(description="TEDI_ADMIN_KEY")] = None,
) -> None:
    expected = state.settings.admin_key
    if expected is None:
        raise ApiError(404, "admin routes are off on this server (TEDI_ADMIN_KEY is unset)")
    if x_admin_key is None:
        raise ApiError(401, "admin routes need the X-Admin-Key header")
    if not hmac.compare_digest(x_admin_key.encode(), expected.encode()):
        raise ApiError(403, "wrong admin key")
