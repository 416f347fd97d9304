"""How often one client may act: REST calls per session token, live commands per session.

Two policies, because the two kinds of traffic want different answers when they come too fast:

- **REST calls** (`TokenBucket`, `charge`): a token bucket per session, `TEDI_REST_RATE` calls
  a second sustained and `TEDI_REST_BURST` at once. A call beyond it is refused with 429 and a
  `Retry-After` of the whole seconds until the bucket holds a call again (at least 1; the body's
  `retry_after_s` is exact); the session goes on. The bucket is the session's, charged after
  its token is checked, so a stranger's wrong tokens cannot spend it.
- **Live commands** (`CommandSlot`): a game's stick sends a command every frame, and only the
  newest matters. At most `TEDI_CONTROL_RATE` a second are applied per session, REST and
  WebSocket together; one arriving sooner waits in the session's one pending slot, where a newer
  one replaces it (counted as dropped, never an error), and is applied at the next allowed slot.

Every clock here is `time.monotonic()` seconds, passed in, so that the tests need no sleeping.
"""

from __future__ import annotations

import asyncio
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from tedi_server.errors import ApiError
from tedi_server.schemas import ControlInput

WAKE_SLACK_S = 0.001  # a wake for a pending command comes this much after it is due


@dataclass
class TokenBucket:
    """`burst` calls at once, refilled at `rate` a second."""

    rate: float
    burst: int
    tokens: float = math.inf  # calls left (capped at burst: a new bucket is full)
    stamp: float = 0.0  # when `tokens` was last brought up to date

    def take(self, now: float) -> float:
        """Spend one call: 0.0 if it was there, else the seconds until one is (nothing spent)."""
        self.tokens = min(float(self.burst), self.tokens + max(0.0, now - self.stamp) * self.rate)
        self.stamp = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return 0.0
        return (1.0 - self.tokens) / self.rate


def charge(bucket: TokenBucket, now: float) -> None:
    """Charge one REST call to a session's bucket; 429 (error `rate_limited`) with
    `retry_after_s` when it is empty. The session and its stream go on."""
    wait = bucket.take(now)
    if wait > 0:
        raise ApiError(
            429,
            f"too many requests for this session: at most {bucket.rate:g} a second, "
            f"{bucket.burst} at once (TEDI_REST_RATE, TEDI_REST_BURST); retry in {wait:.3f} s",
            error="rate_limited",
            retry_after_s=round(wait, 3),
        )


Claim = Literal["apply", "wait", "superseded"]


class CommandSlot:
    """A session's live commands: the newest one not applied yet, and when one may be next.

    The WebSocket reader offers commands (`offer`) and the engine thread applies the pending
    one when it is due (`take_due`). A REST command is its own route's to apply, so that the
    route can answer with what it did: it is applied at once when due (`claim`), else it waits
    in the slot for its turn and claims it then, unless a newer command (REST or WebSocket)
    replaced it meanwhile. A small lock keeps these atomic across the loop, the engine and the
    worker threads. `dropped` counts the commands replaced before they were applied.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pending: ControlInput | None = None
        self._pending_rest = False  # the pending command waits for its REST route
        self._last_applied = -math.inf  # monotonic time of the latest command applied
        self.dropped = 0

    def _put(self, command: ControlInput, rest: bool) -> bool:
        replaced = self._pending is not None
        self._pending, self._pending_rest = command, rest
        self.dropped += replaced
        return replaced

    def _due_in(self, now: float, rate: float) -> float:
        return max(0.0, self._last_applied + 1.0 / rate - now)

    def offer(self, command: ControlInput) -> tuple[bool, bool]:
        """Make a WebSocket command the pending one: (whether it replaced an older pending one,
        whether the engine needs a wake for it: not when it replaced a WebSocket one, whose
        wake is on its way)."""
        with self._lock:
            waking = self._pending is not None and not self._pending_rest
            return self._put(command, rest=False), not waking

    def pending(self) -> bool:
        """Whether a command waits for its slot."""
        return self._pending is not None

    def due_in(self, now: float, rate: float) -> float:
        """Seconds until a command may be applied (0: now)."""
        with self._lock:
            return self._due_in(now, rate)

    def take_due(self, now: float, rate: float) -> ControlInput | None:
        """The pending WebSocket command if one may be applied now, marked applied; else None
        (it stays; a REST one is left to its route)."""
        with self._lock:
            if self._pending is None or self._pending_rest or self._due_in(now, rate) > 0:
                return None
            command, self._pending = self._pending, None
            self._last_applied = now
            return command

    def submit(self, command: ControlInput, now: float, rate: float) -> tuple[float, bool]:
        """A REST command arrives: (seconds until it is due, whether it replaced a pending
        one). Due now: applied at once by `claim`; else it is the pending one until then."""
        with self._lock:
            return self._due_in(now, rate), self._put(command, rest=True)

    def claim(self, command: ControlInput, now: float, rate: float) -> Claim:
        """A REST route's turn: "apply" (marked applied) if `command` is still the pending one
        and due, "wait" if it is not due yet, "superseded" if a newer one replaced it."""
        with self._lock:
            if self._pending is not command:
                return "superseded"
            if self._due_in(now, rate) > 0:
                return "wait"
            self._pending = None
            self._last_applied = now
            return "apply"


def wake_when_due(wake: Callable[[], None], due_in_s: float) -> None:
    """On the event loop: run `wake` (the engine's) now, or when a pending command is due."""
    if due_in_s <= 0:
        wake()
    else:
        asyncio.get_running_loop().call_later(due_in_s + WAKE_SLACK_S, wake)
