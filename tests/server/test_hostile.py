"""Hostile uploads against a real server process: bad BVH and bad JSON of every kind
(tests/server/hostile/, plus huge ones generated here), bodies of 100 MB, slow uploads.

Each is refused with its 4xx within a bounded time; the server's peak memory stays bounded;
all the while a realtime stream loses no frame and /healthz keeps answering quickly.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest

from tedi_server.process import ServerProcess
from tests.helpers.checkpoints import save_model
from tests.helpers.models import tiny_model
from tests.helpers.probes import HealthProbe, Watcher
from tests.helpers.synthetic import clip_bvh

CORPUS = Path(__file__).parent / "hostile"
REFUSED = {  # every other file: 422
    "bomb-frame-time.bvh": 413,
    "fps-bomb.json": 413,
    "fps-denormal.json": 413,  # its resampled length overflows a float: was a 500
}
SECONDS = 5.0  # the longest any refusal may take on a busy 2-core CPU
BODY_TIMEOUT_S = 2.0
MAX_PEAK_GROWTH_MB = 300.0  # the server's peak RSS over the whole module, above its start


@dataclass
class Target:
    server: ServerProcess
    http: httpx.Client
    session: dict[str, Any]
    rss_start_mb: float | None

    @property
    def primer(self) -> str:
        return f"/sessions/{self.session['id']}/primer"

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.session['token']}"}


@pytest.fixture(scope="module")
def target(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Target]:
    env = {"TEDI_BODY_TIMEOUT_S": str(BODY_TIMEOUT_S)}
    checkpoint = save_model(tiny_model(), tmp_path_factory.mktemp("hostile") / "tiny.pt")
    with ServerProcess(checkpoint, env=env) as server, httpx.Client(base_url=server.url) as http:
        http.timeout = httpx.Timeout(60)
        session = http.post("/sessions", json={"seed": 1}).json()
        yield Target(server, http, session, _peak_rss_mb(server.pid))


@pytest.fixture(scope="module")
def probes(target: Target) -> Iterator[tuple[Watcher, HealthProbe]]:
    made = target.http.post("/sessions", json={"seed": 2}).json()
    watcher = Watcher(f"ws{target.server.url[4:]}{made['stream']}?token={made['token']}")
    health = HealthProbe(target.server.url)
    watcher.start()
    health.start()
    yield watcher, health


def _peak_rss_mb(pid: int) -> float | None:
    """The process's peak resident set (VmHWM) in MiB, None off Linux."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    line = next(x for x in status.splitlines() if x.startswith("VmHWM:"))
    return int(line.split()[1]) / 1024


def _refused(r: httpx.Response, status: int, started: float) -> dict[str, Any]:
    assert r.status_code == status, r.text[:300]
    assert time.monotonic() - started < SECONDS
    body = r.json()
    assert isinstance(body["error"], str) and isinstance(body["message"], str)
    return dict(body)


@pytest.mark.parametrize("name", sorted(p.name for p in CORPUS.iterdir()))
def test_every_file_of_the_corpus_is_refused(
    target: Target, probes: tuple[Watcher, HealthProbe], name: str
) -> None:
    data = (CORPUS / name).read_bytes()
    started = time.monotonic()
    if name.endswith(".bvh"):
        r = target.http.put(target.primer, headers=target.auth, json={"bvh": data.decode()})
    else:
        headers = {**target.auth, "Content-Type": "application/json"}
        r = target.http.put(target.primer, headers=headers, content=data)
    _refused(r, REFUSED.get(name, 422), started)


def _skeleton_bvh(joints: int, nested: bool) -> str:
    """A hierarchy of `joints` joints: a flat fan under the root, or a chain that deep."""
    parts = [
        "HIERARCHY",
        "ROOT Hips",
        "{",
        "OFFSET 0 0 0",
        "CHANNELS 3 Zrotation Xrotation Yrotation",
    ]
    for j in range(joints - 1):
        parts += [f"JOINT j{j}", "{", "OFFSET 0 1 0", "CHANNELS 0"]
        if not nested:
            parts.append("}")
    parts += ["}"] * ((joints - 1 if nested else 0) + 1)
    parts += ["MOTION", "Frames: 1", "Frame Time: 0.0333333", "0 0 0"]
    return "\n".join(parts)


def _repeated_frames(frames: int) -> str:
    """The model's skeleton with one frame repeated: a small file of many frames."""
    head = clip_bvh(2).split("MOTION")[0]
    line = " ".join(["0"] * 24)
    return head + f"MOTION\nFrames: {frames}\nFrame Time: 0.0333333\n" + "\n".join([line] * frames)


@pytest.mark.parametrize(
    ("what", "make", "status"),
    [
        ("10^6 joints", lambda: _skeleton_bvh(10**6, nested=False), 413),
        ("60,000 joints", lambda: _skeleton_bvh(60_000, nested=False), 422),
        ("a hierarchy 30,000 deep", lambda: _skeleton_bvh(30_000, nested=True), 422),
        ("one frame repeated 80,000 times", lambda: _repeated_frames(80_000), 413),
    ],
)
def test_huge_bvh_is_refused(
    target: Target, probes: tuple[Watcher, HealthProbe], what: str, make: Any, status: int
) -> None:
    body = json.dumps({"bvh": make()}).encode()
    started = time.monotonic()
    headers = {**target.auth, "Content-Type": "application/json"}
    _refused(target.http.put(target.primer, headers=headers, content=body), status, started)


@pytest.mark.parametrize(
    ("what", "body"),
    [
        ("nested 100,000 deep", "[" * 100_000 + "]" * 100_000),
        ("an integer of 5,000 digits", '{"frame": ' + "9" * 5000 + ', "clip": "x"}'),
        ("a frame far beyond int64", '{"frame": ' + "9" * 40 + ', "clip": "x"}'),
    ],
)
def test_hostile_json_is_refused(
    target: Target, probes: tuple[Watcher, HealthProbe], what: str, body: str
) -> None:
    started = time.monotonic()
    headers = {**target.auth, "Content-Type": "application/json"}
    guides = f"/sessions/{target.session['id']}/guides"
    r = target.http.post(guides, headers=headers, content=body.encode())
    assert r.status_code in (404, 409, 422), r.text[:300]
    _refused(r, r.status_code, started)


@pytest.mark.parametrize(
    ("where", "key", "value"),
    [
        ((), "seed", -1),
        ((), "offset", 1e308),
        ((), "next_seq", 10**40),
        ((), "trajectory", [1e308, 1]),
        ((), "history", [1]),
        ((), "controller", None),
        (("stream",), "head", -(10**6)),  # a million forward passes for no frame
        (("stream",), "warmup_stride", -5),  # every engine tick would fail, every session stall
        (("stream",), "warmup_stride", 0),
        (("stream",), "generator", {"dtype": "uint8", "shape": [3], "data": "AAAA"}),
    ],
)
def test_a_doctored_snapshot_is_refused(
    target: Target,
    probes: tuple[Watcher, HealthProbe],
    where: tuple[str, ...],
    key: str,
    value: Any,
) -> None:
    snap = target.http.get(f"/sessions/{target.session['id']}/snapshot", headers=target.auth)
    data = snap.json()
    part = data
    for name in where:
        part = part[name]
    part[key] = value
    started = time.monotonic()
    r = target.http.post("/sessions", json={"snapshot": data})
    assert "snapshot refused" in _refused(r, 422, started)["message"]


def _raw(url: str, head: str, body_parts: Iterator[bytes], pause_s: float = 0.0) -> bytes:
    """Send a request over a plain socket, the body in parts; the server's whole answer."""
    host, port = url.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port)), timeout=SECONDS + BODY_TIMEOUT_S) as sock:
        sock.sendall(head.encode())
        try:
            for part in body_parts:
                sock.sendall(part)
                time.sleep(pause_s)
        except OSError:
            pass  # the server answered and closed while the body was still coming
        out = b""
        while chunk := sock.recv(65536):
            out += chunk
    return out


def _head(target: Target, length: int | None) -> str:
    size = f"Content-Length: {length}" if length is not None else "Transfer-Encoding: chunked"
    return (
        f"PUT {target.primer} HTTP/1.1\r\nHost: 127.0.0.1\r\n"
        f"Authorization: Bearer {target.session['token']}\r\n"
        f"Content-Type: application/json\r\n{size}\r\n\r\n"
    )


def test_a_100_mb_body_is_refused_before_it_is_read(
    target: Target, probes: tuple[Watcher, HealthProbe]
) -> None:
    started = time.monotonic()
    parts = (b"x" * 65536 for _ in range(100 * 16))  # 100 MiB, stops when the server closes
    answer = _raw(target.server.url, _head(target, 100 * 2**20), parts)
    assert answer.startswith(b"HTTP/1.1 413"), answer[:200]
    assert b'"limit_bytes"' in answer and time.monotonic() - started < SECONDS


def test_a_chunked_body_is_cut_at_the_limit(
    target: Target, probes: tuple[Watcher, HealthProbe]
) -> None:
    chunk = b"10000\r\n" + b" " * 65536 + b"\r\n"
    answer = _raw(target.server.url, _head(target, None), (chunk for _ in range(200)))
    assert answer.startswith(b"HTTP/1.1 413"), answer[:200]


def test_slow_uploads_time_out_and_hold_nothing(
    target: Target, probes: tuple[Watcher, HealthProbe]
) -> None:
    answers: list[bytes] = []

    def slow() -> None:
        parts = (b" " for _ in range(1000))  # 1,000 bytes, one every 0.1 s: 100 s
        answers.append(_raw(target.server.url, _head(target, 1000), parts, pause_s=0.1))

    started = time.monotonic()
    clients = [threading.Thread(target=slow) for _ in range(20)]
    for c in clients:
        c.start()
    for c in clients:
        c.join(timeout=30)
    assert len(answers) == 20
    assert all(a.startswith(b"HTTP/1.1 408") for a in answers), answers[0][:200]
    assert time.monotonic() - started < BODY_TIMEOUT_S + SECONDS


def test_the_server_stayed_responsive_and_bounded_throughout(
    target: Target, probes: tuple[Watcher, HealthProbe]
) -> None:
    watcher, health = probes
    watcher.finish()
    health.finish(slowest_s=2.0)
    assert target.server.alive()
    assert target.http.get("/healthz").json()["status"] == "ok"
    peak, start = _peak_rss_mb(target.server.pid), target.rss_start_mb
    if peak is not None and start is not None:
        assert peak - start < MAX_PEAK_GROWTH_MB, f"peak RSS {start:.0f} -> {peak:.0f} MiB"
