"""The frames of one session, gap-free and duplicate-free across dropped connections.

A `FrameStream` opens `WS /sessions/{id}/stream`, reads the hello and yields one `Frame` per
frame message, in seq order. It remembers the next seq it needs; when the connection drops it
reconnects with `resume=<last seq seen>` and the server goes on from the next frame
(docs/protocol.md, "Reconnect and resume"). What happens on each way a connection ends:

| how it ended                                                          | what the stream does |
|-----------------------------------------------------------------------|----------------------|
| no close frame (network failure), 1006                                | reconnect and resume |
| 1012: the server restarts, or the session moved to another replica    | reconnect and resume |
| 1013, 1014: a proxy's "try again later" and "bad gateway"             | reconnect and resume |
| 4008: this watcher fell too far behind another one                    | reconnect and resume |
| a connection attempt refused, timed out or answered with HTTP         | try again            |
| 1000, 1001: the session was deleted or expired                        | the iteration stops  |
| any other code: final (1011: the engine failed and the session is     | raise StreamClosed   |
| gone; 4401, 4403, 4404, 4410, 4422, 4429, 1009, ...)                  | at once              |

These are the close codes docs/protocol.md calls transient; StreamClosed carries the final
one's `code` and `reason`. Failures in a row (no frame received in between) are bounded: past
`max_retries` the stream raises StreamLost, which carries the last close's `code` and
`reason` too (None where the last attempt could not connect). The wait before retry n (from
0) is drawn with full jitter, `uniform(0, min(max_delay_s, retry_delay_s * 2 ** n))`, so that
the clients of a restarted server do not all come back at the same instant; the generator is
`StreamOptions.rng` (a seeded `random.Random` makes the waits repeatable).

Live steering rides on the same connection: `steer` sends a "control" text message (newest
wins, at most 30 a second; one given while disconnected goes out right after the next hello).
An error message the server sends back (a command it refused) does not stop the frames: it is
kept in `last_error` and logged as a warning.
"""

from __future__ import annotations

import asyncio
import json
import logging
import random
import time
from collections.abc import AsyncGenerator
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Literal
from urllib.parse import urlencode

from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed, InvalidHandshake

from tedi_client.errors import StreamClosed, StreamError, StreamLost
from tedi_client.frames import ErrorMessage, Frame, Hello, WireFormat, decode_message
from tedi_client.inputs import GroundVector, control_body

log = logging.getLogger(__name__)

Pace = Literal["realtime", "fast"]

RETRY_CODES = frozenset({1006, 1012, 1013, 1014, 4008})  # transient (docs/protocol.md)
END_CODES = frozenset({1000, 1001})
MAX_MESSAGE_BYTES = 4 * 1024 * 1024  # a frame is under 1 kB on the bundled model
CONTROL_INTERVAL_S = 1 / 30  # between two control messages (the server takes up to 60 a second)


@dataclass(frozen=True)
class StreamOptions:
    pace: Pace = "realtime"  # "realtime": at 30 frames/s; "fast": as fast as generated and read
    positions: bool = False  # also receive global joint positions
    format: WireFormat = "msgpack"
    max_retries: int = 5  # reconnection attempts in a row before giving up
    retry_delay_s: float = 0.25  # the first retry's longest wait, doubled for each next one
    open_timeout_s: float = 10.0  # per connection attempt
    max_delay_s: float = 5.0  # the longest wait before a retry
    rng: random.Random | None = field(default=None, compare=False)  # None: a fresh one
    rig: str | None = None  # frames on a rig: "vrm", "mixamo", "ue5", "session" (uploaded)

    def __post_init__(self) -> None:
        if self.pace not in ("realtime", "fast"):
            raise ValueError(f"pace must be 'realtime' or 'fast', got {self.pace!r}")
        if self.format not in ("msgpack", "json"):
            raise ValueError(f"format must be 'msgpack' or 'json', got {self.format!r}")
        if self.max_retries < 0 or self.retry_delay_s < 0 or self.max_delay_s < 0:
            raise ValueError("max_retries, retry_delay_s and max_delay_s must not be negative")


def retry_delay(attempt: int, options: StreamOptions, rng: random.Random) -> float:
    """Seconds to wait before retry `attempt` (0 for the first): full jitter, a uniform draw
    up to the exponential bound, so that many clients spread their reconnections out."""
    bound = min(options.max_delay_s, options.retry_delay_s * 2.0 ** min(attempt, 64))
    return rng.uniform(0.0, bound)


class FrameStream:
    """An async iterator of a session's frames (and an async context manager that closes it).

    `resume`: the last seq already seen (the stream starts at resume + 1); None starts where
    the server says (frame 0 for a new session's first watcher). `count`: stop after that
    many frames; None runs until the session ends.
    """

    def __init__(
        self,
        url: str,
        token: str,
        options: StreamOptions,
        resume: int | None = None,
        count: int | None = None,
    ) -> None:
        if count is not None and count < 0:
            raise ValueError(f"count must not be negative, got {count}")
        self.url = url
        self.options = options
        start = None if resume is None else resume + 1
        self.start_seq: int | None = start  # the first seq (else the first hello's next_seq)
        self.next_seq: int | None = start  # after the last frame returned; start_seq before
        self._expect: int | None = start  # the seq needed next from the server
        self.hello: Hello | None = None  # the latest connection's hello
        self.reconnects = 0  # reconnection attempts so far
        self.last_error: ErrorMessage | None = None  # the latest error message received
        self._token = token
        self._ws: ClientConnection | None = None  # the connection, from its hello on
        self._control: str | None = None  # a control message not sent yet
        self._control_sent = -CONTROL_INTERVAL_S  # time.monotonic() of the last one sent
        self._flusher: asyncio.Task[None] | None = None  # sends a held-back control message
        self._left = count
        self._rng = options.rng or random.Random()
        self._frames = self._run()
        self._step: asyncio.Future[Frame] | None = None

    def __aiter__(self) -> FrameStream:
        return self

    async def __anext__(self) -> Frame:
        """The next frame. Cancelling the wait (a timeout) loses nothing: the next call gets it.

        Each step of the generator runs as a task of its own, shielded from the caller's
        cancellation, because a cancellation inside an async generator would end it.
        """
        if self._step is None:
            self._step = asyncio.ensure_future(self._frames.__anext__())
        step = self._step
        try:
            frame = await asyncio.shield(step)
        except asyncio.CancelledError:
            if step.cancelled():  # by aclose(), not only the caller's wait
                self._step = None
            raise
        except BaseException:
            self._step = None
            raise
        self._step = None
        self.next_seq = frame.seq + 1
        return frame

    async def steer(
        self, velocity: GroundVector | None, facing: GroundVector | None = None
    ) -> None:
        """Send a live command over the stream: the root's ground velocity [x, z] in units per
        second and the direction [x, z] the body faces (None: where it goes); both None hands
        the motion back to the model. The server gives no answer; one it refuses comes back as
        `last_error`. Newest wins: a command waits while the previous one is under 1/30 s old,
        or while the stream is disconnected (it goes out after the next hello), and a newer
        one replaces it; one already sent is not sent again, so a command on its way when the
        connection dropped may be lost (a stick sends the next one anyway). ValueError for
        anything but two finite numbers each.
        """
        self._control = json.dumps({"type": "control", **control_body(velocity, facing)})
        await self._send_control()

    async def _send_control(self) -> None:
        """Send the waiting control message if connected and the rate allows; else leave it
        to a timer (too soon) or to the next connection."""
        ws = self._ws
        if self._control is None or ws is None:
            return
        wait = self._control_sent + CONTROL_INTERVAL_S - time.monotonic()
        if wait > 0:
            if self._flusher is None or self._flusher.done():
                self._flusher = asyncio.ensure_future(self._send_control_after(wait))
            return
        message, self._control = self._control, None
        self._control_sent = time.monotonic()
        try:
            await ws.send(message)
        except ConnectionClosed:  # it goes on the next connection, unless a newer one does
            if self._control is None:
                self._control = message

    async def _send_control_after(self, delay_s: float) -> None:
        await asyncio.sleep(delay_s)
        await self._send_control()

    async def aclose(self) -> None:
        """Close the connection; the iteration ends."""
        if self._flusher is not None:
            self._flusher.cancel()
        step, self._step = self._step, None
        if step is not None:
            if not step.done():
                step.cancel()
                await asyncio.wait([step])
            if not step.cancelled():
                step.exception()  # retrieved, so that asyncio does not report it
        await self._frames.aclose()

    async def __aenter__(self) -> FrameStream:
        return self

    async def __aexit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        await self.aclose()

    def _wanted(self) -> bool:
        return self._left is None or self._left > 0

    async def _run(self) -> AsyncGenerator[Frame, None]:
        failures = 0
        while self._wanted():
            try:
                ws = await self._connect()
                try:
                    await self._read_hello(ws)
                    self._ws = ws
                    await self._send_control()
                    while self._wanted():
                        frame = self._accept(await ws.recv())
                        if frame is not None:
                            failures = 0
                            self._left = None if self._left is None else self._left - 1
                            yield frame
                finally:
                    self._ws = None
                    await _close(ws)
                return
            except ConnectionClosed as err:
                code = err.rcvd.code if err.rcvd is not None else 1006
                reason = err.rcvd.reason if err.rcvd is not None else "no close frame"
                if code in END_CODES:
                    return
                if code not in RETRY_CODES:
                    raise StreamClosed(code, reason) from None
                cause = f"closed with {code} {reason}".rstrip()
                closed: tuple[int, str] | None = (code, reason)
            except (OSError, TimeoutError, InvalidHandshake) as err:
                cause = f"{type(err).__name__}: {err}".rstrip(": ")
                closed = None
            failures += 1
            if failures > self.options.max_retries:
                last_code, last_reason = closed if closed is not None else (None, None)
                raise StreamLost(
                    self.options.max_retries, self._expect, cause, last_code, last_reason
                )
            self.reconnects += 1
            await asyncio.sleep(retry_delay(failures - 1, self.options, self._rng))

    def _connect(self) -> connect:
        query = {
            "format": self.options.format,
            "pace": self.options.pace,
            "positions": "true" if self.options.positions else "false",
        }
        if self._expect is not None:
            query["resume"] = str(self._expect - 1)
        if self.options.rig is not None:
            query["rig"] = self.options.rig
        return connect(
            f"{self.url}?{urlencode(query)}",
            additional_headers={"Authorization": f"Bearer {self._token}"},
            open_timeout=self.options.open_timeout_s,
            max_size=MAX_MESSAGE_BYTES,
            compression=None,  # frames are small and float-heavy: deflate costs more than it saves
        )

    async def _read_hello(self, ws: ClientConnection) -> None:
        msg = _decode(await ws.recv())
        if msg["type"] != "hello":
            raise StreamError(f"expected a hello message first, got {msg['type']!r}")
        try:
            hello = Hello.from_message(msg)
        except (KeyError, TypeError, ValueError) as err:
            raise StreamError(f"a malformed hello: {err!r}") from err
        if self._expect is not None and hello.next_seq > self._expect:
            raise StreamError(
                f"the server resumed at frame {hello.next_seq}, frame {self._expect} is missing"
            )
        self.hello = hello
        if self._expect is None:
            self._expect = hello.next_seq
        if self.start_seq is None:
            self.start_seq = self.next_seq = hello.next_seq

    def _accept(self, data: bytes | str) -> Frame | None:
        """The frame in `data` if it is the next one; None for a repeat or another message."""
        received = time.monotonic()
        msg = _decode(data)
        if msg["type"] == "error":
            self.last_error = ErrorMessage.from_message(msg, received)
            log.warning(
                "the server refused a %s message: %s",
                self.last_error.about or "client",
                self.last_error.message,
            )
            return None
        if msg["type"] != "frame":
            return None  # a later protocol may add message types
        seq = msg.get("seq")
        if not isinstance(seq, int):
            raise StreamError(f"a frame message without a whole seq: {seq!r}")
        assert self._expect is not None  # set by the hello
        if seq < self._expect:
            return None
        if seq > self._expect:
            raise StreamError(f"frame {seq} arrived where frame {self._expect} was expected")
        try:
            frame = Frame.from_message(msg, received)
        except (KeyError, TypeError, ValueError) as err:
            raise StreamError(f"a malformed frame {seq}: {err!r}") from err
        self._expect = seq + 1
        return frame


async def _close(ws: ClientConnection) -> None:
    """Close the connection, reading on meanwhile.

    websockets stops reading the socket while its queue of unread messages is full, so a
    plain close() with frames still arriving waits for the server's close frame until
    close_timeout; reading and dropping the frames lets the close frame through at once.
    """
    closing = asyncio.ensure_future(ws.close())

    def abort_if_failed(done: asyncio.Future[None]) -> None:
        if done.cancelled() or done.exception() is not None:
            ws.transport.abort()  # so the loop below ends: recv() raises ConnectionClosed

    closing.add_done_callback(abort_if_failed)
    try:
        while True:
            await ws.recv()
    except ConnectionClosed:
        pass
    finally:
        await closing


def _decode(data: bytes | str) -> dict[str, Any]:
    try:
        return decode_message(data)
    except ValueError as err:  # msgpack's and json's errors are ValueErrors
        raise StreamError(f"a malformed stream message: {err}") from err
