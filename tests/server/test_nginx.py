"""docker/nginx.conf for real: two tedi-serve processes and nginx on loopback ports.

The config file is the one docker/compose.yaml mounts; only its upstream addresses and listen
port are replaced. Shown: new sessions spread over both replicas; every request and WebSocket
of a session reaches the replica that holds it (nginx's access log names the upstream); a
replica stopped leaves the other's streams going with no gap; a drained replica's clients
reconnect through nginx with `resume` and go on with no gap and no repeated frame.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
from websockets.exceptions import ConnectionClosed

from tedi_server.cli import drain_main
from tedi_server.frames import decode_message
from tedi_server.process import free_port
from tests.helpers.checkpoints import save_model
from tests.helpers.models import tiny_model
from tests.helpers.paths import REPO
from tests.helpers.server import connect

pytestmark = pytest.mark.nginx

CONF = REPO / "docker" / "nginx.conf"
NGINX = shutil.which("nginx", path=f"{os.environ.get('PATH', '')}:/usr/sbin:/sbin")
KEY = "test-admin-key-0123456789"
TAGS = ("a", "b")


def wait_for(url: str, proc: subprocess.Popen[bytes], log: Path) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"{proc.args} exited {proc.returncode}: {log.read_text()[-2000:]}")
        try:
            if httpx.get(url, timeout=1).status_code < 500:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    raise RuntimeError(f"{url} did not answer within 60 s")


def stop(proc: subprocess.Popen[bytes]) -> None:
    """SIGTERM, as `docker compose stop` sends."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@dataclass
class Cluster:
    url: str  # nginx
    replicas: dict[str, str]  # tag -> direct URL
    procs: dict[str, subprocess.Popen[bytes]]
    access_log: Path
    http: httpx.Client

    @property
    def ws_url(self) -> str:
        return "ws" + self.url[4:]

    def create(self) -> dict[str, Any]:
        r = self.http.post(f"{self.url}/sessions", json={})
        assert r.status_code == 201, r.text
        return dict(r.json())

    def create_on_each(self) -> dict[str, dict[str, Any]]:
        """Sessions until every replica has one; {tag: session}."""
        made: dict[str, dict[str, Any]] = {}
        for _ in range(8):
            s = self.create()
            made.setdefault(s["id"].split("-")[0], s)
            if len(made) == len(TAGS):
                return made
        raise AssertionError(f"new sessions did not spread: {made}")

    def stream_url(self, s: dict[str, Any], **query: Any) -> str:
        params = "&".join(f"{k}={v}" for k, v in {"token": s["token"], **query}.items())
        return f"{self.ws_url}{s['stream']}?{params}"

    def upstreams(self, session_id: str) -> list[tuple[str, str, str]]:
        """(method and path, status, the upstream ports tried) of every logged request."""
        out = []
        for line in self.access_log.read_text().splitlines():
            m = re.search(r'"(\S+ (\S+))" (\d+) upstream=(.*?) upstream_status=', line)
            if m and f"/sessions/{session_id}" in m.group(2):
                ports = ",".join(a.rsplit(":", 1)[-1] for a in m.group(4).split(", "))
                out.append((m.group(1), m.group(3), ports))
        return out

    def port(self, tag: str) -> str:
        return self.replicas[tag].rsplit(":", 1)[-1]


@pytest.fixture
def cluster(tmp_path: Path) -> Iterator[Cluster]:
    if NGINX is None:
        pytest.skip("nginx is not installed (.ci/run installs Debian's nginx)")
    checkpoint = save_model(tiny_model(), tmp_path / "tiny.pt")
    ports = {tag: free_port() for tag in TAGS}
    procs: dict[str, subprocess.Popen[bytes]] = {}
    try:
        for tag, port in ports.items():
            env = {
                **os.environ,
                "TEDI_MODEL": checkpoint,
                "TEDI_REPLICA": tag,
                "TEDI_ADMIN_KEY": KEY,
                "TEDI_THREADS": "1",
                "OMP_NUM_THREADS": "1",
                "TEDI_HISTORY_S": "10",
                "TEDI_MAX_LAG_S": "5",
            }
            log = tmp_path / f"replica-{tag}.log"
            cmd = [sys.executable, "-m", "tedi_server.cli", "--port", str(port)]
            with log.open("wb") as out:
                procs[tag] = subprocess.Popen(
                    [*cmd, "--log-level", "warning"], env=env, stdout=out, stderr=out
                )
        replicas = {tag: f"http://127.0.0.1:{port}" for tag, port in ports.items()}
        for tag, url in replicas.items():
            wait_for(f"{url}/healthz", procs[tag], tmp_path / f"replica-{tag}.log")
        front = free_port()
        prefix = tmp_path / "nginx"
        prefix.mkdir()
        (prefix / "nginx.conf").write_text(render(CONF.read_text(), ports, front))
        globals_ = f"daemon off; pid {prefix}/nginx.pid; error_log {prefix}/error.log info;"
        if (
            os.geteuid() == 0
        ):  # as root (CI) the workers would switch to nobody: keep tmp_path theirs
            globals_ += " user root;"
        nginx = [NGINX, "-p", f"{prefix}/", "-c", f"{prefix}/nginx.conf", "-g", globals_]
        check = subprocess.run([*nginx, "-t"], capture_output=True, text=True)
        assert check.returncode == 0, check.stderr
        access_log = prefix / "access.log"
        with access_log.open("wb") as out:
            procs["nginx"] = subprocess.Popen(nginx, stdout=out, stderr=subprocess.STDOUT)
        url = f"http://127.0.0.1:{front}"
        wait_for(f"{url}/healthz", procs["nginx"], prefix / "error.log")
        with httpx.Client(timeout=20) as http:
            yield Cluster(url, replicas, procs, access_log, http)
    finally:
        for proc in procs.values():
            stop(proc)


def render(conf: str, ports: dict[str, int], front: int) -> str:
    """docker/nginx.conf on loopback: upstream addresses and the listen port, nothing else."""
    for tag, port in ports.items():
        assert f"replica-{tag}:8000" in conf
        conf = conf.replace(f"replica-{tag}:8000", f"127.0.0.1:{port}")
    assert conf.count("listen 8080;") == 1
    return conf.replace("listen 8080;", f"listen 127.0.0.1:{front};")


@dataclass
class Watch:
    """A client reading one session's stream through nginx in a thread."""

    url: str
    seconds: float
    seqs: list[int] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    close: tuple[int, str] | None = None
    thread: threading.Thread | None = None

    def start(self) -> Watch:
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        return self

    def _run(self) -> None:
        end = time.monotonic() + self.seconds
        with connect(self.url, open_timeout=20) as ws:
            try:
                while time.monotonic() < end:
                    msg = decode_message(ws.recv(timeout=20))
                    if msg["type"] == "frame":
                        self.seqs.append(int(msg["seq"]))
                        self.times.append(time.monotonic())
            except ConnectionClosed as closed:
                if closed.rcvd is not None:
                    self.close = (closed.rcvd.code, closed.rcvd.reason)

    def join(self) -> Watch:
        assert self.thread is not None
        self.thread.join(timeout=self.seconds + 30)
        return self

    def max_gap_s(self) -> float:
        return max(b - a for a, b in zip(self.times, self.times[1:], strict=False))


def test_sessions_spread_and_each_keeps_to_its_replica(cluster: Cluster) -> None:
    made = [cluster.create() for _ in range(4)]
    tags = Counter(s["id"].split("-")[0] for s in made)
    assert tags == {"a": 2, "b": 2}, tags
    print(f"sessions per replica: {dict(tags)}")
    for s in made:
        tag = s["id"].split("-")[0]
        auth = {"Authorization": f"Bearer {s['token']}"}
        for other, url in cluster.replicas.items():  # held by its own replica, and only there
            code = cluster.http.get(f"{url}/sessions/{s['id']}", headers=auth).status_code
            assert code == (200 if other == tag else 404)
        assert (
            cluster.http.get(f"{cluster.url}/sessions/{s['id']}", headers=auth).status_code == 200
        )
        guide = {"frame": 400, "frames": _still_frames(cluster, 10)}
        r = cluster.http.post(f"{cluster.url}/sessions/{s['id']}/guides", json=guide, headers=auth)
        assert r.status_code == 201, r.text
        with connect(cluster.stream_url(s, pace="fast"), open_timeout=20) as ws:
            assert decode_message(ws.recv(timeout=20))["session"] == s["id"]
            seqs = [decode_message(ws.recv(timeout=20))["seq"] for _ in range(30)]
        assert seqs == list(range(30))
    time.sleep(0.5)  # nginx logs a WebSocket when it closes
    for s in made:
        logged = cluster.upstreams(s["id"])
        assert len(logged) == 3, logged  # GET, POST guides, the stream
        assert {ports for _, _, ports in logged} == {cluster.port(s["id"].split("-")[0])}


def test_a_stopped_replica_leaves_the_other_streaming_without_a_gap(cluster: Cluster) -> None:
    made = cluster.create_on_each()
    watches = {tag: Watch(cluster.stream_url(s), 4.0).start() for tag, s in made.items()}
    time.sleep(1.5)
    stop(cluster.procs["a"])
    for w in watches.values():
        w.join()
    b = watches["b"]
    assert b.seqs == list(range(len(b.seqs))) and len(b.seqs) >= 100  # 4 s at 30 fps
    assert b.max_gap_s() < 0.5, b.max_gap_s()
    print(f"replica b streamed {len(b.seqs)} frames, lost 0, max gap {b.max_gap_s():.3f} s")
    assert watches["a"].seqs == list(range(len(watches["a"].seqs)))
    # Through nginx: new sessions go to b; a's session is gone (404 from b), b's is there.
    assert cluster.create()["id"].startswith("b-")
    for tag, code in (("a", 404), ("b", 200)):
        s = made[tag]
        auth = {"Authorization": f"Bearer {s['token']}"}
        assert (
            cluster.http.get(f"{cluster.url}/sessions/{s['id']}", headers=auth).status_code == code
        )


def test_a_drained_replicas_clients_resume_on_the_other_with_no_gap(cluster: Cluster) -> None:
    made = cluster.create_on_each()
    moving = Watch(cluster.stream_url(made["a"]), 8.0).start()  # it ends at the move
    staying = Watch(cluster.stream_url(made["b"]), 5.0).start()
    time.sleep(1.5)
    assert (
        drain_main(
            ["--from", cluster.replicas["a"], "--to", cluster.replicas["b"], "--admin-key", KEY]
        )
        == 0
    )
    moving.join()
    assert moving.close is not None and moving.close[0] == 1012, moving.close
    last = moving.seqs[-1]
    assert moving.close[1].endswith(f"resume={last}")
    resumed = Watch(cluster.stream_url(made["a"], resume=last), 2.0).start().join()
    staying.join()
    seqs = moving.seqs + resumed.seqs
    assert seqs == list(range(len(seqs))) and len(resumed.seqs) >= 45  # no gap, no repeat
    assert staying.seqs == list(range(len(staying.seqs))) and staying.max_gap_s() < 0.5
    switch_s = resumed.times[0] - moving.times[-1]
    assert switch_s < 2.0, switch_s
    print(
        f"moved session: {len(moving.seqs)} frames on a, {len(resumed.seqs)} on b, lost 0, "
        f"repeated 0, switch {switch_s:.3f} s; staying session max gap {staying.max_gap_s():.3f} s"
    )
    # The resumed stream came from b, after a's 404 on the handshake.
    stream = [x for x in cluster.upstreams(made["a"]["id"]) if x[0].endswith("/stream")]
    a, b = cluster.port("a"), cluster.port("b")
    assert stream[-1][2] == f"{a},{b}", stream
    # REST too, and with a stopped it still reaches b directly.
    auth = {"Authorization": f"Bearer {made['a']['token']}"}
    path = f"{cluster.url}/sessions/{made['a']['id']}"
    assert cluster.http.get(path, headers=auth).status_code == 200
    stop(cluster.procs["a"])
    assert cluster.http.get(path, headers=auth).status_code == 200


def _still_frames(cluster: Cluster, n: int) -> dict[str, Any]:
    """n frames of the rest pose of the served skeleton (a guide body)."""
    skeleton = cluster.http.get(f"{cluster.url}/skeleton").json()
    joints = len(skeleton["joints"])
    return {
        "fps": skeleton["fps"],
        "root": [[0.0, 90.0, 0.0]] * n,
        "rotations": [[[1.0, 0.0, 0.0, 0.0]] * joints] * n,
    }


def test_the_python_client_streams_on_through_a_drain(cluster: Cluster) -> None:
    """tedi_client reconnects on 1012 with resume: a drain is one reconnect, nothing more."""
    from tedi_client import Client

    drain = ["--from", cluster.replicas["a"], "--to", cluster.replicas["b"], "--admin-key", KEY]
    with Client(cluster.url) as client:
        session = next(s for s in (client.create_session() for _ in range(4)) if s.id[0] == "a")
        seqs: list[int] = []
        with session.frames(count=90) as frames:
            for frame in frames:
                seqs.append(frame.seq)
                if len(seqs) == 30:
                    assert drain_main(drain) == 0
            reconnects = frames.stream.reconnects
        assert session.status().next_seq >= 90  # REST through nginx reaches it on b
    assert seqs == list(range(90)) and reconnects == 1
    stream = [x for x in cluster.upstreams(session.id) if x[0].endswith("/stream")]
    assert [ports for _, _, ports in stream] == [
        cluster.port("a"),
        f"{cluster.port('a')},{cluster.port('b')}",
    ]
