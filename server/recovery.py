"""Crash recovery: every live session on disk, continued by another replica when its own dies.

With TEDI_STATE_DIR set, each replica keeps, for every session it holds, the session's file in
that directory (statedir.py) and the file's lock, and once every `interval_s` (1 s):

1. writes the snapshot of each session that changed since its last write (new frames, or a
   request or client touched it), at most once per `interval_s` per session: the snapshot
   (snapshot.py, with the session's recent frames, as a drain hands it over) of every session
   due is captured in one hold of the engine lock, which copies only the streams' small
   tensors, and encoded and written in this module's own thread: the engine never waits on
   the disk;
2. deletes the files of the sessions it no longer holds (deleted, expired, closed by an
   engine failure, drained to another replica, which takes the lock once it is let go);
3. scans the directory for files whose lock it can take: their replica is dead (the kernel
   released its locks) or shut down, and it restores each, under the same id and token.

A replica does 3 once when it starts, before it serves, so a restarted replica takes its
sessions back; at shutdown it writes every session once more and releases the locks without
deleting the files, so a graceful stop loses nothing. A crash loses what happened after the
last write, at most `interval_s` (plus one write) of frames, and the requests of that time
(steering, labels, guides): the new replica regenerates the frames from the snapshot, and a
client resuming past the snapshot's `next_seq` gets its next frame once the generation reaches
it (stream.py, `start_of`; docs/protocol.md, "Reconnect and resume").

A file this replica cannot restore (another model, a malformed snapshot) is left for a replica
that can and not retried here; one not written for TEDI_SESSION_TTL_S is a session that would
have expired, and is deleted.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from tedi_server import snapshot
from tedi_server.errors import ApiError
from tedi_server.session import Session
from tedi_server.statedir import StateDir

if TYPE_CHECKING:
    from tedi_server.state import ServerState

log = logging.getLogger("tedi_server.recovery")
FORMAT = "tedi-stream-recovery/1"
INTERVAL_S = 1.0  # between two writes of a session, and between two scans of the directory
T = TypeVar("T")

Mark = tuple[int, float]  # (next_seq, last_active): a session whose mark moved has changed


@dataclass
class Owned:
    """A session whose lock this replica holds."""

    fd: int  # the lock file's descriptor (statedir.py)
    mark: Mark | None = None  # the session's mark at its last write; None: not written yet
    written_at: float = float("-inf")  # time.monotonic() of its last write
    failing: bool = False  # its last write failed (logged once)


@dataclass(frozen=True)
class Claim:
    """A file this replica locked to restore."""

    session_id: str
    fd: int
    token: str
    snapshot: dict[str, Any]
    age_s: float  # since it was written


class Recovery:
    """One replica's side of crash recovery (the module's docstring): started and stopped by
    the app's lifespan, one cycle at a time, its file work in its own thread."""

    def __init__(self, state: ServerState, root: Path, interval_s: float | None = None) -> None:
        self.state = state
        self.dir = StateDir(root)
        self.interval_s = INTERVAL_S if interval_s is None else interval_s
        self.owned: dict[str, Owned] = {}  # by its thread, and by the loop between two calls
        self.refused: set[str] = set()  # files this replica cannot restore (logged once)
        self.writes = 0  # snapshots written
        self._thread = ThreadPoolExecutor(1, thread_name_prefix="tedi-recovery")
        self._task: asyncio.Task[None] | None = None

    # -- life cycle (the app's lifespan) ------------------------------------------------------
    async def start(self) -> None:
        """Restore the sessions the directory holds whose locks are free, then run."""
        await self.adopt()
        self._task = asyncio.create_task(self._run())

    async def stop(self) -> None:
        """Write every session once more and release the locks, keeping the files."""
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
        await self._call(lambda: self._save(final=True))
        for owned in self.owned.values():
            self.dir.release(owned.fd)
        self.owned.clear()
        self._thread.shutdown(wait=True)

    async def _run(self) -> None:
        while True:
            await asyncio.sleep(self.interval_s)
            try:
                await self.cycle()
            except Exception:  # the folder gone, say: recovery must not end for good
                log.exception("crash recovery: a cycle failed")

    async def cycle(self) -> None:
        """One round: write what changed, forget what left, adopt what is free."""
        await self._call(self._save)
        await self.adopt()

    def _call(self, fn: Callable[[], T]) -> asyncio.Future[T]:
        return asyncio.get_running_loop().run_in_executor(self._thread, fn)

    # -- writing (this module's thread) -------------------------------------------------------
    def _save(self, final: bool = False) -> None:
        """Forget the sessions gone from here, then write those due (`final`: every one that
        changed since its last write, however recent)."""
        live = dict(self.state.engine.sessions)  # one atomic copy: the loop adds and removes
        for session_id in list(self.owned):
            if session_id not in live and session_id not in self.state.moving:
                self.dir.remove(session_id, self.owned.pop(session_id).fd)
                self.state.recovered.pop(session_id, None)
        now = time.monotonic()
        due = []
        for session_id, session in live.items():
            owned = self.owned.get(session_id) or self._own(session_id)
            if owned is None or owned.mark == _mark(session):
                continue
            if final or now - owned.written_at >= self.interval_s:
                due.append((session, owned))
        if not due:
            return
        for session, owned, captured, mark in self.state.engine.locked(lambda: self._take(due)):
            try:
                self._write(session, captured)
            except OSError as err:  # a full disk: the session goes on, unprotected, and is retried
                if not owned.failing:
                    log.warning("session %s: its snapshot cannot be written: %s", session.id, err)
                owned.failing = True
                continue
            owned.mark, owned.written_at, owned.failing = mark, time.monotonic(), False
            self.writes += 1

    def _own(self, session_id: str) -> Owned | None:
        """Take the lock of a session live here; None while another replica holds it (one
        drained here, until its old replica has let it go)."""
        fd = self.dir.lock(session_id)
        if fd is None:
            log.debug("session %s: its lock is held elsewhere; not written yet", session_id)
            return None
        self.owned[session_id] = owned = Owned(fd)
        return owned

    def _take(
        self, due: list[tuple[Session, Owned]]
    ) -> list[tuple[Session, Owned, snapshot.Capture, Mark]]:
        """Under the engine lock, taken once for all of them: each session still live here,
        captured (snapshot.capture: the stream's tensors copied, the frames as a list)."""
        engine, model = self.state.engine, self.state.model
        return [
            (session, owned, snapshot.capture(session, model), _mark(session))
            for session, owned in due
            if engine.sessions.get(session.id) is session
        ]

    def _write(self, session: Session, captured: snapshot.Capture) -> None:
        body = {
            "format": FORMAT,
            "id": session.id,
            "token": session.token,
            "snapshot": captured.with_history(),
        }
        self.dir.write(session.id, json.dumps(body, separators=(",", ":")).encode())

    # -- adopting -----------------------------------------------------------------------------
    async def adopt(self) -> list[str]:
        """Restore every file whose lock is free; the ids adopted."""
        if self.state.draining:
            return []
        adopted = []
        for claim in await self._call(self._claim):
            if await self._restore(claim):
                adopted.append(claim.session_id)
        return adopted

    def _claim(self) -> list[Claim]:
        """This module's thread: lock and read every file no live replica holds."""
        claims = []
        live = self.state.engine.sessions
        for session_id in sorted(self.dir.ids()):
            if session_id in self.owned or session_id in live or session_id in self.refused:
                continue
            fd = self.dir.lock(session_id)
            if fd is None:
                continue  # its replica is alive
            claim = self._read(session_id, fd)
            if claim is not None:
                claims.append(claim)
        return claims

    def _read(self, session_id: str, fd: int) -> Claim | None:
        raw = self.dir.read(session_id)
        if raw is None:  # a lock file left alone: a session deleted, or never written
            self.dir.remove(session_id, fd)
            return None
        age = self.dir.age_s(session_id)
        if age > self.state.settings.session_ttl_s:
            log.info("session %s: its file is %.0f s old: expired, deleted", session_id, age)
            self.dir.remove(session_id, fd)
            return None
        try:
            body = json.loads(raw)
            if body.get("format") != FORMAT or body.get("id") != session_id:
                raise ValueError(f"not a {FORMAT} file of session {session_id}")
            if not isinstance(body.get("token"), str) or not isinstance(body["snapshot"], dict):
                raise ValueError("no token or no snapshot")
        except (ValueError, KeyError, AttributeError) as err:
            self._refuse(session_id, fd, f"unreadable: {err}")
            return None
        return Claim(session_id, fd, body["token"], body["snapshot"], age)

    async def _restore(self, claim: Claim) -> bool:
        """On the loop: the claimed session into the engine (capacity allowing)."""
        state = self.state
        try:
            session = await self._call(lambda: state.restore(claim.snapshot, claim.session_id))
            session.token = claim.token
            state.check_capacity()
            state.add(session)  # on the loop, as a creation's
        except ApiError as err:
            if err.status == 429:  # no room here now: free for another replica, or later
                self.dir.release(claim.fd)
                log.warning("session %s: not adopted, at capacity", claim.session_id)
                return False
            self._refuse(claim.session_id, claim.fd, err.message)
            return False
        except Exception as err:  # a bug: the lock must not stay taken by nobody
            self._refuse(claim.session_id, claim.fd, f"{type(err).__name__}: {err}")
            return False
        except asyncio.CancelledError:  # stopped meanwhile: leave it to another replica
            self.dir.release(claim.fd)
            raise
        self.owned[claim.session_id] = Owned(claim.fd, _mark(session), time.monotonic())
        state.recovered[claim.session_id] = session.next_seq
        state.moved.discard(claim.session_id)  # it may come back to a replica it left
        log.info(
            "session %s recovered at seq %d from a snapshot %.1f s old",
            claim.session_id,
            session.next_seq,
            claim.age_s,
        )
        return True

    def _refuse(self, session_id: str, fd: int, why: str) -> None:
        log.warning("session %s: its file cannot be restored here (%s); left", session_id, why)
        self.refused.add(session_id)
        self.dir.release(fd)


def _mark(session: Session) -> Mark:
    return session.next_seq, session.last_active
