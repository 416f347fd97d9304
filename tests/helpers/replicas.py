"""tedi-serve processes behind nginx with the repository's docker/nginx.conf, on loopback ports.

The config is the one docker/compose.yaml mounts, with the files it names beside it
(nginx-internal.conf, and where it serves TLS a self-signed certificate made here with
openssl as certs/tls.crt and tls.key); only its upstream addresses (replica-<tag>:8000) and
listen ports are replaced, as tests/server/test_nginx.py does. The config names two replicas,
a and b, so a cluster has those tags (or one of them).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import ssl
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

from tedi_server.process import free_port
from tests.helpers.checkpoints import save_model
from tests.helpers.models import tiny_model
from tests.helpers.paths import REPO

CONF = REPO / "docker" / "nginx.conf"
NGINX = shutil.which("nginx", path=f"{os.environ.get('PATH', '')}:/usr/sbin:/sbin")
OPENSSL = shutil.which("openssl")
TLS_LISTEN = "listen 443 ssl;"


@dataclass
class Cluster:
    url: str  # nginx: https:// where the config serves TLS, else http://
    replicas: dict[str, str]  # tag -> the replica's own URL
    procs: dict[str, subprocess.Popen[bytes]]  # tag or "nginx" -> process
    logs: dict[str, Path]  # the same keys -> its output (nginx: the access log)
    http: httpx.Client  # trusts the cluster's certificate
    tls: ssl.SSLContext | None  # for WebSocket clients; None without TLS

    @property
    def ws_url(self) -> str:
        return ("wss" if self.tls else "ws") + self.url[self.url.index(":") :]

    def create(self, headers: dict[str, str] | None = None) -> dict[str, Any]:
        r = self.http.post(f"{self.url}/sessions", json={}, headers=headers)
        assert r.status_code == 201, r.text
        return dict(r.json())

    def stream_url(self, session: dict[str, Any], **query: Any) -> str:
        params = "&".join(f"{k}={v}" for k, v in {"token": session["token"], **query}.items())
        return f"{self.ws_url}{session['stream']}?{params}"

    def kill(self, tag: str) -> None:
        """SIGKILL a replica: no shutdown, no last write; the kernel drops its locks."""
        proc = self.procs[tag]
        proc.send_signal(signal.SIGKILL)
        proc.wait()


@contextlib.contextmanager
def cluster(
    tmp_path: Path, env: dict[str, str] | None = None, tags: tuple[str, ...] = ("a", "b")
) -> Iterator[Cluster]:
    """Replicas of the tiny model (TEDI_REPLICA = tag, one thread each, `env` on top) and
    nginx in front; every process is stopped on exit. Needs nginx (and openssl for TLS)."""
    assert NGINX is not None, "nginx is not installed"
    checkpoint = save_model(tiny_model(), tmp_path / "tiny.pt")
    ports = {tag: free_port() for tag in tags}
    procs: dict[str, subprocess.Popen[bytes]] = {}
    logs = {tag: tmp_path / f"replica-{tag}.log" for tag in tags}
    try:
        for tag, port in ports.items():
            procs[tag] = _replica(checkpoint, tag, port, env or {}, logs[tag])
        replicas = {tag: f"http://127.0.0.1:{port}" for tag, port in ports.items()}
        for tag, url in replicas.items():
            wait_for(f"{url}/healthz", procs[tag], logs[tag])
        prefix = tmp_path / "nginx"
        prefix.mkdir()
        url, tls = _configure(prefix, ports)
        logs["nginx"] = prefix / "access.log"
        globals_ = f"daemon off; pid {prefix}/nginx.pid; error_log {prefix}/error.log info;"
        if os.geteuid() == 0:  # as root (CI) the workers would switch to nobody
            globals_ += " user root;"
        nginx = [NGINX, "-p", f"{prefix}/", "-c", f"{prefix}/nginx.conf", "-g", globals_]
        check = subprocess.run([*nginx, "-t"], capture_output=True, text=True)
        assert check.returncode == 0, check.stderr
        with logs["nginx"].open("wb") as out:
            procs["nginx"] = subprocess.Popen(nginx, stdout=out, stderr=subprocess.STDOUT)
        wait_for(f"{url}/healthz", procs["nginx"], prefix / "error.log", tls)
        with httpx.Client(timeout=20, verify=tls or True) as http:
            yield Cluster(url, replicas, procs, logs, http, tls)
    finally:
        for proc in procs.values():
            stop(proc)


def _replica(
    checkpoint: str, tag: str, port: int, env: dict[str, str], log: Path
) -> subprocess.Popen[bytes]:
    full = {
        **os.environ,
        "TEDI_MODEL": checkpoint,
        "TEDI_REPLICA": tag,
        "TEDI_THREADS": "1",
        "OMP_NUM_THREADS": "1",
        **env,
    }
    cmd = [sys.executable, "-m", "tedi_server.cli", "--port", str(port), "--log-level", "info"]
    with log.open("wb") as out:
        return subprocess.Popen(cmd, env=full, stdout=out, stderr=out)


def _configure(prefix: Path, ports: dict[str, int]) -> tuple[str, ssl.SSLContext | None]:
    """nginx.conf and the files it names into `prefix`; nginx's URL and its TLS context."""
    conf = CONF.read_text()
    for tag, port in ports.items():
        assert f"replica-{tag}:8000" in conf, tag
        conf = conf.replace(f"replica-{tag}:8000", f"127.0.0.1:{port}")
    front = free_port()
    tls: ssl.SSLContext | None = None
    if TLS_LISTEN in conf:  # https on 443, plain HTTP on 80 refused
        assert conf.count(TLS_LISTEN) == 1 and conf.count("listen 80;") == 1
        conf = conf.replace(TLS_LISTEN, f"listen 127.0.0.1:{front} ssl;")
        conf = conf.replace("listen 80;", f"listen 127.0.0.1:{free_port()};")
        tls = ssl.create_default_context(cafile=make_certificate(prefix / "certs") / "tls.crt")
    else:
        assert conf.count("listen 8080;") == 1
        conf = conf.replace("listen 8080;", f"listen 127.0.0.1:{front};")
    (prefix / "nginx.conf").write_text(conf)
    for extra in CONF.parent.glob("nginx-*.conf"):  # the files it includes
        shutil.copy(extra, prefix)
    return f"{'https' if tls else 'http'}://127.0.0.1:{front}", tls


def make_certificate(folder: Path) -> Path:
    """A self-signed certificate for 127.0.0.1 and localhost in `folder`: tls.crt, tls.key."""
    assert OPENSSL is not None, "openssl is not installed"
    folder.mkdir(exist_ok=True)
    args = "req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days 1"
    args += " -subj /CN=localhost -addext subjectAltName=IP:127.0.0.1,DNS:localhost"
    cmd = [OPENSSL, *args.split(), "-keyout", str(folder / "tls.key")]
    subprocess.run([*cmd, "-out", str(folder / "tls.crt")], check=True, capture_output=True)
    return folder


def wait_for(
    url: str, proc: subprocess.Popen[bytes], log: Path, tls: ssl.SSLContext | None = None
) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"{proc.args!r} exited {proc.returncode}: {log.read_text()[-2000:]}")
        try:
            if httpx.get(url, timeout=1, verify=tls or True).status_code < 500:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    raise RuntimeError(f"{url} did not answer within 60 s")


def stop(proc: subprocess.Popen[bytes]) -> None:
    """SIGTERM, as `docker compose stop` sends (SIGKILL after 10 s)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
