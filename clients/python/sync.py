"""The blocking client, for code without an event loop (game tools, scripts, notebooks).

    with Client("http://127.0.0.1:8000") as client:
        session = client.create_session(seed=42)
        for frame in session.frames(pace="fast", count=300):
            print(frame.seq, frame.root)

It is the asynchronous client (client.py) run on an event loop in a thread of its own, so both
behave the same, and the WebSocket keeps answering the server's pings between two reads.
"""

from __future__ import annotations

import asyncio
import os
import threading
from collections.abc import Coroutine, Iterator, Mapping, Sequence
from types import TracebackType
from typing import Any, TypeVar

from tedi_client.client import DEFAULT_URL, AsyncClient, AsyncSession
from tedi_client.frames import ErrorMessage, Frame, Hello, WireFormat
from tedi_client.inputs import KEEP, Clip, GroundVector, LabelArg, Trajectory, Transition
from tedi_client.records import (
    ClipInfo,
    ControlInfo,
    ControlSet,
    Guide,
    LabelSet,
    ModelLabels,
    PrimerSet,
    SessionInfo,
    SessionStatus,
    Skeleton,
    TrajectorySpan,
)
from tedi_client.retarget import TargetRig
from tedi_client.stream import FrameStream, Pace

T = TypeVar("T")


class _LoopThread:
    """An event loop running in a daemon thread; `run` waits for a coroutine on it."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._main, name="tedi-client", daemon=True)
        self._thread.start()

    def _main(self) -> None:
        asyncio.set_event_loop(self.loop)
        self.loop.run_forever()
        tasks = asyncio.all_tasks(self.loop)
        for task in tasks:
            task.cancel()
        self.loop.run_until_complete(asyncio.gather(*tasks, return_exceptions=True))
        self.loop.run_until_complete(self.loop.shutdown_asyncgens())
        self.loop.close()

    def run(self, coro: Coroutine[Any, Any, T]) -> T:
        if threading.current_thread() is self._thread:
            coro.close()
            raise RuntimeError("the blocking client cannot be called from its own loop")
        future = asyncio.run_coroutine_threadsafe(coro, self.loop)
        try:
            return future.result()
        except BaseException:  # Ctrl-C included: stop the work in the loop too
            future.cancel()
            raise

    def close(self) -> None:
        if self._thread.is_alive():
            self.loop.call_soon_threadsafe(self.loop.stop)
            self._thread.join()


class Client:
    """One server, blocking. Methods are those of AsyncClient (see there)."""

    def __init__(
        self, url: str = DEFAULT_URL, *, api_key: str | None = None, timeout_s: float = 30.0
    ) -> None:
        self._loop = _LoopThread()
        try:
            self.aio = self._loop.run(_make_client(url, api_key, timeout_s))  # the async client
        except BaseException:
            self._loop.close()
            raise

    @property
    def url(self) -> str:
        return self.aio.url

    def __enter__(self) -> Client:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Close the connections and stop the client's thread."""
        if self._loop.loop.is_running():
            self._loop.run(self.aio.aclose())
        self._loop.close()

    def skeleton(self) -> Skeleton:
        return self._loop.run(self.aio.skeleton())

    def clips(self) -> list[ClipInfo]:
        return self._loop.run(self.aio.clips())

    def health(self) -> dict[str, Any]:
        return self._loop.run(self.aio.health())

    def labels(self) -> ModelLabels:
        return self._loop.run(self.aio.labels())

    def control_info(self) -> ControlInfo:
        return self._loop.run(self.aio.control_info())

    def create_session(
        self,
        *,
        seed: int | None = None,
        frames_per_step: int = 1,
        primer: Clip | None = None,
        action: str | None = None,
        style: str | None = None,
        guidance: float | None = None,
    ) -> Session:
        coro = self.aio.create_session(
            seed=seed,
            frames_per_step=frames_per_step,
            primer=primer,
            action=action,
            style=style,
            guidance=guidance,
        )
        return Session(self._loop, self._loop.run(coro))

    def restore_session(self, snapshot: dict[str, Any]) -> Session:
        return Session(self._loop, self._loop.run(self.aio.restore_session(snapshot)))

    def session(self, session_id: str, token: str) -> Session:
        return Session(self._loop, self.aio.session(session_id, token))


class Session:
    """One session, blocking. Methods are those of AsyncSession (see there)."""

    def __init__(self, loop: _LoopThread, aio: AsyncSession) -> None:
        self._loop = loop
        self.aio = aio  # the async session

    def __repr__(self) -> str:
        return f"Session(id={self.id!r}, url={self.aio.client.url!r})"

    @property
    def id(self) -> str:
        return self.aio.id

    @property
    def token(self) -> str:
        return self.aio.token

    @property
    def info(self) -> SessionInfo | None:
        return self.aio.info

    def status(self) -> SessionStatus:
        return self._loop.run(self.aio.status())

    def delete(self) -> None:
        self._loop.run(self.aio.delete())

    def snapshot(self) -> dict[str, Any]:
        return self._loop.run(self.aio.snapshot())

    def set_primer(self, clip: Clip) -> PrimerSet:
        return self._loop.run(self.aio.set_primer(clip))

    def add_guide(
        self, clip: Clip, frame: int, *, turn: bool = False, heading: float = 0.0
    ) -> Guide:
        return self._loop.run(self.aio.add_guide(clip, frame, turn=turn, heading=heading))

    def guides(self) -> list[Guide]:
        return self._loop.run(self.aio.guides())

    def cancel_guide(self, guide_id: int) -> Guide:
        return self._loop.run(self.aio.cancel_guide(guide_id))

    def set_trajectory(self, trajectory: Trajectory) -> TrajectorySpan:
        return self._loop.run(self.aio.set_trajectory(trajectory))

    def set_labels(
        self,
        *,
        action: LabelArg = KEEP,
        style: LabelArg = KEEP,
        guidance: float | None = None,
        frame: int | None = None,
        transition: Transition = "quick",
    ) -> LabelSet:
        coro = self.aio.set_labels(
            action=action, style=style, guidance=guidance, frame=frame, transition=transition
        )
        return self._loop.run(coro)

    def steer(
        self, velocity: GroundVector | None, facing: GroundVector | None = None
    ) -> ControlSet:
        return self._loop.run(self.aio.steer(velocity, facing))

    def frames(
        self,
        *,
        pace: Pace = "realtime",
        positions: bool = False,
        format: WireFormat = "msgpack",
        resume: int | None = None,
        count: int | None = None,
        max_retries: int = 5,
        retry_delay_s: float = 0.25,
        rig: str | None = None,
    ) -> FrameIterator:
        stream = self.aio.frames(
            pace=pace,
            positions=positions,
            format=format,
            resume=resume,
            count=count,
            max_retries=max_retries,
            retry_delay_s=retry_delay_s,
            rig=rig,
        )
        return FrameIterator(self._loop, stream)

    def record(
        self,
        path: str | os.PathLike[str],
        count: int,
        *,
        pace: Pace = "fast",
        rig: str | TargetRig | None = None,
        names: Mapping[str, str] | None = None,
    ) -> Sequence[Frame]:
        return self._loop.run(self.aio.record(path, count, pace=pace, rig=rig, names=names))

    def upload_rig(
        self, rig: TargetRig, names: str | Mapping[str, str] | None = None
    ) -> dict[str, Any]:
        return self._loop.run(self.aio.upload_rig(rig, names))


class FrameIterator:
    """A session's frames, blocking: an iterator and a context manager that closes it."""

    def __init__(self, loop: _LoopThread, stream: FrameStream) -> None:
        self._loop = loop
        self.stream = stream  # the async stream: hello, reconnects
        self._next_seq: int | None = None

    @property
    def next_seq(self) -> int | None:
        """The seq after the last frame returned here; the stream's first before that.

        Resume from it after an interruption: a frame on its way when Ctrl-C came is not
        counted as seen (the stream itself may have taken it).
        """
        return self._next_seq if self._next_seq is not None else self.stream.start_seq

    @property
    def hello(self) -> Hello | None:
        return self.stream.hello

    @property
    def reconnects(self) -> int:
        return self.stream.reconnects

    @property
    def last_error(self) -> ErrorMessage | None:
        """The latest error message of the server on this stream (a refused command)."""
        return self.stream.last_error

    def steer(self, velocity: GroundVector | None, facing: GroundVector | None = None) -> None:
        """Send a live command on the stream (FrameStream.steer): no answer, newest wins."""
        self._loop.run(self.stream.steer(velocity, facing))

    def __iter__(self) -> Iterator[Frame]:
        return self

    def __next__(self) -> Frame:
        frame = self._loop.run(_next(self.stream))
        if frame is None:
            raise StopIteration
        self._next_seq = frame.seq + 1
        return frame

    def close(self) -> None:
        self._loop.run(self.stream.aclose())

    def __enter__(self) -> FrameIterator:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()


async def _make_client(url: str, api_key: str | None, timeout_s: float) -> AsyncClient:
    return AsyncClient(url, api_key=api_key, timeout_s=timeout_s)  # httpx binds to this loop


async def _next(stream: FrameStream) -> Frame | None:
    """The next frame, None at the end (StopAsyncIteration cannot cross into the caller)."""
    try:
        return await stream.__anext__()
    except StopAsyncIteration:
        return None
