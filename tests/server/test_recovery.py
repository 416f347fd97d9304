"""Crash recovery (server/recovery.py, server/statedir.py), on real servers in this process.

A crash is played by putting back a session's file as it was before its replica went on and
stopped: what a replica killed at that moment leaves. The same with SIGKILL, two tedi-serve
processes and nginx is tests/server/test_crash.py.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Generator, Iterator
from pathlib import Path
from typing import Any, cast

import pytest

from tedi_server import recovery
from tedi_server.statedir import StateDir
from tedi_server.stream import Start, start_of
from tests.helpers.server import LiveServer, connect, frames, hello, make_server


class Servers:
    """Servers started on demand on a state directory; each stopped at the end, or by stop()."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.monkeypatch = monkeypatch
        self.running: dict[str, Generator[LiveServer, None, None]] = {}

    def start(self, state_dir: Path, interval_s: float = 1.0, **settings: Any) -> LiveServer:
        """`interval_s`: its recovery's period (recovery.INTERVAL_S, 1 s, unless given)."""
        self.monkeypatch.setattr(recovery, "INTERVAL_S", interval_s)
        gen = make_server(state_dir=state_dir, **settings)
        server = next(gen)
        self.running[server.url] = cast(Generator[LiveServer, None, None], gen)
        return server

    def stop(self, server: LiveServer) -> None:
        """A clean stop (SIGTERM's): its recovery's last write, the locks let go."""
        self.running.pop(server.url).close()


@pytest.fixture
def servers(monkeypatch: pytest.MonkeyPatch) -> Iterator[Servers]:
    started = Servers(monkeypatch)
    yield started
    for gen in started.running.values():
        gen.close()


def wait_until(check: Callable[[], bool], timeout: float = 5.0) -> float:
    """Seconds until `check()` held (it must within `timeout`)."""
    started = time.monotonic()
    while not check():
        assert time.monotonic() - started < timeout, "timed out"
        time.sleep(0.02)
    return time.monotonic() - started


def saved(state_dir: Path, session: dict[str, Any]) -> dict[str, Any] | None:
    path = state_dir / f"{session['id']}.json"
    return json.loads(path.read_bytes()) if path.exists() else None


def status(server: LiveServer, session: dict[str, Any]) -> int:
    return server.http.get(f"/sessions/{session['id']}", headers=server.auth(session)).status_code


def test_each_session_is_written_whole_at_most_once_a_second(
    servers: Servers, tmp_path: Path
) -> None:
    a = servers.start(tmp_path)
    s = a.create(seed=1)
    path = tmp_path / f"{s['id']}.json"
    seen: list[tuple[int, int]] = []  # (mtime ns, next_seq) of every distinct version read
    stop = threading.Event()

    def read() -> None:  # every read must parse: the file is replaced, never rewritten in place
        while not stop.is_set():
            try:
                with path.open("rb") as f:
                    mtime, body = os.fstat(f.fileno()).st_mtime_ns, json.loads(f.read())
            except FileNotFoundError:
                continue
            if not seen or seen[-1][1] != body["snapshot"]["next_seq"]:
                seen.append((mtime, body["snapshot"]["next_seq"]))
            time.sleep(0.005)

    reader = threading.Thread(target=read)
    reader.start()
    with connect(a.stream_url(s)) as ws:  # realtime: 30 new frames a second
        frames(ws, 120)
    stop.set()
    reader.join()
    writes = a.app.state.recovery.writes
    gaps = [(b - a_) / 1e9 for (a_, _), (b, _) in itertools.pairwise(seen)]
    print(f"4 s of streaming: {writes} writes, versions read {len(seen)}, gaps {gaps}")
    assert len(seen) >= 2 and writes <= 6  # a loaded machine may write late, never early
    assert min(gaps) > 0.9
    assert [n for _, n in seen] == sorted(n for _, n in seen)
    assert not list(tmp_path.glob(".*.tmp"))
    assert (os.stat(tmp_path).st_mode & 0o777) == 0o700 and (path.stat().st_mode & 0o777) == 0o600
    # An idle session is not written again (after the write of its client's leaving).
    time.sleep(1.1)
    before = a.app.state.recovery.writes
    time.sleep(1.1)
    assert a.app.state.recovery.writes == before


def test_a_deleted_or_expired_session_leaves_no_file(servers: Servers, tmp_path: Path) -> None:
    a = servers.start(tmp_path, interval_s=0.2, session_ttl_s=1.0)
    deleted, expiring = a.create(seed=1), a.create(seed=2)
    wait_until(lambda: len(list(tmp_path.glob("*.json"))) == 2)
    assert a.http.delete(f"/sessions/{deleted['id']}", headers=a.auth(deleted)).status_code == 204
    gone = wait_until(lambda: not list(tmp_path.glob(f"{deleted['id']}.*")))
    expired = wait_until(lambda: not list(tmp_path.iterdir()), timeout=6)
    print(f"files gone {gone:.2f} s after the delete, {expired:.2f} s later after expiry")
    assert status(a, expiring) == 404


def test_a_restarted_replica_continues_its_sessions_bit_for_bit(
    servers: Servers, tmp_path: Path
) -> None:
    a = servers.start(tmp_path)
    s = a.create(seed=7)
    path = tmp_path / f"{s['id']}.json"
    with connect(a.stream_url(s, pace="fast")) as ws:
        seen = frames(ws, 30)
        wait_until(path.exists)
        crash = path.read_bytes()  # what a crash now would leave
        n = json.loads(crash)["snapshot"]["next_seq"]
        while len(seen) < n + 30:
            seen += frames(ws, 10)
    assert [m["seq"] for m in seen] == list(range(len(seen)))
    servers.stop(a)
    path.write_bytes(crash)
    b = servers.start(tmp_path)  # starts on the same directory: the session is back, id and token
    assert status(b, s) == 200
    wrong = {"Authorization": "Bearer x"}
    assert b.http.get(f"/sessions/{s['id']}", headers=wrong).status_code == 403
    # The client saw 10 frames past the snapshot: they are made again, skipped, and it goes on.
    with connect(b.stream_url(s, pace="fast", resume=n + 9)) as ws:
        first = hello(ws)
        after = frames(ws, 20)
    assert (first["next_seq"], first["regenerated"], first["lost"]) == (n + 10, 10, 0)
    assert after == seen[n + 10 : n + 30]  # bit for bit: the same frames as the original's
    # A client behind the snapshot gets the frames from the written history, as sent before.
    with connect(b.stream_url(s, pace="fast", resume=n - 6)) as ws:
        first = hello(ws)
        again = frames(ws, 10)
    assert (first["next_seq"], first["regenerated"], first["lost"]) == (n - 5, 0, 0)
    assert again == seen[n - 5 : n + 5]
    print(f"snapshot at seq {n}: 10 frames regenerated and skipped, 20 after them identical")


def test_a_locked_file_has_one_owner_and_a_free_one_is_adopted(
    servers: Servers, tmp_path: Path
) -> None:
    a = servers.start(tmp_path, interval_s=0.2)
    s = a.create(seed=3)
    with connect(a.stream_url(s, pace="fast")) as ws:
        frames(ws, 10)
    wait_until(lambda: saved(tmp_path, s) is not None)
    session = a.app.state.tedi.engine.sessions[s["id"]]
    servers.stop(a)  # a clean stop: the file stays, its lock is free
    assert (saved(tmp_path, s) or {})["snapshot"]["next_seq"] == session.next_seq  # written last
    held = StateDir(tmp_path).lock(s["id"])  # another owner, alive
    assert held is not None
    b, c = servers.start(tmp_path, interval_s=0.2), servers.start(tmp_path, interval_s=0.2)
    time.sleep(0.6)
    assert status(b, s) == status(c, s) == 404  # neither takes a session another one holds
    os.close(held)  # its owner dies: the kernel drops the lock
    adopted = wait_until(lambda: 200 in (status(b, s), status(c, s)))
    time.sleep(0.6)
    assert sorted((status(b, s), status(c, s))) == [200, 404]  # one owner, for good
    print(f"the free file was adopted {adopted:.2f} s after its lock was let go, by one replica")


def test_a_drained_session_changes_owner_in_the_shared_folder(
    servers: Servers, tmp_path: Path
) -> None:
    key = "k" * 24
    a = servers.start(tmp_path, interval_s=0.2, replica="a", admin_key=key)
    b = servers.start(tmp_path, interval_s=0.2, replica="b", admin_key=key)
    s = a.create(seed=4)
    with connect(a.stream_url(s, pace="fast")) as ws:
        frames(ws, 20)
    wait_until(lambda: s["id"] in a.app.state.recovery.owned)
    r = a.http.post("/admin/drain", json={"to": b.url}, headers={"X-Admin-Key": key})
    assert r.status_code == 200 and r.json()["moved"] == [s["id"]]
    # a lets the lock go and deletes its file; b then takes the lock and writes its own.
    moved = wait_until(lambda: s["id"] in b.app.state.recovery.owned and bool(saved(tmp_path, s)))
    assert s["id"] not in a.app.state.recovery.owned
    assert StateDir(tmp_path).lock(s["id"]) is None  # b holds it
    assert (saved(tmp_path, s) or {})["snapshot"]["next_seq"] == b.http.get(
        f"/sessions/{s['id']}", headers=b.auth(s)
    ).json()["next_seq"]
    print(f"the drained session's file was b's {moved:.2f} s after the drain")


def test_a_lock_dies_with_its_process_and_a_removed_session_leaves_nothing(
    tmp_path: Path,
) -> None:
    files = StateDir(tmp_path)
    holder = subprocess.Popen(
        [sys.executable, "-c", LOCKER, str(tmp_path / "0123456789abcdef.lock")],
        stdout=subprocess.PIPE,
    )
    assert holder.stdout is not None and holder.stdout.readline() == b"locked\n"
    assert files.lock("0123456789abcdef") is None
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    holder.stdout.close()
    fd = files.lock("0123456789abcdef")
    assert fd is not None
    files.write("0123456789abcdef", b"{}")
    assert files.ids() == {"0123456789abcdef"} and files.lock("0123456789abcdef") is None
    files.remove("0123456789abcdef", fd)
    assert files.ids() == set() and not list(tmp_path.iterdir())


LOCKER = """
import fcntl, os, sys, time
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT, 0o600)
fcntl.flock(fd, fcntl.LOCK_EX)
print("locked", flush=True)
time.sleep(60)
"""


class FakeSession:
    def __init__(self, oldest: int, next_seq: int, sent: int) -> None:
        self.oldest, self.next_seq, self.sent = oldest, next_seq, sent

    def oldest_seq(self) -> int:
        return self.oldest

    def live_seq(self) -> int:
        return max(self.sent, self.oldest)


def test_a_resume_into_a_recovered_session_reports_regenerated_and_lost_frames() -> None:
    def start(resume: int | None, recovered: int | None) -> Start | str:
        return start_of(FakeSession(100, 400, 400), resume, recovered, 150)

    assert start(None, 400) == Start(400)
    assert start(419, 400) == Start(420, regenerated=20)  # ahead of the snapshot
    assert start(549, 400) == Start(550, regenerated=150)  # at most the window past it
    assert start(550, 400) == "frame 551 was never generated (next 400)"
    assert start(299, 400) == Start(300)  # behind it: from the history, nothing made again
    assert start(49, 400) == Start(100, lost=50)  # older than the history kept
    assert start(49, None) == "frame 50 is no longer kept (oldest 100)"  # not recovered
    assert start(419, None) == "frame 420 was never generated (next 400)"
