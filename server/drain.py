"""Drain and move: a replica hands its live sessions to another one, ids and tokens kept.

    POST /admin/drain     {"to": URL}                  on the replica to empty
    POST /admin/sessions  {"id", "token", "snapshot"}  on the replica that takes a session

Both need `X-Admin-Key: TEDI_ADMIN_KEY` (the same key on every replica); without the setting
they answer 404 (routes/admin.py). Draining first stops this replica taking new sessions (POST
/sessions and GET /healthz answer 503, so a load balancer sends creations elsewhere), then moves
its sessions one at a time:

1. under the engine lock the session leaves the engine (nothing more is generated for it here)
   and is snapshotted; its recent frames are encoded after the lock (snapshot.py, `capture`);
2. the target adopts it under the same id and token; meanwhile requests for it answer 503 and
   its watchers go on receiving the frames generated before step 1;
3. then those watchers are closed with 1012 and a reason naming `resume=<last seq sent>`.

A client that reconnects through the load balancer reaches this replica first, which no longer
holds the session: with TEDI_REPLICA set it answers the handshake (and REST) with 404, and the
balancer tries the next replica, which has it with the frames from `resume + 1` on
(docs/deploy.md). A session the target refuses stays here and goes on as if nothing happened.
"""

from __future__ import annotations

import asyncio
import logging
from typing import TYPE_CHECKING

import httpx

from tedi_server import snapshot
from tedi_server.errors import ApiError
from tedi_server.schemas import AdoptSession, DrainReport, MoveFailure, SessionCreated
from tedi_server.session import Session

if TYPE_CHECKING:
    from tedi_server.state import ServerState

log = logging.getLogger("tedi_server.drain")
MOVE_TIMEOUT_S = 30.0  # one adoption: a snapshot with its history is a few hundred kB


class MoveError(Exception):
    """The target did not take the session (it stays on this replica)."""


def adopt(state: ServerState, body: AdoptSession) -> SessionCreated:
    """The target's half of a move: continue a session under its own id and token."""
    if state.draining:
        raise ApiError(503, "this replica is draining: it takes no sessions")
    if body.id in state.engine.sessions:
        raise ApiError(409, f"session {body.id} is live here already")
    state.check_capacity()
    session = state.restore(body.snapshot, body.id)
    session.token = body.token
    state.moved.discard(body.id)  # a session may come back to a replica it left
    return state.add(session)


async def drain(state: ServerState, target: str) -> DrainReport:
    state.draining = True
    secret = state.settings.admin_key  # the same key on every replica
    key = "" if secret is None else secret.get_secret_value()
    moved: list[str] = []
    failed: list[MoveFailure] = []
    headers = {"X-Admin-Key": key}
    async with httpx.AsyncClient(base_url=target, timeout=MOVE_TIMEOUT_S, headers=headers) as http:
        for session_id in list(state.engine.sessions):
            try:
                if await _move(state, http, session_id):
                    moved.append(session_id)
            except MoveError as err:
                log.warning("session %s stays here: %s", session_id, err)
                failed.append(MoveFailure(id=session_id, error=str(err)))
    log.info("drained to %s: %d sessions moved, %d failed", target, len(moved), len(failed))
    return DrainReport(to=target, moved=moved, failed=failed)


async def _move(state: ServerState, http: httpx.AsyncClient, session_id: str) -> bool:
    """Move one session; False if it ended before its turn. Raises MoveError."""

    def freeze() -> tuple[Session, snapshot.Capture] | None:
        session = state.engine.sessions.pop(session_id, None)
        if session is None:
            return None  # deleted or expired meanwhile
        state.moving.add(session_id)
        return session, snapshot.capture(session, state.model)

    frozen = await state.run_locked(freeze)
    if frozen is None:
        return False
    session, captured = frozen
    data = await asyncio.to_thread(captured.with_history)  # the frames, out of the lock
    body = {"id": session.id, "token": session.token, "snapshot": data}
    try:
        r = await http.post("/admin/sessions", json=body)
    except httpx.HTTPError as err:  # it may have been adopted all the same: take it back
        await _forget(http, session)
        _thaw(state, session)
        raise MoveError(f"{type(err).__name__}: {err}") from err
    if r.status_code != 201:
        _thaw(state, session)
        raise MoveError(f"the target answered {r.status_code}: {r.text[:300]}")
    state.moving.discard(session_id)
    state.moved.add(session_id)
    state.metrics.sessions.set(len(state.engine.sessions))
    state.metrics.sessions_moved.inc()
    session.closed = True  # its watchers get the frames made here, then 1012 (stream.py)
    session.notify()
    return True


def _thaw(state: ServerState, session: Session) -> None:
    state.moving.discard(session.id)
    state.engine.add(session)


async def _forget(http: httpx.AsyncClient, session: Session) -> None:
    """Best effort: delete a copy the target may hold, so that one replica serves it."""
    try:
        await http.delete(
            f"/sessions/{session.id}", headers={"Authorization": f"Bearer {session.token}"}
        )
    except httpx.HTTPError as err:
        log.warning("could not delete a possible copy of %s on the target: %s", session.id, err)
