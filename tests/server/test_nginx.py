"""docker/nginx.conf for real: two tedi-serve processes and nginx on loopback ports.

The config file is the one docker/compose.yaml mounts, with the files it names beside it
(nginx-internal.conf, and a self-signed certificate made here as certs/tls.crt and tls.key);
only its upstream addresses and two listen ports are replaced. Every client speaks https://
and wss:// to it, trusting that certificate, and the replicas require an API key, as in
compose.yaml. Shown: new sessions spread over both replicas; every request and WebSocket of a
session reaches the replica that holds it (nginx's access log names the upstream); a replica
stopped leaves the other's streams going with no gap; a drained replica's clients reconnect
through nginx with `resume` and go on with no gap and no repeated frame, while the drained
replica is live but not ready; session creation is limited per client address by nginx
itself; metrics and the API docs answer only loopback; plain HTTP is refused.
"""

from __future__ import annotations

import os
import re
import shutil
import ssl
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
from tests.helpers.replicas import make_certificate, stop, wait_for
from tests.helpers.server import connect

pytestmark = pytest.mark.nginx

CONF = REPO / "docker" / "nginx.conf"
NGINX = shutil.which("nginx", path=f"{os.environ.get('PATH', '')}:/usr/sbin:/sbin")
OPENSSL = shutil.which("openssl")
KEY = "test-admin-key-0123456789"
API_KEY = "test-api-key-0123456789"
TAGS = ("a", "b")
BURST = 10  # nginx.conf: limit_req zone=tedi_create burst=10, at 1 a second
INTERNAL = ("/metrics", "/docs", "/redoc", "/openapi.json")


@dataclass
class Cluster:
    url: str  # nginx, https://
    plain_url: str  # nginx's plain HTTP port (refused)
    replicas: dict[str, str]  # tag -> direct URL
    procs: dict[str, subprocess.Popen[bytes]]
    access_log: Path
    http: httpx.Client
    tls: ssl.SSLContext  # trusts the test's certificate

    @property
    def ws_url(self) -> str:
        return "wss" + self.url[5:]

    def post_session(self, http: httpx.Client | None = None) -> httpx.Response:
        return (http or self.http).post(
            f"{self.url}/sessions", json={}, headers={"X-API-Key": API_KEY}
        )

    def create(self) -> dict[str, Any]:
        r = self.post_session()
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

    def watch(self, url: str, seconds: float) -> Watch:
        return Watch(url, seconds, self.tls).start()

    def upstreams(self, path: str) -> list[tuple[str, str, str]]:
        """(method and path, status, the upstream ports tried: "-" for none) of every logged
        request whose path contains `path` (a session id, or a route)."""
        out = []
        for line in self.access_log.read_text().splitlines():
            m = re.search(r'"(\S+ (\S+))" (\d+) upstream=(.*?) upstream_status=', line)
            if m and path in m.group(2):
                ports = ",".join(a.rsplit(":", 1)[-1] for a in m.group(4).split(", "))
                out.append((m.group(1), m.group(3), ports))
        return out

    def port(self, tag: str) -> str:
        return self.replicas[tag].rsplit(":", 1)[-1]


@pytest.fixture(scope="module")
def certificate(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with a self-signed certificate for 127.0.0.1 and localhost: tls.crt, tls.key."""
    if OPENSSL is None:
        pytest.skip("openssl is not installed")
    return make_certificate(tmp_path_factory.mktemp("certs"))


@pytest.fixture
def cluster(tmp_path: Path, certificate: Path) -> Iterator[Cluster]:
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
                "TEDI_API_KEY": API_KEY,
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
        front, plain = free_port(), free_port()
        prefix = tmp_path / "nginx"
        prefix.mkdir()
        (prefix / "nginx.conf").write_text(render(CONF.read_text(), ports, front, plain))
        # The files nginx.conf names relative to its folder, as compose.yaml mounts them.
        shutil.copy(CONF.parent / "nginx-internal.conf", prefix)
        shutil.copytree(certificate, prefix / "certs")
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
        url = f"https://127.0.0.1:{front}"
        tls = ssl.create_default_context(cafile=certificate / "tls.crt")
        wait_for(f"{url}/healthz", procs["nginx"], prefix / "error.log", tls)
        with httpx.Client(timeout=20, verify=tls) as http:
            yield Cluster(url, f"http://127.0.0.1:{plain}", replicas, procs, access_log, http, tls)
    finally:
        for proc in procs.values():
            stop(proc)


def render(conf: str, ports: dict[str, int], front: int, plain: int) -> str:
    """docker/nginx.conf on loopback: upstream addresses and the two listen ports (443 with
    TLS, 80 refused), nothing else. The certificate and the include keep their relative
    names: nginx finds them beside the file, here as in the image."""
    for tag, port in ports.items():
        assert f"replica-{tag}:8000" in conf
        conf = conf.replace(f"replica-{tag}:8000", f"127.0.0.1:{port}")
    for listen, loopback in (
        ("listen 443 ssl;", f"listen 127.0.0.1:{front} ssl;"),
        ("listen 80;", f"listen 127.0.0.1:{plain};"),
    ):
        assert conf.count(listen) == 1, listen
        conf = conf.replace(listen, loopback)
    return conf


@dataclass
class Watch:
    """A client reading one session's stream through nginx in a thread."""

    url: str
    seconds: float
    tls: ssl.SSLContext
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
        with connect(self.url, open_timeout=20, ssl=self.tls) as ws:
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
        with connect(cluster.stream_url(s, pace="fast"), open_timeout=20, ssl=cluster.tls) as ws:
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
    watches = {tag: cluster.watch(cluster.stream_url(s), 4.0) for tag, s in made.items()}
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
    moving = cluster.watch(cluster.stream_url(made["a"]), 8.0)  # it ends at the move
    staying = cluster.watch(cluster.stream_url(made["b"]), 5.0)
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
    resumed = cluster.watch(cluster.stream_url(made["a"], resume=last), 2.0).join()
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
    # Drained, a is alive (no restart wanted) but not ready (no new sessions); b is both.
    probes = {
        (tag, probe): cluster.http.get(f"{url}/{probe}").status_code
        for tag, url in cluster.replicas.items()
        for probe in ("livez", "readyz")
    }
    assert probes == {
        ("a", "livez"): 200,
        ("a", "readyz"): 503,
        ("b", "livez"): 200,
        ("b", "readyz"): 200,
    }, probes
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


def test_the_python_client_streams_on_through_a_drain(
    cluster: Cluster, certificate: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """tedi_client reconnects on 1012 with resume: a drain is one reconnect, nothing more."""
    from tedi_client import Client

    # The client trusts what the platform trusts: httpx and websockets read SSL_CERT_FILE.
    monkeypatch.setenv("SSL_CERT_FILE", str(certificate / "tls.crt"))
    drain = ["--from", cluster.replicas["a"], "--to", cluster.replicas["b"], "--admin-key", KEY]
    with Client(cluster.url, api_key=API_KEY) as client:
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


def test_nginx_limits_session_creation_per_address_before_any_replica(cluster: Cluster) -> None:
    """A burst of POST /sessions from one address: BURST + 1 pass (the bucket allows one a
    second on top), the rest get nginx's own 429 with the server's error shape, and no replica
    hears of them. Other routes and other addresses are not limited."""
    start = time.monotonic()
    codes = [cluster.post_session() for _ in range(BURST + 6)]
    elapsed = time.monotonic() - start
    made = [r for r in codes if r.status_code == 201]
    refused = [r for r in codes if r.status_code != 201]
    assert BURST + 1 <= len(made) <= BURST + 1 + int(elapsed), [r.status_code for r in codes]
    assert refused and {r.status_code for r in refused} == {429}
    assert refused[0].json()["error"] == "rate_limited"
    assert refused[0].headers["retry-after"] == "1"
    print(f"{len(made)} created, {len(refused)} refused by nginx in {elapsed:.2f} s")
    created = sum(
        _metric(cluster, url, "tedi_sessions_created_total") for url in cluster.replicas.values()
    )
    assert created == len(made)
    logged = [x for x in cluster.upstreams("/sessions") if x[0] == "POST /sessions"]
    assert sorted(ports for _, code, ports in logged if code == "429") == ["-"] * len(refused)
    # GETs and a session's own routes are not counted; another address has its own bucket.
    s = made[-1].json()
    auth = {"Authorization": f"Bearer {s['token']}"}
    gets = [cluster.http.get(f"{cluster.url}/sessions/{s['id']}", headers=auth) for _ in range(20)]
    assert {r.status_code for r in gets} == {200}
    assert {cluster.http.get(f"{cluster.url}/skeleton").status_code for _ in range(20)} == {200}
    with _client_from("127.0.0.2", cluster.tls) as other:
        assert cluster.post_session(other).status_code == 201


def test_metrics_and_docs_answer_loopback_only_and_plain_http_is_refused(
    cluster: Cluster,
) -> None:
    """nginx-internal.conf admits loopback (127.0.0.1) only: another address (127.0.0.2, also
    this machine) gets 403 for the metrics and the API docs and 200 elsewhere; /admin/ is
    closed to both; the plain HTTP port answers 403 and proxies nothing."""
    with _client_from("127.0.0.2", cluster.tls) as outside:
        for path in INTERNAL:
            assert cluster.http.get(f"{cluster.url}{path}").status_code == 200, path
            assert outside.get(f"{cluster.url}{path}").status_code == 403, path
        assert outside.get(f"{cluster.url}/skeleton").status_code == 200
        assert outside.get(f"{cluster.url}/docs/oauth2-redirect").status_code == 403
        for http in (cluster.http, outside):
            assert http.post(f"{cluster.url}/admin/drain", json={}).status_code == 404
    with httpx.Client(timeout=20) as plain:
        r = plain.post(f"{cluster.plain_url}/sessions", json={}, headers={"X-API-Key": API_KEY})
        assert r.status_code == 403 and "https://" in r.text
        assert plain.get(f"{cluster.plain_url}/skeleton").status_code == 403
    # Nothing refused here reached a replica.
    refused = [x for x in cluster.upstreams("/") if x[1] in ("403", "404")]
    assert refused and {ports for _, _, ports in refused} == {"-"}, refused


def _client_from(address: str, tls: ssl.SSLContext) -> httpx.Client:
    """An HTTPS client whose connections leave from `address` (any 127.x is this machine)."""
    transport = httpx.HTTPTransport(local_address=address, verify=tls)
    return httpx.Client(timeout=20, transport=transport)


def _metric(cluster: Cluster, url: str, name: str) -> float:
    """One sample of a replica's /metrics, read from the replica directly."""
    text = cluster.http.get(f"{url}/metrics").text
    m = re.search(rf"^{name} (\S+)$", text, re.M)
    assert m is not None, name
    return float(m.group(1))
