"""A replica killed with SIGKILL: its sessions go on on the other one (crash recovery).

Two tedi-serve processes share TEDI_STATE_DIR behind nginx (docker/nginx.conf,
tests/helpers/replicas.py); four clients stream through nginx; replica a is killed. Each of
a's clients reconnects through nginx with `resume` (nginx finds a down and tries b, which
answers 404 until it has adopted a's files, a second at most) and goes on: the resume's
hello says how many frames b regenerated from its snapshot and skipped, and how many were
lost. Shown: no seq is delivered twice, none is missing, the regenerated frames are within
the last second before the kill and identical to those a sent, and b's clients see nothing.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from websockets.exceptions import ConnectionClosed, InvalidHandshake

from tedi_server.frames import decode_message
from tests.helpers.replicas import NGINX, Cluster, cluster
from tests.helpers.server import connect, frames

pytestmark = pytest.mark.nginx

FPS = 30


@dataclass
class Reader:
    """A realtime client of one session through nginx that reconnects with `resume`."""

    cluster: Cluster
    session: dict[str, Any]
    until: float  # time.monotonic() to stop at
    received: list[dict[str, Any]] = field(default_factory=list)  # every frame, as it came
    hellos: list[dict[str, Any]] = field(default_factory=list)
    starts: list[int] = field(default_factory=list)  # where each connection's frames begin
    drops: list[float] = field(default_factory=list)  # when a connection broke
    refused: int = 0  # reconnections refused (404 while no replica has the session)
    thread: threading.Thread | None = None

    def start(self) -> Reader:
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        return self

    def _run(self) -> None:
        while time.monotonic() < self.until:
            query = {} if not self.received else {"resume": self.received[-1]["seq"]}
            try:
                url = self.cluster.stream_url(self.session, **query)
                with connect(url, open_timeout=5, ssl=self.cluster.tls) as ws:
                    self.hellos.append(decode_message(ws.recv(timeout=5)))
                    self.starts.append(len(self.received))
                    while time.monotonic() < self.until:
                        msg = decode_message(ws.recv(timeout=5))
                        if msg["type"] == "frame":
                            self.received.append({**msg, "at": time.monotonic()})
                return
            except InvalidHandshake:
                self.refused += 1
            except (ConnectionClosed, OSError, TimeoutError):
                self.drops.append(time.monotonic())
            time.sleep(0.1)

    def join(self) -> Reader:
        assert self.thread is not None
        self.thread.join(timeout=60)
        return self

    @property
    def seqs(self) -> list[int]:
        return [m["seq"] for m in self.received]


@pytest.fixture
def pair(tmp_path: Path) -> Iterator[Cluster]:
    if NGINX is None:
        pytest.skip("nginx is not installed (.ci/run installs Debian's nginx)")
    env = {
        "TEDI_STATE_DIR": str(tmp_path / "state"),
        "TEDI_HISTORY_S": "10",
        "TEDI_MAX_LAG_S": "5",
        "TEDI_CAPACITY_BUDGET": "0",
    }
    with cluster(tmp_path, env) as c:
        yield c


def test_a_killed_replicas_clients_resume_on_the_other(pair: Cluster, tmp_path: Path) -> None:
    made = [pair.create() for _ in range(4)]
    on = Counter(s["id"].split("-")[0] for s in made)
    assert on == {"a": 2, "b": 2}, on  # least connections: two each
    until = time.monotonic() + 6.0
    readers = [Reader(pair, s, until).start() for s in made]
    time.sleep(1.5)
    # Killed 0.7 s after a's latest snapshots: its clients have frames the files do not hold.
    files = [tmp_path / "state" / f"{s['id']}.json" for s in made if s["id"][0] == "a"]
    written = max(f.stat().st_mtime for f in files)
    while min(f.stat().st_mtime for f in files) <= written:
        time.sleep(0.01)
    time.sleep(0.7)
    age_s = time.time() - min(f.stat().st_mtime for f in files)
    killed = time.monotonic()
    pair.kill("a")
    for r in readers:
        r.join()
    for r in readers:
        tag = r.session["id"][0]
        assert not [seq for seq, n in Counter(r.seqs).items() if n > 1]  # no duplicate
        assert r.seqs == list(range(len(r.seqs)))  # and no gap: nothing lost
        if tag == "b":
            assert len(r.hellos) == 1 and not r.drops and not r.refused
            continue
        before, after = r.received[: r.starts[-1]], r.received[r.starts[-1] :]
        resumed = r.hellos[-1]
        assert resumed["next_seq"] == before[-1]["seq"] + 1 and resumed["lost"] == 0
        # Regenerated: the frames between b's snapshot and the client's last (under a second's).
        assert 1 <= resumed["regenerated"] <= FPS * age_s, (resumed, age_s)
        switch_s = after[0]["at"] - killed
        assert len(after) >= 2 * FPS and switch_s < 3.0
        print(
            f"{r.session['id']}: {len(before)} frames from a, then {len(after)} from b "
            f"after {switch_s:.2f} s ({r.refused} handshakes refused meanwhile), snapshots "
            f"{age_s:.2f} s old at the kill: regenerated {resumed['regenerated']}, "
            f"lost {resumed['lost']}, duplicates 0"
        )
        # The regenerated frames are the ones a sent, bit for bit, as is the history before.
        last = before[-1]["seq"]
        back = resumed["regenerated"] + 10
        url = pair.stream_url(r.session, pace="fast", resume=last - back)
        with connect(url, ssl=pair.tls) as ws:
            again = frames(ws, back)
        assert again == [{k: v for k, v in m.items() if k != "at"} for m in before[-back:]]
