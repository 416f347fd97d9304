"""The HTTP and WebSocket API (DESIGN.md section 6; docs/protocol.md is its user's guide).

`create_app()` builds one server: a model, one engine thread, the clip library, metrics and
the routes. Requests that change a stream run their work under the engine's lock in a worker
thread (`run_locked`), so the event loop never waits on the model. Behind a load balancer
(TEDI_REPLICA) session ids carry the replica's tag and a replica drains into another
(drain.py, docs/deploy.md).
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import logging
import secrets
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, TypeVar

import torch
from fastapi import Depends, FastAPI, Header, Query, Request, Response, WebSocket
from fastapi.responses import PlainTextResponse
from fastapi.staticfiles import StaticFiles
from starlette.middleware.cors import CORSMiddleware
from torch import Tensor

from tedi_core.data.primer import Primer
from tedi_core.model.checkpoint import TediModel, load_model
from tedi_core.sampling.footlock import FootLockConfig
from tedi_core.sampling.inpainting import Controller, Guide, ScheduleError, Trajectory
from tedi_core.sampling.sampler import Stream
from tedi_server import drain, errors, labels, redact, snapshot
from tedi_server.clips import ClipLibrary
from tedi_server.engine import Engine
from tedi_server.errors import ApiError, error_response
from tedi_server.inputs import motion_features
from tedi_server.limits import BodyLimit
from tedi_server.metrics import Metrics
from tedi_server.origins import OriginPolicy
from tedi_server.schemas import (
    ClipOut,
    CreateSession,
    GuideInput,
    GuideOut,
    Health,
    JointOut,
    LabelsInput,
    LabelsOut,
    LabelsSet,
    MotionInput,
    PrimerSet,
    SessionCreated,
    SessionStatus,
    SkeletonOut,
    TrajectoryInput,
    TrajectoryOut,
)
from tedi_server.session import GuideRecord, Session, history_frames, new_session_id
from tedi_server.settings import Settings
from tedi_server.stream import CLOSE_MOVED, serve_stream

log = logging.getLogger("tedi_server")
T = TypeVar("T")
CONTACT_NAMES = ["left_heel", "left_toe", "right_heel", "right_toe"]


@dataclass(eq=False)
class ServerState:
    settings: Settings
    model: TediModel
    engine: Engine
    clips: ClipLibrary
    metrics: Metrics
    draining: bool = False  # set by POST /admin/drain: no new sessions (drain.py)
    moving: set[str] = field(default_factory=set)  # ids being handed to another replica
    moved: set[str] = field(default_factory=set)  # ids handed over (their watchers get 1012)

    def token_ok(self, session: Session, token: str) -> bool:
        return hmac.compare_digest(session.token.encode(), token.encode())

    async def run_locked(self, fn: Callable[[], T]) -> T:
        """Run `fn` under the engine lock in a worker thread (it waits for the current tick)."""
        return await asyncio.to_thread(self.engine.locked, fn)

    async def run_on(self, session: Session, fn: Callable[[], T]) -> T:
        """`run_locked` for a change to `session`, refused if it left the engine meanwhile
        (deleted, expired, or frozen for a move: a change then would miss its snapshot)."""

        def guarded() -> T:
            if self.engine.sessions.get(session.id) is not session:
                raise self.gone(session.id)
            return fn()

        return await self.run_locked(guarded)

    def gone(self, session_id: str) -> ApiError:
        """The error for a session this replica does not serve now."""
        if session_id in self.moving:
            return ApiError(503, f"session {session_id} is moving to another replica; retry")
        return ApiError(404, f"unknown session {session_id}")

    def history(self, fps: float) -> int:
        return history_frames(self.settings.history_s, fps)

    def new_id(self) -> str:
        tag = self.settings.replica
        return new_session_id() if tag is None else f"{tag}-{new_session_id()}"

    def check_capacity(self) -> None:
        limit = self.settings.max_sessions
        if len(self.engine.sessions) >= limit:
            raise ApiError(429, f"the server is at capacity ({limit} sessions)")

    def restore(self, data: dict[str, Any], session_id: str) -> Session:
        """A session continuing a snapshot (snapshot.py); 422 when it does not fit."""
        s = data.get("frames_per_step")
        if s not in self.engine.samplers:
            raise ApiError(422, f"snapshot frames_per_step {s!r} is not one of this model's")
        fps = self.model.config.fps
        try:
            session = snapshot.restore(
                data, self.model, self.engine.samplers[s], session_id, self.history(fps)
            )
            session.foot_lock = self.engine.new_foot_lock(data.get("foot_lock"))
        except (ValueError, RuntimeError) as err:  # RuntimeError: a bad generator state
            raise ApiError(422, f"snapshot refused: {err}") from err
        return session

    def add(self, session: Session) -> SessionCreated:
        self.engine.add(session)
        self.metrics.sessions.set(len(self.engine.sessions))
        self.metrics.sessions_created.inc()
        return SessionCreated(
            id=session.id,
            token=session.token,
            seed=session.seed,
            fps=session.fps,
            frames_per_step=session.s,
            next_seq=session.next_seq,
            stream=f"/sessions/{session.id}/stream",
        )


def create_app(settings: Settings | None = None, model: TediModel | None = None) -> FastAPI:
    settings = settings or Settings()
    if settings.max_lag_s > settings.history_s:
        raise ValueError("TEDI_MAX_LAG_S must not exceed TEDI_HISTORY_S")
    if settings.threads:
        torch.set_num_threads(settings.threads)
    model = model or load_model(settings.model, device=settings.device)
    metrics = Metrics()
    engine = Engine(
        model,
        metrics,
        device=settings.device,
        max_batch=settings.max_batch,
        lookahead=settings.lookahead_frames,
        warmup_steps=settings.warmup_steps,
        foot_lock=FootLockConfig() if settings.foot_lock else None,
        precision=settings.precision,
        warm_pool=settings.warm_pool,
        traced=settings.trace,
    )
    state = ServerState(settings, model, engine, ClipLibrary(model, settings.clips_dir), metrics)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        engine.start(asyncio.get_running_loop())
        reaper = asyncio.create_task(_expire_idle(state))
        try:
            yield
        finally:
            reaper.cancel()
            for session_id in list(engine.sessions):
                _close(state, session_id)
            engine.stop()

    app = FastAPI(
        title="TEDi Stream",
        version="1",
        summary="Endless motion from a rolling diffusion buffer, streamed per session.",
        lifespan=lifespan,
        responses=errors.responses(408, 413),
    )
    app.state.tedi = state
    errors.install(app)
    redact.install()  # uvicorn logs WebSocket URLs, which carry browsers' tokens
    app.add_middleware(
        BodyLimit, max_bytes=settings.max_upload_bytes, timeout_s=settings.body_timeout_s
    )
    app.add_middleware(
        CORSMiddleware,
        allow_methods=["GET", "POST", "PUT", "DELETE"],
        allow_headers=["Authorization", "Content-Type", "X-API-Key"],
        **OriginPolicy.parse(settings.origins).cors(),
    )
    _routes(app, state)
    drain.routes(app, state)
    viewer = Path(str(resources.files("tedi_viewer")))
    app.mount("/viewer", StaticFiles(directory=viewer, html=True), name="viewer")
    return app


# -- dependencies ---------------------------------------------------------------------------
def session_of(
    request: Request,
    session_id: str,
    authorization: Annotated[str | None, Header(description="Bearer <session token>")] = None,
    token: Annotated[str | None, Query(description="the session token (browsers)")] = None,
) -> Session:
    """The session named in the path, if the request carries its token."""
    state: ServerState = request.app.state.tedi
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


def check_api_key(
    request: Request,
    x_api_key: Annotated[str | None, Header(description="needed when TEDI_API_KEY is set")] = None,
) -> None:
    expected = request.app.state.tedi.settings.api_key
    if expected is None:
        return
    if x_api_key is None:
        raise ApiError(401, "creating a session needs the X-API-Key header")
    if not hmac.compare_digest(x_api_key.encode(), expected.encode()):
        raise ApiError(403, "wrong API key")


SessionDep = Annotated[Session, Depends(session_of)]
# What every /sessions/{id} route may answer: no or bad token, unknown id, bad input, moving.
SESSION_ERRORS = (401, 403, 404, 422, 503)


def _routes(app: FastAPI, state: ServerState) -> None:
    settings, model, engine = state.settings, state.model, state.engine
    fps = model.config.fps
    origins = OriginPolicy.parse(settings.origins)

    # -- sessions ---------------------------------------------------------------------------
    @app.post(
        "/sessions",
        status_code=201,
        response_model=SessionCreated,
        dependencies=[Depends(check_api_key)],
        tags=["sessions"],
        responses=errors.responses(401, 403, 404, 409, 422, 429, 503),
    )
    async def create_session(body: CreateSession) -> SessionCreated:
        """Create a session: a new stream (cold start or from a primer), or a snapshot's."""
        if state.draining:
            raise ApiError(503, "this replica is draining: create the session on another one")
        state.check_capacity()
        if body.fps is not None and abs(body.fps - fps) > 1e-6:
            raise ApiError(422, f"this model streams at {fps:g} fps; omit fps or send {fps:g}")
        session_id = state.new_id()
        if body.snapshot is not None:
            if any(v is not None for v in (body.primer, body.seed, body.action, body.style)):
                raise ApiError(
                    422, "a session from a snapshot takes no seed, primer, action or style"
                )
            if body.guidance is not None:
                raise ApiError(422, "a session from a snapshot keeps its guidance")
            session = state.restore(body.snapshot, session_id)
        else:
            if body.frames_per_step not in engine.samplers:
                raise ApiError(
                    422,
                    f"frames_per_step must be one of {sorted(engine.samplers)} "
                    f"(as trained), got {body.frames_per_step}",
                )
            seed = body.seed if body.seed is not None else secrets.randbelow(2**63)
            ids = labels.start_labels(model, body.action, body.style, body.guidance)
            primer, name = None, None
            if body.primer is not None:
                primer, name = await asyncio.to_thread(
                    motion_features,
                    body.primer,
                    model,
                    state.clips,
                    settings.max_primer_frames,
                    "primer",
                )
            pooled = (
                engine.take_warm(body.frames_per_step, ids, body.guidance)
                if body.seed is None and primer is None
                else None
            )
            if pooled is not None:
                seed, stream, controller = pooled
            else:
                stream, controller = await _new_stream(
                    engine, seed, body.frames_per_step, primer, ids, body.guidance
                )
            session = Session(
                session_id,
                seed,
                body.frames_per_step,
                fps,
                stream,
                controller,
                state.history(fps),
                primer_name=name,
                foot_lock=engine.new_foot_lock(),
            )
        return state.add(session)

    @app.get(
        "/sessions/{session_id}",
        response_model=SessionStatus,
        tags=["sessions"],
        responses=errors.responses(*SESSION_ERRORS),
    )
    async def session_status(session: SessionDep) -> SessionStatus:
        status = _status(session)
        if not engine.conditioned:
            return status
        sampler = engine.samplers[session.s]
        now, planned = await state.run_on(session, lambda: labels.status(session, sampler))
        return status.model_copy(
            update={"labels": now, "planned": planned, "guidance": session.stream.guidance}
        )

    @app.delete(
        "/sessions/{session_id}",
        status_code=204,
        tags=["sessions"],
        responses=errors.responses(*SESSION_ERRORS),
    )
    async def delete_session(session: SessionDep) -> Response:
        _close(state, session.id)
        return Response(status_code=204)

    @app.get(
        "/sessions/{session_id}/snapshot",
        tags=["sessions"],
        responses=errors.responses(*SESSION_ERRORS),
    )
    async def session_snapshot(session: SessionDep, history: bool = False) -> dict[str, Any]:
        """The session's complete state; POST /sessions {"snapshot": ...} continues it.
        `history=true` adds its recent frames, so that clients of the copy can resume."""
        return await state.run_on(session, lambda: snapshot.take(session, model, history))

    # -- primer, guides, trajectory -----------------------------------------------------------
    @app.put(
        "/sessions/{session_id}/primer",
        response_model=PrimerSet,
        tags=["control"],
        responses=errors.responses(*SESSION_ERRORS),
    )
    async def set_primer(session: SessionDep, body: MotionInput) -> PrimerSet:
        """Continue from this clip: frames not yet generated follow it (guides are dropped)."""
        primer, name = await asyncio.to_thread(
            motion_features, body, model, state.clips, settings.max_primer_frames, "primer"
        )
        stream, controller = await _new_stream(engine, session.seed, session.s, primer)

        def swap() -> PrimerSet:
            dropped = len(session.pending_guides())
            for g in session.pending_guides():
                g.cancelled = True
            sampler = engine.samplers[session.s]
            labels.carry(sampler, session.stream, session.offset, stream, session.next_seq)
            session.stream, session.controller = stream, controller
            session.offset = session.next_seq
            session.origin = controller.origin.clone()
            session.primer_name = name
            session.trajectory = None
            session.foot_lock = engine.new_foot_lock()  # the root jumps to the primer's end
            return PrimerSet(
                starts_at=session.next_seq,
                primer_frames=int(primer.features.shape[0]),
                guides_cancelled=dropped,
            )

        return await state.run_on(session, swap)

    @app.post(
        "/sessions/{session_id}/guides",
        status_code=201,
        response_model=GuideOut,
        tags=["control"],
        responses=errors.responses(*SESSION_ERRORS, 409, 429),
    )
    async def add_guide(session: SessionDep, body: GuideInput) -> GuideOut:
        """Schedule a clip to play from session frame `frame` (Algorithm 1 inpainting)."""
        clip, name = await asyncio.to_thread(
            motion_features, body, model, state.clips, settings.max_guide_frames, "guide"
        )
        if len(session.pending_guides()) >= settings.max_guides:
            raise ApiError(429, f"this session has {settings.max_guides} pending guides already")

        def schedule() -> GuideRecord:
            guide = Guide(
                clip.features,
                session.stream_frame(body.frame),
                turn=body.turn,
                heading=body.heading if body.turn else 0.0,
            )
            try:
                session.controller.schedule_guide(guide)
            except ScheduleError as err:
                earliest = session.offset + err.earliest_frame
                raise ApiError(409, _in_seq(str(err), session), earliest_frame=earliest) from err
            record = GuideRecord(
                next(session.guide_ids),
                name,
                body.frame,
                body.frame + int(clip.features.shape[0]),
                body.turn,
                body.heading,
            )
            session.guides[record.id] = record
            return record

        return _guide_out(await state.run_on(session, schedule), session)

    @app.get(
        "/sessions/{session_id}/guides",
        response_model=list[GuideOut],
        tags=["control"],
        responses=errors.responses(*SESSION_ERRORS),
    )
    async def list_guides(session: SessionDep) -> list[GuideOut]:
        return [_guide_out(g, session) for g in session.guides.values()]

    @app.delete(
        "/sessions/{session_id}/guides/{guide_id}",
        response_model=GuideOut,
        tags=["control"],
        responses=errors.responses(*SESSION_ERRORS, 409),
    )
    async def cancel_guide(session: SessionDep, guide_id: int) -> GuideOut:
        """Cancel a guide that has not started yet (409 once it is inside the margin)."""
        record = session.guides.get(guide_id)
        if record is None:
            raise ApiError(404, f"no guide {guide_id} in this session")

        def cancel() -> GuideRecord:
            if record.state(session.next_seq) != "scheduled":
                raise ApiError(409, f"guide {guide_id} is {record.state(session.next_seq)}")
            try:
                session.controller.cancel_guide(session.stream_frame(record.start))
            except ScheduleError as err:
                raise ApiError(409, f"guide {guide_id} has already started: {err}") from err
            except KeyError as err:
                raise ApiError(409, f"guide {guide_id} is no longer scheduled") from err
            record.cancelled = True
            return record

        return _guide_out(await state.run_on(session, cancel), session)

    @app.post(
        "/sessions/{session_id}/trajectory",
        response_model=TrajectoryOut,
        tags=["control"],
        responses=errors.responses(*SESSION_ERRORS, 409),
    )
    async def set_trajectory(session: SessionDep, body: TrajectoryInput) -> TrajectoryOut:
        """Override the root path from frame `start` (x, z and optionally height)."""
        if body.height is not None and len(body.height) != len(body.xz):
            raise ApiError(422, f"height has {len(body.height)} values, xz {len(body.xz)}")
        if len(body.xz) > settings.max_primer_frames:
            raise ApiError(413, f"a trajectory has at most {settings.max_primer_frames} frames")

        def apply() -> TrajectoryOut:
            traj = Trajectory(
                session.stream_frame(body.start),
                torch.tensor(body.xz, dtype=torch.float64),
                None if body.height is None else torch.tensor(body.height, dtype=torch.float64),
            )
            try:
                session.controller.set_trajectory(traj)
            except ScheduleError as err:
                earliest = session.offset + err.earliest_frame
                raise ApiError(409, _in_seq(str(err), session), earliest_frame=earliest) from err
            session.trajectory = (body.start, body.start + len(body.xz))
            return TrajectoryOut(start=body.start, last=body.start + len(body.xz) - 1)

        return await state.run_on(session, apply)

    @app.put(
        "/sessions/{session_id}/labels",
        response_model=LabelsSet,
        tags=["control"],
        responses=errors.responses(*SESSION_ERRORS, 409, 429),
    )
    async def set_labels(session: SessionDep, body: LabelsInput) -> LabelsSet:
        """Change the action, style or guidance (labels.py): fully in force from `frame`."""
        change = labels.Change.parse(labels.vocabulary(model), body)
        sampler = engine.samplers[session.s]
        out = await state.run_on(session, lambda: labels.apply(session, sampler, change))
        state.metrics.label_changes.inc()
        return out

    # -- streaming ----------------------------------------------------------------------------
    @app.websocket("/sessions/{session_id}/stream")
    async def stream(
        ws: WebSocket,
        session_id: str,
        token: str | None = None,
        format: str = "msgpack",
        positions: str = "false",
        pace: str = "realtime",
        resume: str | None = None,
    ) -> None:
        if not origins.allows(ws.headers.get("origin"), ws.headers.get("host")):
            why = f"origin {ws.headers.get('origin')} is not allowed (TEDI_ORIGINS)"
            await ws.send_denial_response(error_response(403, why))
            return
        if session_id not in engine.sessions:
            if session_id in state.moving:
                await ws.accept()
                await ws.close(CLOSE_MOVED, "the session is moving to another replica: reconnect")
                return
            if settings.replica is not None:  # so that the load balancer tries the next one
                await ws.send_denial_response(error_response(404, f"unknown session {session_id}"))
                return
        header = ws.headers.get("authorization")
        if token is None and header is not None and header.lower().startswith("bearer "):
            token = header[7:]
        await serve_stream(ws, state, session_id, token, format, positions, pace, resume)

    # -- the model and the server -------------------------------------------------------------
    @app.get("/skeleton", response_model=SkeletonOut, tags=["model"])
    async def skeleton() -> SkeletonOut:
        """The hierarchy clients build their rig from; frames list joints in this order."""
        skel = model.skeleton
        return SkeletonOut(
            joints=[
                JointOut(name=n, parent=p, offset=tuple(float(v) for v in skel.offsets[j]))
                for j, (n, p) in enumerate(zip(skel.names, skel.parents, strict=True))
            ],
            root=skel.root,
            fps=fps,
            frames_per_step=sorted(engine.samplers),
            contacts=CONTACT_NAMES,
        )

    @app.get("/labels", response_model=LabelsOut, tags=["model"])
    async def model_labels() -> LabelsOut:
        """The action and style names the model knows (none: it takes no labels)."""
        vocab = model.config.vocabulary
        return LabelsOut(
            conditioned=engine.conditioned,
            actions=list(vocab.actions),
            styles=list(vocab.styles),
            guidance=engine.samplers[min(engine.samplers)].guidance,
        )

    @app.get("/clips", response_model=list[ClipOut], tags=["model"])
    async def clips() -> list[ClipOut]:
        """Clips usable by name as primers and guides."""
        listing = await asyncio.to_thread(state.clips.listing)
        return [
            ClipOut(name=e.name, frames=n, seconds=n / fps, source=e.source) for e, n in listing
        ]

    @app.get(
        "/healthz",
        response_model=Health,
        tags=["server"],
        responses={503: {"model": Health, "description": "the engine died, or draining"}},
    )
    async def healthz(response: Response) -> Health:
        ok = engine.alive()
        if not ok or state.draining:
            response.status_code = 503
        return Health(
            status="draining" if state.draining else "ok" if ok else "degraded",
            sessions=len(engine.sessions),
            model_step=model.step,
            device=str(engine.device),
        )

    @app.get("/metrics", response_class=PlainTextResponse, tags=["server"])
    async def metrics(request: Request) -> PlainTextResponse:
        """Prometheus text: sessions, frames, step latency, batch size, lookahead and lag."""

        def refresh() -> None:
            live = list(engine.sessions.values())
            state.metrics.sessions.set(len(live))
            state.metrics.lookahead.set(sum(x.lookahead() for x in live))
            lags = [x.next_seq - c.cursor for x in live for c in list(x.clients.values())]
            state.metrics.client_lag.set(max(lags, default=0))

        return PlainTextResponse(
            state.metrics.render(refresh), media_type="text/plain; version=0.0.4"
        )


# -- helpers --------------------------------------------------------------------------------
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
        guides=[_guide_out(g, session) for g in session.pending_guides()],
        trajectory=None if traj is None else TrajectoryOut(start=traj[0], last=traj[1] - 1),
        primer=session.primer_name,
        idle_s=round(session.idle_before, 3),
    )


def _guide_out(record: GuideRecord, session: Session) -> GuideOut:
    return GuideOut(
        id=record.id,
        name=record.name,
        start=record.start,
        last=record.stop - 1,
        state=record.state(session.next_seq),
    )


def _in_seq(message: str, session: Session) -> str:
    """A controller message speaks stream frames; sessions speak seq (equal unless re-primed)."""
    if session.offset == 0:
        return message
    return f"{message} (stream frames; add {session.offset} for session seq)"


async def _new_stream(
    engine: Engine,
    seed: int,
    s: int,
    primer: Primer | None,
    ids: Tensor | None = None,
    guidance: float | None = None,
) -> tuple[Stream, Controller]:
    # On the loop: a start allocates one buffer and pins at most K primer frames (about a
    # millisecond); a worker thread would cost more in GIL hand-offs while the engine runs.
    try:
        return engine.new_stream(seed, s, primer, ids, guidance)
    except ValueError as err:  # a primer the sampler cannot start from
        raise ApiError(422, f"primer refused: {err}") from err


def _close(state: ServerState, session_id: str) -> None:
    session = state.engine.remove(session_id)
    if session is not None:
        session.notify()
        state.metrics.sessions.set(len(state.engine.sessions))


async def _expire_idle(state: ServerState) -> None:
    ttl = state.settings.session_ttl_s
    while True:
        await asyncio.sleep(min(5.0, ttl / 4))
        for session in list(state.engine.sessions.values()):
            if session.idle_for() > ttl:
                log.info("session %s expired after %.0f s idle", session.id, ttl)
                _close(state, session.id)
                state.metrics.sessions_expired.inc()
