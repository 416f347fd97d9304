"""One client-facing session: a rolling stream, its schedule, its recent frames and its watchers.

Numbering. Session frames are numbered by `seq` from 0, gap-free for the session's life. The
stream inside (tedi_core.sampling.sampler.Stream) numbers its own frames from 0 too;
`offset` maps one to the other (seq = offset + stream frame). A new primer starts a new
stream at the next unused seq, so the numbering never restarts.

Threads. The engine's thread steps the stream and appends frames; the event loop reads frames
and moves client cursors. Every change to the stream, the schedule or the ring happens under
the engine's lock; cursors are plain ints written by the loop and only read by the engine.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import secrets
import time
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

from torch import Tensor

from tedi_core.sampling.footlock import FootLock
from tedi_core.sampling.inpainting import Controller, Guide, Trajectory
from tedi_core.sampling.sampler import Stream
from tedi_server.frames import Frame
from tedi_server.ratelimit import CommandSlot, TokenBucket
from tedi_server.schemas import ControlInput

if TYPE_CHECKING:
    from tedi_server.rigs import StreamRig

GuideState = Literal["scheduled", "playing", "done", "cancelled"]


@dataclass
class GuideRecord:
    id: int
    name: str
    start: int  # session seq of the guide's first frame
    stop: int  # one past its last frame
    turn: bool
    heading: float
    cancelled: bool = False

    def state(self, next_seq: int) -> GuideState:
        if self.cancelled:
            return "cancelled"
        if next_seq >= self.stop:
            return "done"
        return "playing" if next_seq > self.start else "scheduled"


@dataclass
class ClientCursor:
    """A watcher's position: the next seq it needs (it has everything before)."""

    cursor: int
    realtime: bool
    connected_at: float = field(default_factory=time.monotonic)


class Session:
    def __init__(
        self,
        session_id: str,
        seed: int,
        frames_per_step: int,
        fps: float,
        stream: Stream,
        controller: Controller,
        history_frames: int,
        primer_name: str | None = None,
        next_seq: int = 0,
        foot_lock: FootLock | None = None,
    ) -> None:
        self.id = session_id
        self.token = secrets.token_hex(20)  # hex: never starts with "-" (command lines)
        self.seed = seed
        self.s = frames_per_step
        self.fps = fps
        self.stream = stream
        self.controller = controller
        self.offset = next_seq  # seq of the stream's frame 0
        self.next_seq = next_seq  # seq of the next frame the engine will emit
        self.sent_seq = next_seq  # every frame before this has been sent to some client
        self.origin = controller.origin.clone()  # root ground position before frame next_seq
        self.primer_name = primer_name
        self.foot_lock = foot_lock  # advanced by the engine with every frame it decodes
        self.ring: deque[Frame] = deque(maxlen=history_frames)
        self.guides: dict[int, GuideRecord] = {}
        self.guide_ids = itertools.count(1)
        self.trajectory: tuple[int, int] | None = None  # (start, stop) seq of the newest one
        self.clients: dict[int, ClientCursor] = {}
        self.client_ids = itertools.count(1)
        self.created = time.time()
        self.started = time.monotonic()
        self.last_active = time.monotonic()
        self.closed = False
        self.error: str | None = None  # why the engine gave up on this session (closed too)
        self.rig: StreamRig | None = None  # uploaded with PUT /sessions/{id}/rig (rigs.py)
        self.failures = 0  # consecutive steps of this session that raised on their own
        self.in_flight = 0  # frames stepped and being decoded (engine.py), not yet appended
        self.idle_before = 0.0  # idle time before the latest request (what status reports)
        self.primed = False  # a client came and its lookahead was filled once (starting)
        self.auto_gait = True  # no action set by the client: a command's speed picks it
        self.control: tuple[ControlInput, int] | None = None  # the command in force, its seq
        # the newest live command not applied yet, and when the next may be (ratelimit.py)
        self.commands = CommandSlot()
        self.rest_calls: TokenBucket | None = None  # its REST calls' bucket, made on first use
        self._changed = asyncio.Event()

    # -- frames -----------------------------------------------------------------------------
    def wanted(self, lookahead: int) -> int:
        """The engine generates while next_seq is below this: lookahead past the leading client.

        With no client, a new stream is still warmed up to its first frame, so that the first
        client gets it at once; beyond that nothing is generated for nobody.
        """
        if self.closed:
            return self.next_seq
        if not self.clients:
            return self.offset + 1 if self.next_seq == self.offset else self.next_seq
        watchers = list(self.clients.values())  # one atomic copy: the loop adds and removes
        return max(c.cursor for c in watchers) + lookahead if watchers else self.next_seq

    def append(self, frames: list[Frame], origin: Tensor) -> None:
        """Engine thread, under the lock: new frames at next_seq.."""
        self.ring.extend(frames)
        self.next_seq += len(frames)
        self.origin = origin

    def oldest_seq(self) -> int:
        return self.ring[0].seq if self.ring else self.next_seq

    def frames_from(self, seq: int, limit: int) -> list[Frame]:
        """Up to `limit` frames starting at `seq` (which must not have left the ring)."""
        if not self.ring or seq >= self.next_seq:
            return []
        first = self.ring[0].seq
        return list(itertools.islice(self.ring, seq - first, seq - first + limit))

    # -- change notification (event loop side) ----------------------------------------------
    def changed(self) -> asyncio.Event:
        """An event set at the next change; take it before checking for frames."""
        return self._changed

    def notify(self) -> None:
        """Event loop only (the engine calls it through call_soon_threadsafe)."""
        event, self._changed = self._changed, asyncio.Event()
        event.set()

    # -- clients ----------------------------------------------------------------------------
    def add_client(self, cursor: int, realtime: bool) -> int:
        cid = next(self.client_ids)
        self.clients[cid] = ClientCursor(cursor, realtime)
        self.touch()
        return cid

    def remove_client(self, cid: int) -> None:
        self.clients.pop(cid, None)
        self.touch()

    def touch(self) -> None:
        self.idle_before = self.idle_for()
        self.last_active = time.monotonic()

    def live_seq(self) -> int:
        """Where a client that does not resume starts: the first frame no client has had."""
        return max(self.sent_seq, self.oldest_seq())

    def starting(self, within_s: float) -> bool:
        """Created less than `within_s` ago, and its first client is on the way or its lookahead
        is still filling (the engine keeps the CPU for it, engine.py "Warm pool")."""
        return not self.primed and not self.closed and time.monotonic() - self.started < within_s

    def idle_for(self) -> float:
        return 0.0 if self.clients else time.monotonic() - self.last_active

    # -- schedule ---------------------------------------------------------------------------
    def stream_frame(self, seq: int) -> int:
        return seq - self.offset

    def earliest_seq(self) -> int:
        """The first seq a guide or trajectory sent now can still reach."""
        return self.offset + self.controller.earliest_frame

    def guide_spans(self) -> list[tuple[int, int]]:
        """[start, stop) seqs of every guide not cancelled: frames the foot lock leaves alone."""
        return [(g.start, g.stop) for g in self.guides.values() if not g.cancelled]

    def pending_guides(self) -> list[GuideRecord]:
        return [
            g for g in self.guides.values() if g.state(self.next_seq) in ("scheduled", "playing")
        ]

    def schedule_guide(
        self, features: Tensor, start: int, name: str, turn: bool, heading: float
    ) -> GuideRecord:
        """Under the lock: play `features` (F, C) from seq `start`. Raises ScheduleError."""
        frame = self.stream_frame(start)
        guide = Guide(features, frame, turn=turn, heading=heading if turn else 0.0)
        self.controller.schedule_guide(guide)
        stop = start + int(features.shape[0])
        record = GuideRecord(next(self.guide_ids), name, start, stop, turn, heading)
        self.guides[record.id] = record
        return record

    def cancel_guide(self, record: GuideRecord) -> None:
        """Under the lock: unschedule a guide. Raises ScheduleError once it has started, and
        KeyError when the controller no longer holds it."""
        self.controller.cancel_guide(self.stream_frame(record.start))
        record.cancelled = True

    def set_trajectory(self, start: int, xz: Tensor, height: Tensor | None) -> None:
        """Under the lock: the root path from seq `start`, xz (F, 2) and height (F,) or None.
        Raises ScheduleError."""
        self.controller.set_trajectory(Trajectory(self.stream_frame(start), xz, height))
        self.trajectory = (start, start + int(xz.shape[0]))

    def cancel_pending(self) -> int:
        """Under the lock: cancel every guide scheduled or playing; how many there were."""
        pending = self.pending_guides()
        for g in pending:
            g.cancelled = True
        return len(pending)

    def restart(
        self, stream: Stream, controller: Controller, primer_name: str, foot_lock: FootLock | None
    ) -> None:
        """Under the lock: continue with a new stream (a new primer) from the next unused seq;
        the schedule's guides and trajectory belong to the old one."""
        self.stream, self.controller = stream, controller
        self.offset = self.next_seq
        self.origin = controller.origin.clone()
        self.primer_name = primer_name
        self.trajectory = None
        self.foot_lock = foot_lock
        self.control = None  # the old stream's command

    def in_seq(self, message: str) -> str:
        """A controller's message speaks stream frames; sessions speak seq (equal until a new
        primer)."""
        if self.offset == 0:
            return message
        return f"{message} (stream frames; add {self.offset} for session seq)"

    def lookahead(self) -> int:
        """Frames generated and not yet sent to the leading client."""
        if not self.clients:
            return 0
        return self.next_seq - max(c.cursor for c in self.clients.values())

    def __repr__(self) -> str:
        return f"Session({self.id}, seq {self.next_seq}, {len(self.clients)} clients)"


def new_session_id() -> str:
    return secrets.token_hex(8)


def history_frames(history_s: float, fps: float) -> int:
    return max(1, math.ceil(history_s * fps))
