"""Clients that watch a live server while a test abuses it: a realtime stream and /healthz."""

from __future__ import annotations

import threading
import time

import httpx
from websockets.exceptions import ConnectionClosed

from tedi_server.frames import decode_message
from tests.helpers.server import connect


class Watcher(threading.Thread):
    """A realtime client reading one session until stopped, recording every seq and the
    longest wait between two frames."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url = url
        self.seqs: list[int] = []
        self.max_gap_s = 0.0
        self.error: str | None = None
        self._halt = threading.Event()

    def run(self) -> None:
        try:
            with connect(self.url) as ws:
                last = None
                while not self._halt.is_set():
                    msg = decode_message(ws.recv(timeout=10))
                    now = time.monotonic()
                    if msg["type"] != "frame":
                        continue
                    if last is not None:
                        self.max_gap_s = max(self.max_gap_s, now - last)
                    last = now
                    self.seqs.append(int(msg["seq"]))
        except (ConnectionClosed, TimeoutError, OSError) as err:
            self.error = f"{type(err).__name__}: {err}"

    def finish(self) -> None:
        """Stop, then check that the stream was gap-free and never broke."""
        self._halt.set()
        self.join(timeout=15)
        assert self.error is None, self.error
        assert len(self.seqs) > 10, "the watcher received almost nothing"
        assert self.seqs == list(range(self.seqs[0], self.seqs[0] + len(self.seqs)))


class HealthProbe(threading.Thread):
    """GET /healthz every `every_s` until stopped: the slowest answer and every failure."""

    def __init__(self, url: str, every_s: float = 0.1) -> None:
        super().__init__(daemon=True)
        self.url = url
        self.every_s = every_s
        self.count = 0
        self.slowest_s = 0.0
        self.failures: list[str] = []
        self._halt = threading.Event()

    def run(self) -> None:
        with httpx.Client(base_url=self.url, timeout=10) as http:
            while not self._halt.wait(self.every_s):
                started = time.monotonic()
                try:
                    status = http.get("/healthz").status_code
                except httpx.HTTPError as err:
                    self.failures.append(f"{type(err).__name__}: {err}")
                    continue
                self.slowest_s = max(self.slowest_s, time.monotonic() - started)
                self.count += 1
                if status != 200:
                    self.failures.append(f"status {status}")

    def finish(self, slowest_s: float) -> None:
        self._halt.set()
        self.join(timeout=15)
        assert not self.failures, self.failures[:5]
        assert self.count > 0
        assert self.slowest_s < slowest_s, f"/healthz took {self.slowest_s:.2f} s"
