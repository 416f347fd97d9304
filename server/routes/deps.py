"""What the routes depend on: the server's state, a session by its token, and the keys.

Tokens and keys are compared with `hmac.compare_digest`, in constant time (the keys are
`SecretStr` settings, read with `get_secret_value()` only here). Each authenticated call is
charged to its session's REST token bucket (ratelimit.py). Every dependency
is `async` although none awaits: FastAPI runs a plain `def` dependency in a worker thread, and
that hop waits for the GIL the engine and decoder threads hold, so in a burst of creations
every request queues behind it (the measured cost: docs/reliability.md, "Capacity").

The credentials are FastAPI security schemes, so that the OpenAPI schema declares them and
Swagger's /docs offers "Authorize": the session token as HTTP bearer or the `token` query
(browsers), and the `X-API-Key` and `X-Admin-Key` headers. The checks stay this module's:
FastAPI's own schemes take an empty value for none and drop an `Authorization` header that is
not `Bearer <token>`, where this API answers 403 (a wrong, empty credential) and 401 with its
own message (docs/protocol.md, "Authentication").
"""

from __future__ import annotations

import hmac
import time
from typing import Annotated

from fastapi import Depends, Security
from fastapi.security import APIKeyHeader, APIKeyQuery, HTTPAuthorizationCredentials, HTTPBearer
from starlette.requests import HTTPConnection

from tedi_server.errors import ApiError
from tedi_server.ratelimit import TokenBucket, charge
from tedi_server.session import Session
from tedi_server.state import ServerState


async def state_of(conn: HTTPConnection) -> ServerState:
    """The state of the server a request (or WebSocket) reached (create_app sets it); async,
    so that FastAPI calls it on the loop rather than in a worker thread."""
    state: ServerState = conn.app.state.tedi
    return state


StateDep = Annotated[ServerState, Depends(state_of)]


class RawAPIKeyHeader(APIKeyHeader):
    """An API-key header handed over as sent: an empty one is a wrong key, not a missing one."""

    def check_api_key(self, api_key: str | None) -> str | None:
        return api_key


class RawAPIKeyQuery(APIKeyQuery):
    """An API-key query parameter handed over as sent (`?token=` is a wrong token)."""

    def check_api_key(self, api_key: str | None) -> str | None:
        return api_key


BEARER = HTTPBearer(
    scheme_name="SessionToken", description="the session's token: Bearer <token>", auto_error=False
)
TOKEN_QUERY = RawAPIKeyQuery(
    name="token",
    scheme_name="SessionTokenQuery",
    description="the session's token in the query (browsers); the header wins over it",
    auto_error=False,
)
API_KEY = RawAPIKeyHeader(
    name="X-API-Key",
    scheme_name="ApiKey",
    description="creating a session needs it when the server has TEDI_API_KEY set",
    auto_error=False,
)
ADMIN_KEY = RawAPIKeyHeader(
    name="X-Admin-Key",
    scheme_name="AdminKey",
    description="the admin routes' key, TEDI_ADMIN_KEY",
    auto_error=False,
)


async def session_of(
    state: StateDep,
    session_id: str,
    conn: HTTPConnection,
    bearer: Annotated[HTTPAuthorizationCredentials | None, Security(BEARER)],
    token: Annotated[str | None, Security(TOKEN_QUERY)],
) -> Session:
    """The session named in the path, if the request carries its token. `bearer` declares the
    scheme; the header itself is read as sent, so that a malformed one is told apart."""
    session = state.engine.sessions.get(session_id)
    if session is None:
        raise state.gone(session_id)
    given = token
    authorization = conn.headers.get("authorization")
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
    rest_rate(state, session)
    return session


def rest_rate(state: ServerState, session: Session) -> None:
    """Charge one REST call to the session's token bucket (ratelimit.py); 429 beyond it."""
    settings = state.settings
    if not settings.rest_rate:
        return
    if session.rest_calls is None:
        session.rest_calls = TokenBucket(settings.rest_rate, settings.rest_burst)
    try:
        charge(session.rest_calls, time.monotonic())
    except ApiError:
        state.metrics.rate_limited.inc()
        raise


SessionDep = Annotated[Session, Depends(session_of)]
# What every /sessions/{id} route may answer: no or bad token, unknown id, bad input, too many
# calls with the token (TEDI_REST_RATE), moving.
SESSION_ERRORS = (401, 403, 404, 422, 429, 503)


async def check_api_key(
    state: StateDep,
    x_api_key: Annotated[str | None, Security(API_KEY)],
) -> None:
    expected = state.settings.api_key
    if expected is None:
        return
    if x_api_key is None:
        raise ApiError(401, "creating a session needs the X-API-Key header")
    if not hmac.compare_digest(x_api_key.encode(), expected.get_secret_value().encode()):
        raise ApiError(403, "wrong API key")


async def check_admin_key(
    state: StateDep,
    x_admin_key: Annotated[str | None, Security(ADMIN_KEY)],
) -> None:
    expected = state.settings.admin_key
    if expected is None:
        raise ApiError(404, "admin routes are off on this server (TEDI_ADMIN_KEY is unset)")
    if x_admin_key is None:
        raise ApiError(401, "admin routes need the X-Admin-Key header")
    if not hmac.compare_digest(x_admin_key.encode(), expected.get_secret_value().encode()):
        raise ApiError(403, "wrong admin key")
