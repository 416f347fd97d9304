"""What steers a live session: its primer, guides, trajectory and labels.

    PUT    /sessions/{id}/primer               continue from a clip (a new stream)
    POST   /sessions/{id}/guides               schedule a clip (Algorithm 1 inpainting)
    GET    /sessions/{id}/guides               list them
    DELETE /sessions/{id}/guides/{guide_id}    cancel one not started yet
    POST   /sessions/{id}/trajectory           override the root path
    PUT    /sessions/{id}/labels               change action, style or guidance (labels.py)
    PUT    /sessions/{id}/control              a live locomotion command (steering.py)

Each change runs under the engine's lock (`ServerState.run_on`), between two ticks.
"""

from __future__ import annotations

import asyncio
import time

import torch
from fastapi import APIRouter
from fastapi.responses import JSONResponse

from tedi_core.sampling.inpainting import ScheduleError
from tedi_server import errors, labels, ratelimit, steering
from tedi_server.errors import ApiError
from tedi_server.routes.deps import SESSION_ERRORS, SessionDep, StateDep
from tedi_server.schemas import (
    ControlInput,
    ControlSet,
    ControlSuperseded,
    GuideInput,
    GuideOut,
    LabelsInput,
    LabelsSet,
    MotionInput,
    PrimerSet,
    TrajectoryInput,
    TrajectoryOut,
)
from tedi_server.session import GuideRecord, Session

router = APIRouter(prefix="/sessions/{session_id}", tags=["control"])


@router.put(
    "/primer",
    response_model=PrimerSet,
    responses=errors.responses(*SESSION_ERRORS),
)
async def set_primer(state: StateDep, session: SessionDep, body: MotionInput) -> PrimerSet:
    """Continue from this clip: frames not yet generated follow it (guides are dropped)."""
    primer, name = await state.motion(body, state.settings.max_primer_frames, "primer")
    stream, controller = state.new_stream(session.seed, session.s, primer)

    def swap() -> PrimerSet:
        dropped = session.cancel_pending()
        sampler = state.engine.samplers[session.s]
        labels.carry(sampler, session.stream, session.offset, stream, session.next_seq)
        # a new foot lock: the root jumps to the primer's end
        session.restart(stream, controller, name, state.engine.new_foot_lock())
        return PrimerSet(
            starts_at=session.next_seq,
            primer_frames=int(primer.features.shape[0]),
            guides_cancelled=dropped,
        )

    return await state.run_on(session, swap)


@router.post(
    "/guides",
    status_code=201,
    response_model=GuideOut,
    responses=errors.responses(*SESSION_ERRORS, 409),
)
async def add_guide(state: StateDep, session: SessionDep, body: GuideInput) -> GuideOut:
    """Schedule a clip to play from session frame `frame` (Algorithm 1 inpainting)."""
    settings = state.settings
    clip, name = await state.motion(body, settings.max_guide_frames, "guide")
    if len(session.pending_guides()) >= settings.max_guides:
        raise ApiError(429, f"this session has {settings.max_guides} pending guides already")

    def schedule() -> GuideRecord:
        try:
            return session.schedule_guide(clip.features, body.frame, name, body.turn, body.heading)
        except ScheduleError as err:
            raise _too_late(err, session) from err

    return guide_out(await state.run_on(session, schedule), session)


@router.get(
    "/guides",
    response_model=list[GuideOut],
    responses=errors.responses(*SESSION_ERRORS),
)
async def list_guides(session: SessionDep) -> list[GuideOut]:
    return [guide_out(g, session) for g in session.guides.values()]


@router.delete(
    "/guides/{guide_id}",
    response_model=GuideOut,
    responses=errors.responses(*SESSION_ERRORS, 409),
)
async def cancel_guide(state: StateDep, session: SessionDep, guide_id: int) -> GuideOut:
    """Cancel a guide that has not started yet (409 once it is inside the margin)."""
    record = session.guides.get(guide_id)
    if record is None:
        raise ApiError(404, f"no guide {guide_id} in this session")

    def cancel() -> GuideRecord:
        if record.state(session.next_seq) != "scheduled":
            raise ApiError(409, f"guide {guide_id} is {record.state(session.next_seq)}")
        try:
            session.cancel_guide(record)
        except ScheduleError as err:
            raise ApiError(409, f"guide {guide_id} has already started: {err}") from err
        except KeyError as err:
            raise ApiError(409, f"guide {guide_id} is no longer scheduled") from err
        return record

    return guide_out(await state.run_on(session, cancel), session)


@router.post(
    "/trajectory",
    response_model=TrajectoryOut,
    responses=errors.responses(*SESSION_ERRORS, 409),
)
async def set_trajectory(
    state: StateDep, session: SessionDep, body: TrajectoryInput
) -> TrajectoryOut:
    """Override the root path from frame `start` (x, z and optionally height)."""
    limit = state.settings.max_primer_frames
    if body.height is not None and len(body.height) != len(body.xz):
        raise ApiError(422, f"height has {len(body.height)} values, xz {len(body.xz)}")
    if len(body.xz) > limit:
        raise ApiError(413, f"a trajectory has at most {limit} frames")

    def apply() -> TrajectoryOut:
        xz = torch.tensor(body.xz, dtype=torch.float64)
        height = None if body.height is None else torch.tensor(body.height, dtype=torch.float64)
        try:
            session.set_trajectory(body.start, xz, height)
        except ScheduleError as err:
            raise _too_late(err, session) from err
        return TrajectoryOut(start=body.start, last=body.start + len(body.xz) - 1)

    return await state.run_on(session, apply)


@router.put(
    "/labels",
    response_model=LabelsSet,
    responses=errors.responses(*SESSION_ERRORS, 409),
)
async def set_labels(state: StateDep, session: SessionDep, body: LabelsInput) -> LabelsSet:
    """Change the action, style or guidance (labels.py): fully in force from `frame`."""
    change = labels.Change.parse(labels.vocabulary(state.model), body)
    sampler = state.engine.samplers[session.s]
    out = await state.run_on(
        session,
        lambda: state.within_capacity(session, lambda: labels.apply(session, sampler, change)),
    )
    state.metrics.label_changes.inc()
    return out


@router.put(
    "/control",
    response_model=ControlSet,
    responses={
        202: {
            "model": ControlSuperseded,
            "description": "superseded: it waited for its slot (TEDI_CONTROL_RATE a second "
            "at most) and a newer command replaced it; never applied (the newest wins)",
        },
        **errors.responses(*SESSION_ERRORS),
    },
)
async def set_control(
    state: StateDep, session: SessionDep, body: ControlInput
) -> ControlSet | JSONResponse:
    """Steer: the root's ground velocity [x, z] (units/s) and facing, answered from the frame
    the reply names; {"velocity": null} hands the motion back to the model (steering.py). The
    WebSocket's "control" message does the same without a round trip. Within 1/TEDI_CONTROL_RATE
    s of the previous command it waits for its slot (ratelimit.py); a newer command arriving
    meanwhile replaces it, and it is answered 202 `superseded`, never applied."""
    state.metrics.control_messages.inc()
    sampler = state.engine.samplers[session.s]
    rate = state.settings.control_rate
    try:  # refused before it waits for its slot, as on the WebSocket
        sampler.steering.check(body.velocity, body.facing)
    except ValueError as err:
        raise ApiError(422, str(err)) from err
    due, dropped = session.commands.submit(body, time.monotonic(), rate)
    if dropped:  # an older pending command, never applied
        state.metrics.controls_dropped.inc()

    def turn() -> ControlSet | ratelimit.Claim:
        claim = session.commands.claim(body, time.monotonic(), rate)
        return steering.apply(session, sampler, body) if claim == "apply" else claim

    while True:
        if due > 0:
            await asyncio.sleep(due + ratelimit.WAKE_SLACK_S)
        out = await state.run_on(session, turn)
        if isinstance(out, ControlSet):
            state.metrics.controls_applied.inc()
            return out
        if out == "superseded":
            superseded = ControlSuperseded(velocity=_pair(body.velocity), facing=_pair(body.facing))
            return JSONResponse(superseded.model_dump(), status_code=202)
        due = session.commands.due_in(time.monotonic(), rate)


def guide_out(record: GuideRecord, session: Session) -> GuideOut:
    return GuideOut(
        id=record.id,
        name=record.name,
        start=record.start,
        last=record.stop - 1,
        state=record.state(session.next_seq),
    )


def _pair(value: tuple[float, float] | None) -> list[float] | None:
    return None if value is None else list(value)


def _too_late(err: ScheduleError, session: Session) -> ApiError:
    """409 for a guide or trajectory the controller refused, with the earliest seq it takes."""
    earliest = session.offset + err.earliest_frame
    return ApiError(409, session.in_seq(str(err)), earliest_frame=earliest)
