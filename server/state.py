"""What one server holds: its settings, model, engine, clip library and metrics, and the
operations on them that requests share (creating, adding, restoring and closing sessions).

Requests that change a stream run their work under the engine's lock in a worker thread
(`run_locked`, `run_on`), so the event loop never waits on the model. Behind a load balancer
(TEDI_REPLICA) session ids carry the replica's tag, and a draining replica refuses new
sessions while it hands its own to another (drain.py).
"""

from __future__ import annotations

import asyncio
import hmac
import logging
import secrets
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar

from torch import Tensor

from tedi_core.data.primer import Primer
from tedi_core.model.checkpoint import TediModel
from tedi_core.sampling.inpainting import Controller
from tedi_core.sampling.sampler import Stream
from tedi_server import labels, snapshot
from tedi_server.capacity import network_rows
from tedi_server.clips import ClipLibrary
from tedi_server.conventions import Units, model_hash, model_units
from tedi_server.engine import Engine
from tedi_server.errors import ApiError
from tedi_server.hardware import describe_cpu
from tedi_server.inputs import motion_features
from tedi_server.metrics import Metrics
from tedi_server.origins import OriginPolicy
from tedi_server.rigs import ModelRigs
from tedi_server.schemas import CreateSession, Health, MotionInput, SessionCreated
from tedi_server.session import Session, history_frames, new_session_id
from tedi_server.settings import Settings

log = logging.getLogger("tedi_server")
T = TypeVar("T")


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
    # ids restored from TEDI_STATE_DIR after their replica died -> the snapshot's next_seq
    # (recovery.py; a resume past it is regenerated, stream.py)
    recovered: dict[str, int] = field(default_factory=dict)
    origins: OriginPolicy = field(init=False)  # who may open a stream (TEDI_ORIGINS)
    units: Units = field(init=False)  # the model's units (conventions.py)
    model_hash: str = field(init=False)  # its weights' and skeleton's digest, in every hello
    rigs: ModelRigs = field(init=False)  # the rigs frames can be retargeted onto (rigs.py)

    def __post_init__(self) -> None:
        self.origins = OriginPolicy.parse(self.settings.origins)
        self.units = model_units(self.model)
        self.model_hash = model_hash(self.model)
        self.rigs = ModelRigs(self.model)

    def token_ok(self, session: Session, token: str) -> bool:
        return hmac.compare_digest(session.token.encode(), token.encode())

    # -- the engine lock ----------------------------------------------------------------------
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

    # -- new sessions -------------------------------------------------------------------------
    def history(self, fps: float) -> int:
        return history_frames(self.settings.history_s, fps)

    def new_id(self) -> str:
        tag = self.settings.replica
        return new_session_id() if tag is None else f"{tag}-{new_session_id()}"

    def check_capacity(
        self, wanted: int | Literal["auto"] | None = None, rows: int = 1
    ) -> int | None:
        """The frames per step a new session of `rows` network rows gets (`wanted`, or with
        "auto" the smallest trained s that still fits); 429 when TEDI_MAX_SESSIONS are live or
        the engine's measured capacity cannot take it at 30 fps (capacity.py). `wanted` None:
        only the session count is checked (a session whose s is not known yet)."""
        limit = self.settings.max_sessions
        if len(self.engine.sessions) >= limit:
            raise ApiError(429, f"the server is at capacity ({limit} sessions, TEDI_MAX_SESSIONS)")
        engine = self.engine
        candidates = sorted(engine.samplers) if wanted == "auto" else [wanted]
        if wanted is None or not self.settings.capacity_budget:
            return None if wanted is None else candidates[0]
        placed = engine.capacity.place(engine.load(), rows, candidates)
        if placed is None:
            raise self.full(rows)
        return placed

    def within_capacity(self, session: Session, change: Callable[[], T]) -> T:
        """Under the engine lock: `change` to the session's stream, undone with a 429 if it
        adds a network row (labels given guidance) that the capacity cannot carry."""
        engine = self.engine
        rows, saved, auto = engine.rows(session.stream), session.stream.save(), session.auto_gait
        out = change()
        grown = engine.rows(session.stream)
        if (
            grown > rows
            and self.settings.capacity_budget
            and not engine.capacity.holds(engine.load())
        ):
            session.stream.restore(saved)
            session.auto_gait = auto
            raise self.full(grown)
        return out

    def full(self, rows: int) -> ApiError:
        """The 429 of a session the engine's capacity cannot take, saying what it can."""
        engine, fps = self.engine, self.model.config.fps
        figures = self.capacity_figures(rows)
        alone = ", ".join(f"{n} at s = {s}" for s, n in figures.items())
        kind = "labelled sessions with guidance (2 network rows each)" if rows > 1 else "sessions"
        self.metrics.refused.inc()
        used = 1 - engine.capacity.headroom(engine.load())
        return ApiError(
            429,
            f"at capacity: this machine streams {alone} {kind} at {fps:g} fps, and "
            f"{len(engine.sessions)} live sessions use {used:.0%} "
            'of it; retry later, or ask for frames_per_step "auto"',
            capacity=figures,
        )

    def capacity_line(self) -> str:
        """The start-up line: the CPU, the backend, and what the engine measured it holds."""
        engine, fps = self.engine, self.model.config.fps
        what = f"{describe_cpu()}, backend {engine.backend}, {engine.precision}"
        figures = self.capacity_figures()
        if not figures:
            return f"{what}; no capacity check (TEDI_CAPACITY_BUDGET=0): TEDI_MAX_SESSIONS bounds"
        held = ", ".join(f"{n} at s = {s}" for s, n in figures.items())
        return (
            f"{what}; capacity at {fps:g} fps: {held} (unlabelled sessions; a labelled one "
            f"with guidance counts twice), at most {self.settings.max_sessions} (TEDI_MAX_SESSIONS)"
        )

    def capacity_figures(self, rows: int = 1) -> dict[str, int]:
        """Sessions of `rows` rows each s holds alone at the model's fps ({} if uncalibrated)."""
        engine = self.engine
        if not engine.capacity.calibrated:
            return {}
        return {str(s): engine.capacity.sessions_at(s, rows) for s in sorted(engine.samplers)}

    async def motion(self, given: MotionInput, max_frames: int, what: str) -> tuple[Primer, str]:
        """A primer's or guide's features and display name, read in a worker thread."""
        return await asyncio.to_thread(
            motion_features, given, self.model, self.clips, max_frames, what
        )

    def new_stream(
        self,
        seed: int,
        s: int,
        primer: Primer | None,
        ids: Tensor | None = None,
        guidance: float | None = None,
    ) -> tuple[Stream, Controller]:
        # On the loop: a start allocates one buffer and pins at most K primer frames (about a
        # millisecond); a worker thread would cost more in GIL hand-offs while the engine runs.
        try:
            return self.engine.new_stream(seed, s, primer, ids, guidance)
        except ValueError as err:  # a primer the sampler cannot start from
            raise ApiError(422, f"primer refused: {err}") from err

    def rows_for(self, body: CreateSession) -> int:
        """Network rows a session created with `body` takes per step (Engine.rows)."""
        w = self.model.advice.guidance if body.guidance is None else body.guidance
        return network_rows(self.engine.conditioned, bool(body.action or body.style), w)

    async def start(self, body: CreateSession, session_id: str) -> Session:
        """A new session from a cold start or a primer, from the pool when it can be; its
        frames per step is placed by the capacity (check_capacity) first."""
        engine, fps = self.engine, self.model.config.fps
        if body.frames_per_step != "auto" and body.frames_per_step not in engine.samplers:
            raise ApiError(
                422,
                f"frames_per_step must be one of {sorted(engine.samplers)} "
                f'(as trained) or "auto", got {body.frames_per_step}',
            )
        ids = labels.start_labels(self.model, body.action, body.style, body.guidance)
        s = self.check_capacity(body.frames_per_step, self.rows_for(body))
        assert s is not None
        seed = body.seed if body.seed is not None else secrets.randbelow(2**63)
        primer, name = None, None
        if body.primer is not None:
            primer, name = await self.motion(body.primer, self.settings.max_primer_frames, "primer")
        pooled = (
            engine.take_warm(s, ids, body.guidance)
            if body.seed is None and primer is None
            else None
        )
        if pooled is not None:
            seed, stream, controller = pooled
        else:
            stream, controller = self.new_stream(seed, s, primer, ids, body.guidance)
        session = Session(
            session_id,
            seed,
            s,
            fps,
            stream,
            controller,
            self.history(fps),
            primer_name=name,
            foot_lock=engine.new_foot_lock(),
        )
        session.auto_gait = not body.action  # an action of the client's wins over the gait
        return session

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
            if data.get("rig") is not None:  # the rig uploaded to it (PUT /sessions/{id}/rig)
                session.rig = self.rigs.uploaded(data["rig"])
        except (ValueError, RuntimeError) as err:  # RuntimeError: a bad generator state
            raise ApiError(422, f"snapshot refused: {err}") from err
        return session

    def add(self, session: Session) -> SessionCreated:
        """Put a new session into the engine: 429 if it no longer fits (other sessions were
        added since its check), checked and added with no await between, on the event loop."""
        rows = self.engine.rows(session.stream)
        if self.settings.capacity_budget and not self.engine.fits(session.s, rows):
            raise self.full(rows)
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

    # -- ending sessions ----------------------------------------------------------------------
    def close(self, session_id: str) -> None:
        """End a session (deleted, expired or at shutdown): its watchers are told at once."""
        session = self.engine.remove(session_id)
        if session is not None:
            session.notify()
            self.metrics.sessions.set(len(self.engine.sessions))

    async def expire_idle(self) -> None:
        """Close sessions idle for TEDI_SESSION_TTL_S, forever (a task of the app's lifespan)."""
        ttl = self.settings.session_ttl_s
        while True:
            await asyncio.sleep(min(5.0, ttl / 4))
            for session in list(self.engine.sessions.values()):
                if session.idle_for() > ttl:
                    log.info("session %s expired after %.0f s idle", session.id, ttl)
                    self.close(session.id)
                    self.metrics.sessions_expired.inc()

    # -- the server ---------------------------------------------------------------------------
    def health(self) -> Health:
        engine = self.engine
        ok = engine.alive()
        return Health(
            status="draining" if self.draining else "ok" if ok else "degraded",
            sessions=len(engine.sessions),
            model_step=self.model.step,
            device=str(engine.device),
            backend=engine.backend,
            precision=engine.precision,
            capacity=self.capacity_figures(),
            headroom=engine.capacity.headroom(engine.load())
            if engine.capacity.calibrated
            else None,
        )

    def refresh_metrics(self) -> None:
        """Set the gauges read from the sessions (just before the metrics are rendered)."""
        live = list(self.engine.sessions.values())
        self.metrics.sessions.set(len(live))
        for s, count in self.capacity_figures().items():
            self.metrics.capacity.labels(frames_per_step=s).set(count)
        if self.engine.capacity.calibrated:
            self.metrics.headroom.set(self.engine.capacity.headroom(self.engine.load(live)))
        self.metrics.lookahead.set(sum(x.lookahead() for x in live))
        lags = [x.next_seq - c.cursor for x in live for c in list(x.clients.values())]
        self.metrics.client_lag.set(max(lags, default=0))
