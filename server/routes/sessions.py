"""Sessions: create one, read its status, delete it, snapshot it, and stream its frames.

    POST   /sessions                  a new stream (cold start, primer) or a snapshot's
    GET    /sessions/{id}             status
    DELETE /sessions/{id}             end it (its watchers are closed with 1001)
    GET    /sessions/{id}/snapshot    its complete state
    WS     /sessions/{id}/stream      its frames (stream.py)

Creating needs the API key when TEDI_API_KEY is set; the others need the session's token.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, Response, WebSocket

from tedi_server import errors, labels, snapshot, steering
from tedi_server.errors import ApiError, error_response
from tedi_server.routes.control import guide_out
from tedi_server.routes.deps import SESSION_ERRORS, SessionDep, StateDep, check_api_key
from tedi_server.schemas import CreateSession, SessionCreated, SessionStatus, TrajectoryOut
from tedi_server.session import Session
from tedi_server.state import ServerState
from tedi_server.stream import CLOSE_MOVED, serve_stream

router = APIRouter(prefix="/sessions", tags=["sessions"])


@router.post(
    "",
    status_code=201,
    response_model=SessionCreated,
    dependencies=[Depends(check_api_key)],
    responses=errors.responses(401, 403, 404, 409, 422, 429, 503),
)
async def create_session(state: StateDep, body: CreateSession) -> SessionCreated:
    """Create a session: a new stream (cold start or from a primer), or a snapshot's."""
    if state.draining:
        raise ApiError(503, "this replica is draining: create the session on another one")
    state.check_capacity()
    fps = state.model.config.fps
    if body.fps is not None and abs(body.fps - fps) > 1e-6:
        raise ApiError(422, f"this model streams at {fps:g} fps; omit fps or send {fps:g}")
    session_id = state.new_id()
    if body.snapshot is None:
        return state.add(await state.start(body, session_id))
    if any(v is not None for v in (body.primer, body.seed, body.action, body.style)):
        raise ApiError(422, "a session from a snapshot takes no seed, primer, action or style")
    if body.guidance is not None:
        raise ApiError(422, "a session from a snapshot keeps its guidance")
    return state.add(state.restore(body.snapshot, session_id))


@router.get(
    "/{session_id}",
    response_model=SessionStatus,
    responses=errors.responses(*SESSION_ERRORS),
)
async def session_status(state: StateDep, session: SessionDep) -> SessionStatus:
    status = _status(session)
    if not state.engine.conditioned:
        return status
    sampler = state.engine.samplers[session.s]
    now, planned = await state.run_on(session, lambda: labels.status(session, sampler))
    return status.model_copy(
        update={"labels": now, "planned": planned, "guidance": session.stream.guidance}
    )


@router.delete(
    "/{session_id}",
    status_code=204,
    responses=errors.responses(*SESSION_ERRORS),
)
async def delete_session(state: StateDep, session: SessionDep) -> Response:
    state.close(session.id)
    return Response(status_code=204)


@router.get(
    "/{session_id}/snapshot",
    responses=errors.responses(*SESSION_ERRORS),
)
async def session_snapshot(
    state: StateDep, session: SessionDep, history: bool = False
) -> dict[str, Any]:
    """The session's complete state; POST /sessions {"snapshot": ...} continues it.
    `history=true` adds its recent frames, so that clients of the copy can resume."""
    return await state.run_on(session, lambda: snapshot.take(session, state.model, history))


@router.websocket("/{session_id}/stream")
async def stream(
    ws: WebSocket,
    state: StateDep,
    session_id: str,
    token: str | None = None,
    format: str = "msgpack",
    positions: str = "false",
    pace: str = "realtime",
    resume: str | None = None,
    units: str | None = None,
    quaternion: str = "wxyz",
    rig: str | None = None,
) -> None:
    if await _refused(ws, state, session_id):
        return
    header = ws.headers.get("authorization")
    if token is None and header is not None and header.lower().startswith("bearer "):
        token = header[7:]
    await serve_stream(
        ws, state, session_id, token, format, positions, pace, resume, units, quaternion, rig
    )


async def _refused(ws: WebSocket, state: ServerState, session_id: str) -> bool:
    """Refuse, before the handshake where it can, a stream this replica must not serve: from
    an origin not allowed, of a session moving away, or unknown behind a load balancer (which
    then tries the next replica). Other refusals are close codes (stream.py)."""
    if not state.origins.allows(ws.headers.get("origin"), ws.headers.get("host")):
        why = f"origin {ws.headers.get('origin')} is not allowed (TEDI_ORIGINS)"
        await ws.send_denial_response(error_response(403, why))
        return True
    if session_id in state.engine.sessions:
        return False
    if session_id in state.moving:
        await ws.accept()
        await ws.close(CLOSE_MOVED, "the session is moving to another replica: reconnect")
        return True
    if state.settings.replica is not None:
        await ws.send_denial_response(error_response(404, f"unknown session {session_id}"))
        return True
    return False


def _status(session: Session) -> SessionStatus:
    traj = session.trajectory
    return SessionStatus(
        id=session.id,
        seed=session.seed,
        fps=session.fps,
        frames_per_step=session.s,
        next_seq=session.next_seq,
        oldest_seq=session.oldest_seq(),
        earliest_schedulable=session.earliest_seq(),
        clients=len(session.clients),
        lookahead=session.lookahead(),
        guides=[guide_out(g, session) for g in session.pending_guides()],
        trajectory=None if traj is None else TrajectoryOut(start=traj[0], last=traj[1] - 1),
        primer=session.primer_name,
        idle_s=round(session.idle_before, 3),
        control=steering.status(session),
    )
