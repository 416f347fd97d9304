"""The frame stream of a session over one WebSocket (docs/protocol.md, "Stream").

    WS /sessions/{id}/stream?token=T&format=msgpack|json&positions=false&pace=realtime|fast
                            &resume=SEQ&units=cm|m&quaternion=wxyz|xyzw&rig=NAME|session

The server sends a "hello" message, then one "frame" message per frame in seq order, with no
gap: from `resume + 1` when given (the last seq the client saw; after a crash it may be past
the frames a recovered session has regenerated so far: `start_of`), else from the session's
next frame. `pace=realtime` sends each frame at its stream time against the wall clock (a client
that falls behind gets the late frames at once); `pace=fast` sends as fast as the client reads.
`units` and `quaternion` convert the frames from the model's conventions (conventions.py);
`rig` sends them on a built-in rig or the session's uploaded one (rigs.py).
Generation follows the leading client (session.py), so a slow reader makes its session wait
and loses nothing. Close codes are CLOSE_* below.

The client may send text messages: `{"type": "control", ...}` steers the session (steering.py;
the newest one received is applied before the engine's next step, at most TEDI_CONTROL_RATE a
second: ratelimit.py); a refused one is answered with an "error" message in the stream's
format, and the stream goes on. Other messages are read and ignored.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

from fastapi import WebSocket, WebSocketDisconnect

from tedi_server import ratelimit, steering
from tedi_server.conventions import WireConventions, parse_conventions
from tedi_server.frames import WireFormat, encode
from tedi_server.rigs import SESSION, StreamRig
from tedi_server.session import Session

if TYPE_CHECKING:
    from tedi_server.state import ServerState

CLOSE_GOING_AWAY = 1001  # the session was deleted or expired (uvicorn sends 1012 at shutdown)
CLOSE_ENGINE_FAILURE = 1011  # the engine failed on this session (Session.error) and closed it
CLOSE_MOVED = 1012  # the session moved to another replica (drain.py): reconnect with resume
CLOSE_TOO_SLOW = 4008  # the client fell further behind than TEDI_MAX_LAG_S; resume to go on
CLOSE_UNAUTHORIZED = 4401  # no token
CLOSE_FORBIDDEN = 4403  # wrong token
CLOSE_NOT_FOUND = 4404  # unknown session
CLOSE_GONE = 4410  # the resume seq has left the history (the reason says the oldest kept)
CLOSE_INVALID = 4422  # a bad query parameter (the reason says which)
CLOSE_FULL = 4429  # the session has TEDI_MAX_CLIENTS_PER_SESSION watchers already


@dataclass(frozen=True)
class Wire:
    """What one client asked its frames to look like."""

    format: WireFormat
    positions: bool  # send every joint's global position too
    conventions: WireConventions  # units and quaternion order
    rig: StreamRig | None = None  # the rig frames are retargeted onto; None: the model's own

    @property
    def scale(self) -> float:
        """Model units to wire units (an uploaded rig's frames keep the rig's own units)."""
        return self.conventions.scale if self.rig is None or self.rig.model_units else 1.0


BATCH = 64  # frames taken from the ring per wake-up
OUTBOX = 16  # answers to client messages waiting for the sender at most
BOOLEANS = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}


async def serve_stream(
    ws: WebSocket,
    state: ServerState,
    session_id: str,
    token: str | None,
    fmt_arg: str,
    positions_arg: str,
    pace: str,
    resume_arg: str | None,
    units: str | None = None,
    quaternion: str = "wxyz",
    rig_arg: str | None = None,
) -> None:
    await ws.accept()
    session = state.engine.sessions.get(session_id)
    if session is None:
        await ws.close(CLOSE_NOT_FOUND, f"unknown session {session_id}")
        return
    if token is None:
        await ws.close(CLOSE_UNAUTHORIZED, "missing token (?token= or Authorization: Bearer)")
        return
    if not state.token_ok(session, token):
        await ws.close(CLOSE_FORBIDDEN, "wrong token for this session")
        return
    if fmt_arg not in ("msgpack", "json") or pace not in ("realtime", "fast"):
        await ws.close(CLOSE_INVALID, "format must be msgpack or json, pace realtime or fast")
        return
    if positions_arg.lower() not in BOOLEANS:
        await ws.close(CLOSE_INVALID, "positions must be true or false")
        return
    positions = BOOLEANS[positions_arg.lower()]
    try:
        wire = parse_conventions(units, quaternion, state.units)
    except ValueError as err:
        await ws.close(CLOSE_INVALID, str(err))
        return
    try:
        rig = _stream_rig(state, session, rig_arg, units)
    except ValueError as err:
        await ws.close(CLOSE_INVALID, str(err)[:120])
        return
    try:
        resume = None if resume_arg is None else int(resume_arg)
    except ValueError:
        await ws.close(CLOSE_INVALID, "resume must be an integer: the last seq received")
        return
    if len(session.clients) >= state.settings.max_clients_per_session:
        await ws.close(CLOSE_FULL, f"{len(session.clients)} clients watch this session already")
        return
    fmt: WireFormat = "msgpack" if fmt_arg == "msgpack" else "json"
    # No engine lock here: the event loop would wait out a whole tick for it (a forward pass,
    # tens of ms), and every other request and stream with it. None is needed: the ring only
    # grows at its end (and drops its oldest frames), next_seq only grows, and each is read
    # once, so the first seq chosen is the one a client connecting a moment earlier would get.
    window = max(1, math.floor(state.settings.max_lag_s * session.fps))
    start = start_of(session, resume, state.recovered.get(session.id), window)
    if isinstance(start, str):
        await ws.close(CLOSE_GONE, start)
        return
    client = session.add_client(start.cursor, pace == "realtime")
    state.metrics.clients.inc()
    state.engine.wake()
    outbox: asyncio.Queue[dict[str, object]] = asyncio.Queue(maxsize=OUTBOX)
    sender = asyncio.create_task(
        _send_frames(ws, state, session, client, Wire(fmt, positions, wire, rig), start, outbox)
    )
    reader = asyncio.create_task(_read_incoming(ws, state, session, outbox))
    watchdog = asyncio.create_task(_watch_lag(state, session, client))
    tasks = (sender, reader, watchdog)
    try:
        done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        if watchdog in done and (why := watchdog.result()) is not None:
            sender.cancel()  # it may be stuck on a full socket: close over it, or drop it
            state.metrics.slow_clients.inc()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(ws.close(CLOSE_TOO_SLOW, why), timeout=1.0)
    finally:
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        session.remove_client(client)
        state.metrics.clients.dec()
        state.engine.wake()


async def _send_frames(
    ws: WebSocket,
    state: ServerState,
    session: Session,
    client: int,
    out: Wire,
    start: Start,
    outbox: asyncio.Queue[dict[str, object]],
) -> None:
    realtime, fmt, cursor = session.clients[client].realtime, out.format, start.cursor
    await _send(ws, encode(_hello(state, session, start, out), fmt))
    # Pacing: frames before the live point (a resume's backlog) go at once; from there on each
    # frame goes at its stream time, counted from when the client reached the live point.
    live = session.live_seq()
    clock_start: float | None = None
    while True:
        while not outbox.empty():  # answers to the client's own messages go first
            await _send(ws, encode(outbox.get_nowait(), fmt))
        changed = session.changed()
        frames = session.frames_from(cursor, BATCH)
        if not frames:
            if session.closed and session.id in state.moved:
                why = f"session moved to another replica: reconnect with resume={cursor - 1}"
                await ws.close(CLOSE_MOVED, why)
                return
            if session.closed and session.error is not None:
                await ws.close(CLOSE_ENGINE_FAILURE, f"engine failure: {session.error}"[:120])
                return
            if session.closed:
                await ws.close(CLOSE_GOING_AWAY, "session closed")
                return
            state.engine.wake()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(changed.wait(), timeout=1.0)
            continue
        messages = (
            out.rig.messages(frames, out.positions, out.scale, out.conventions.xyzw)
            if out.rig is not None
            else None
        )
        for i, frame in enumerate(frames):
            if realtime and frame.seq >= live:
                if clock_start is None:
                    clock_start = time.monotonic() - (frame.seq - live) / session.fps
                delay = clock_start + (frame.seq - live) / session.fps - time.monotonic()
                if delay > 0:
                    await asyncio.sleep(delay)
            message = (
                frame.message(out.positions, out.conventions) if messages is None else messages[i]
            )
            await _send(ws, encode(message, fmt))
            cursor = frame.seq + 1
            session.clients[client].cursor = cursor
            session.sent_seq = max(session.sent_seq, cursor)
            state.metrics.frames_sent.inc()
            state.engine.wake()


@dataclass(frozen=True)
class Start:
    """Where a connection's frames begin, and what a resume after a crash cost."""

    cursor: int  # the seq of the first frame it sends
    regenerated: int = 0  # frames from the recovered snapshot's next_seq to `resume`, made again
    lost: int = 0  # frames from `resume + 1` on that are no longer kept, never to be sent


def start_of(
    session: Session, resume: int | None, recovered: int | None, window: int
) -> Start | str:
    """The start of a new connection, or why its `resume` is refused (close 4410).

    `recovered`: the next_seq of the snapshot the session was restored from after its
    replica died (recovery.py), or None. A resume at most `window` frames past it names a
    frame of the dead replica's time, which may be past the frames regenerated so far: the
    connection starts there all the same, and the engine generates up to it (the client's
    cursor leads the generation) without sending the frames between, which the client has.
    Such a resume is not refused for its age either: frames no longer kept count as lost."""
    if resume is None:
        return Start(session.live_seq())
    cursor, oldest, upcoming = resume + 1, session.oldest_seq(), session.next_seq
    if recovered is not None and cursor <= recovered + window:
        if cursor < oldest:
            return Start(oldest, lost=oldest - cursor)
        return Start(cursor, regenerated=max(0, cursor - recovered))
    if cursor < oldest:
        return f"frame {cursor} is no longer kept (oldest {oldest})"
    if cursor > upcoming:
        return f"frame {cursor} was never generated (next {upcoming})"
    return Start(cursor)


async def _watch_lag(state: ServerState, session: Session, client: int) -> str | None:
    """Returns a close reason once the client is further behind than TEDI_MAX_LAG_S."""
    max_lag = max(1, math.floor(state.settings.max_lag_s * session.fps))
    while True:
        await asyncio.sleep(0.25)
        watcher = session.clients.get(client)
        if watcher is None or session.closed:
            continue  # the sender ends the stream (and sends its close) when the session ends
        lag = session.next_seq - watcher.cursor
        if lag > max_lag:
            return (
                f"fell {lag} frames behind (limit {max_lag}); "
                f"reconnect with resume={watcher.cursor - 1}"
            )


async def _read_incoming(
    ws: WebSocket, state: ServerState, session: Session, outbox: asyncio.Queue[dict[str, object]]
) -> None:
    """Read client messages, so a disconnect is noticed: take control messages (the newest
    wins), ignore the rest, refuse oversize ones."""
    limit = state.settings.max_message_bytes
    steering_of = state.engine.samplers[session.s].steering
    try:
        while True:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                return
            size = len(message.get("bytes") or b"") + len((message.get("text") or "").encode())
            if size > limit:
                await ws.close(1009, f"message over {limit} bytes")
                return
            data = steering.decode_text(message.get("text") or "")
            if data is None or data.get("type") != "control":
                continue
            state.metrics.control_messages.inc()
            try:
                command = steering.parse_message(data)
                steering_of.check(command.velocity, command.facing)
            except ValueError as err:
                if not outbox.full():  # a flood of bad messages is answered in part
                    outbox.put_nowait({"type": "error", "for": "control", "message": str(err)})
                continue
            session.touch()
            dropped, wake = session.commands.offer(command)
            if dropped:  # the one it replaced was never applied
                state.metrics.controls_dropped.inc()
            if wake:  # the engine applies it at the tick when it is due
                due = session.commands.due_in(time.monotonic(), state.settings.control_rate)
                ratelimit.wake_when_due(state.engine.wake, due)
    except (WebSocketDisconnect, RuntimeError):
        return


async def _send(ws: WebSocket, data: bytes | str) -> None:
    if isinstance(data, bytes):
        await ws.send_bytes(data)
    else:
        await ws.send_text(data)


def _stream_rig(
    state: ServerState, session: Session, name: str | None, units: str | None
) -> StreamRig | None:
    """The rig a stream asked for; ValueError says what is wrong with the ask."""
    if name is None:
        return None
    if name != SESSION:
        return state.rigs.named(name)
    if session.rig is None:
        raise ValueError(f"rig=session: no rig uploaded (PUT /sessions/{session.id}/rig)")
    if units is not None:
        raise ValueError("an uploaded rig's frames are in the rig's own units: drop units=")
    return session.rig


def _hello(state: ServerState, session: Session, start: Start, out: Wire) -> dict[str, object]:
    hello = {
        "type": "hello",
        "session": session.id,
        "fps": session.fps,
        "frames_per_step": session.s,
        "next_seq": start.cursor,
        "regenerated": start.regenerated,
        "lost": start.lost,
        "format": out.format,
        "positions": out.positions,
        "units": out.conventions.units,
        "quaternion": out.conventions.quaternion,
        "model_hash": state.model_hash,
        "protocol": 1,
    }
    if out.rig is not None:
        hello["rig"] = out.rig.describe(out.scale)
        if not out.rig.model_units:
            hello["units"] = "rig"
    return hello
