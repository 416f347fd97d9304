"""`tedi-bench server`: a real server process and N WebSocket clients on loopback.

A creation the server refuses at capacity (429, server/capacity.py) is counted with how fast
it was answered, not as a failure: with `burst`, N sessions are asked for at once to see the
admission at work (the admitted ones must keep real time, the refused be told at once);
without it every session must be admitted.

Phases, in one run:
1. realtime: N clients create a session each at once and read `pace=realtime` for S seconds:
   delivered fps per session, inter-arrival gaps, lost and duplicated frames, time from
   POST /sessions to the first frame, and the server process's CPU;
2. overhead, in `ROUNDS` rounds, each of
   a. raw: RollingSampler.step on N streams in this process (the server is up and idle), the
      batched sampler's frames/s: what the engine could deliver with no server around it,
   b. fast: N new sessions read `pace=fast` for a few seconds: the engine's frames/s through
      the whole server (decode, encode, WebSocket);
   overhead = 1 - sum(fast) / sum(raw). The rounds alternate the two so that the machine's own
   drift in speed from minute to minute (a shared machine's can be large: bench/README.md)
   falls on both alike; `overhead_rounds` gives each round's ratio, their spread is the
   figure's noise.
With `steer_hz` every realtime client also steers its session over the WebSocket at that rate
(a game's stick: its direction turning at STEER_TURN, walk and run speeds in turn every
STEER_SWITCH_S), so the phase measures what live commands cost the frames.
Memory: the server's resident set (RSS) when it is up and idle, and its peak while the N
realtime sessions stream; their difference over N is what a session costs (an upper bound:
the first session also pays the engine's one-off buffers, so two runs at different N give the
marginal cost). A session's history fills in TEDI_HISTORY_S (20 s): run at least that long.
The clients run on the same machine and take CPU from the server: the figures are for this
box as a whole, which is what a one-machine deployment sees.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import statistics
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from websockets.asyncio.client import connect

from tedi_core.bench.sampler import bench_sampler
from tedi_core.model.checkpoint import load_model
from tedi_server.frames import decode_message
from tedi_server.hardware import describe_cpu, serving, thread_counts
from tedi_server.process import ServerProcess
from tedi_server.settings import Settings

ROUNDS = 5  # raw / fast alternations behind the overhead figure
STEER_TURN = math.radians(45.0)  # radians per second a steering client's direction turns
STEER_SWITCH_S = 3.0  # seconds between a steering client's walk and run

TARGETS = {  # bounds of report["targets"] (bench/README.md, `targets`)
    "gap_ms_p99": 50.0,
    "first_frame_ms_p50": 200.0,
    "overhead_ratio": 0.05,
    "refused_ms_max": 100.0,
}


@dataclass
class ClientLog:
    created: float = 0.0
    arrivals: list[float] = field(default_factory=list)
    seqs: list[int] = field(default_factory=list)
    error: str | None = None
    commands: int = 0  # control messages sent
    refused_ms: float | None = None  # the creation was answered 429 (at capacity) this fast


def rss_mb(pid: int) -> float | None:
    """Resident set size of a process in MiB (Linux /proc), None elsewhere."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    for line in status.splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return None


class PeakRss:
    """The peak RSS of a process, sampled every `every_s` in a thread while in the block."""

    def __init__(self, pid: int, every_s: float = 0.25) -> None:
        self.pid, self.every_s = pid, every_s
        self.peak: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> PeakRss:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        while True:
            now = rss_mb(self.pid)
            if now is not None:
                self.peak = now if self.peak is None else max(self.peak, now)
            if self._stop.wait(self.every_s):
                return


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds of a process (Linux /proc), None elsewhere."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


async def _client(
    http: httpx.AsyncClient,
    ws_url: str,
    pace: str,
    seconds: float,
    seed: int | None,
    s: int,
    log: ClientLog,
    labels: dict[str, Any],
    steer_hz: float | None = None,
) -> None:
    try:
        async with http:
            log.created = time.perf_counter()
            body: dict[str, Any] = {"frames_per_step": s, **labels}
            if seed is not None:  # a seeded session warms from scratch (no warm pool)
                body["seed"] = seed
            r = await http.post("/sessions", json=body)
            if r.status_code == 429:  # at capacity (capacity.py): counted, not an error
                log.refused_ms = (time.perf_counter() - log.created) * 1e3
                return
            r.raise_for_status()
            made = r.json()
            stream = f"{ws_url}{made['stream']}?token={made['token']}&pace={pace}"
            gaits = (await http.get("/control")).json()["gaits"] if steer_hz else {}
            async with connect(stream, max_queue=64) as ws:
                await ws.recv()  # hello
                steering = None
                if steer_hz:
                    speeds = (gaits.get("walk", 100.0), gaits.get("run", 250.0))
                    steering = asyncio.create_task(_steer(ws, steer_hz, speeds, log))
                end: float | None = None
                while end is None or time.perf_counter() < end:
                    msg = decode_message(await ws.recv())
                    if msg.get("type") != "frame":
                        log.error = f"the server answered a command: {msg}"
                        continue
                    now = time.perf_counter()
                    if end is None:
                        end = now + seconds
                    log.arrivals.append(now)
                    log.seqs.append(int(msg["seq"]))
                if steering is not None:
                    steering.cancel()
            await http.delete(
                f"/sessions/{made['id']}", headers={"Authorization": f"Bearer {made['token']}"}
            )
    except Exception as err:  # reported, not raised: one failed client must not hide the rest
        log.error = f"{type(err).__name__}: {err}"


async def _steer(ws: Any, hz: float, speeds: tuple[float, float], log: ClientLog) -> None:
    """Send control messages at `hz` until cancelled (the module doc)."""
    start = time.perf_counter()
    while True:
        t = time.perf_counter() - start
        speed = speeds[int(t / STEER_SWITCH_S) % 2]
        angle = STEER_TURN * t
        velocity = [speed * math.sin(angle), speed * math.cos(angle)]
        await ws.send(json.dumps({"type": "control", "velocity": velocity, "facing": None}))
        log.commands += 1
        await asyncio.sleep(1 / hz)


async def _phase(
    url: str,
    sessions: int,
    pace: str,
    seconds: float,
    s: int,
    seeded: bool,
    labels: dict[str, Any],
    steer_hz: float | None = None,
) -> list[ClientLog]:
    ws_url = "ws" + url[4:]
    logs = [ClientLog() for _ in range(sessions)]
    # Every client's HTTP client is made before any clock starts: making one costs this
    # process noticeable CPU (an SSL context, even for http), and made inside the clients they
    # would run one after another and count the others' against the server's first frame.
    clients = [httpx.AsyncClient(base_url=url, timeout=30) for _ in range(sessions)]
    await asyncio.gather(
        *(
            _client(http, ws_url, pace, seconds, i if seeded else None, s, log, labels, steer_hz)
            for i, (http, log) in enumerate(zip(clients, logs, strict=True))
        )
    )
    return logs


def _wait_idle(pid: int, timeout_s: float = 15.0) -> None:
    """Until the process uses under 5 % of a core over 0.25 s (or `timeout_s` has passed)."""
    deadline = time.perf_counter() + timeout_s
    while time.perf_counter() < deadline:
        before = cpu_seconds(pid)
        time.sleep(0.25)
        after = cpu_seconds(pid)
        if before is None or after is None or after - before < 0.05 * 0.25:
            return


def _total_fps(logs: list[ClientLog]) -> float:
    """Frames per second summed over the clients of one phase."""
    return sum(
        (len(x.arrivals) - 1) / (x.arrivals[-1] - x.arrivals[0])
        for x in logs
        if len(x.arrivals) > 1
    )


def _lost_and_duplicated(seqs: list[int]) -> tuple[int, int]:
    if not seqs:
        return 0, 0
    expected = seqs[-1] - seqs[0] + 1
    unique = len(set(seqs))
    return expected - unique, len(seqs) - unique


def bench_server(
    sessions: int,
    seconds: float,
    checkpoint: str | None = None,
    threads: int = 2,
    fast_seconds: float = 15.0,
    log: Any = print,
    frames_per_step: int = 1,
    seeded: bool = False,
    action: str | None = None,
    guidance: float | None = None,
    steer_hz: float | None = None,
    burst: bool = False,
) -> dict[str, Any]:
    """Clients create their sessions as a game would, with no seed (so from the server's warm
    pool, engine.py), or with `seeded` each with its own seed (warmed from scratch); with
    `action` and `guidance` every session asks for them (a conditioned model; w != 1 costs two
    network rows per session and step, and the raw sampler is timed the same way)."""
    labels = {k: v for k, v in (("action", action), ("guidance", guidance)) if v is not None}
    if sessions < 1 or seconds <= 0:
        raise ValueError("--sessions and --seconds must be positive")
    env = {"TEDI_MAX_SESSIONS": os.environ.get("TEDI_MAX_SESSIONS", str(max(64, 2 * sessions)))}
    with ServerProcess(checkpoint, threads, env) as server:
        raw, realtime, fast, cpu, rss = _measure(
            server.url,
            server.pid,
            sessions,
            seconds,
            fast_seconds,
            checkpoint,
            threads,
            log,
            frames_per_step,
            seeded,
            labels,
            steer_hz,
        )
    errors = [x.error for x in realtime + [y for logs in fast for y in logs] if x.error]
    if errors:
        raise RuntimeError(f"{len(errors)} clients failed, first: {errors[0]}")
    refused = [x.refused_ms for x in realtime if x.refused_ms is not None]
    fast_refused = sum(x.refused_ms is not None for logs in fast for x in logs)
    realtime = [x for x in realtime if x.refused_ms is None]
    if not realtime:
        raise RuntimeError(f"the server refused every one of {sessions} sessions at capacity")
    fps = [
        (len(x.arrivals) - 1) / (x.arrivals[-1] - x.arrivals[0])
        for x in realtime
        if len(x.arrivals) > 1
    ]
    gaps = np.concatenate([np.diff(x.arrivals) for x in realtime]) * 1e3
    first = [(x.arrivals[0] - x.created) * 1e3 for x in realtime]
    every = realtime + [x for logs in fast for x in logs]
    lost = sum(_lost_and_duplicated(x.seqs)[0] for x in every)
    dup = sum(_lost_and_duplicated(x.seqs)[1] for x in every)
    idle_rss, peak_rss = rss
    per_session = (
        None if idle_rss is None or peak_rss is None else round((peak_rss - idle_rss) / sessions, 2)
    )
    fast_fps = [_total_fps(logs) for logs in fast]
    fast_total, raw_total = statistics.fmean(fast_fps), statistics.fmean(raw)
    overhead = 1 - fast_total / raw_total
    report: dict[str, Any] = {
        "sessions": sessions,
        "burst": burst,
        "admitted": len(realtime),
        "refused": len(refused),
        "refused_ms_p50": round(statistics.median(refused), 1) if refused else None,
        "refused_ms_max": round(max(refused), 1) if refused else None,
        "fast_phase_refused": fast_refused,  # the overhead rounds' sessions refused at capacity
        "seconds": seconds,
        "threads": threads,
        "device": Settings().device,
        **dict(zip(("precision", "backend"), serving(Settings()), strict=True)),
        "cpu": describe_cpu(),
        "frames_per_step": frames_per_step,
        "seeded": seeded,
        "labels": labels,
        "steer_hz": steer_hz,
        "control_messages_sent": sum(x.commands for x in realtime),
        "fps_per_session_min": round(min(fps), 2),
        "fps_per_session_median": round(statistics.median(fps), 2),
        "gap_ms_p50": round(float(np.percentile(gaps, 50)), 2),
        "gap_ms_p99": round(float(np.percentile(gaps, 99)), 2),
        "gap_ms_max": round(float(gaps.max()), 2),
        "lost": lost,
        "duplicated": dup,
        "first_frame_ms_p50": round(statistics.median(first), 1),
        "first_frame_ms_max": round(max(first), 1),
        "server_cpu_percent": None if cpu is None else round(cpu, 1),
        "engine_fps_fast": round(fast_total, 1),
        "sampler_fps_raw": round(raw_total, 1),
        "overhead_ratio": round(overhead, 3),
        "overhead_rounds": [round(1 - f / r, 3) for f, r in zip(fast_fps, raw, strict=True)],
        "rss_mb_idle": None if idle_rss is None else round(idle_rss, 1),
        "rss_mb": None if peak_rss is None else round(peak_rss, 1),
        "rss_mb_per_session": per_session,
    }
    report["targets"] = {
        "fps_per_session_min >= 29": min(fps) >= 29.0,
        "gap_ms_p99 < 50": float(np.percentile(gaps, 99)) < TARGETS["gap_ms_p99"],
        "lost == 0": lost == 0,
        "first_frame_ms_p50 < 200": statistics.median(first) < TARGETS["first_frame_ms_p50"],
        "overhead_ratio < 0.05": overhead < TARGETS["overhead_ratio"],
        "refused answered in < 100 ms": max(refused, default=0.0) < TARGETS["refused_ms_max"],
    }
    if not burst:
        report["targets"]["every session admitted"] = not refused and not fast_refused
    return report


def _measure(
    url: str,
    pid: int,
    sessions: int,
    seconds: float,
    fast_seconds: float,
    checkpoint: str | None,
    threads: int,
    log: Any,
    s: int,
    seeded: bool,
    labels: dict[str, Any],
    steer_hz: float | None,
) -> tuple[
    list[float],
    list[ClientLog],
    list[list[ClientLog]],
    float | None,
    tuple[float | None, float | None],
]:
    idle_rss = rss_mb(pid)
    settings = Settings()  # TEDI_DEVICE, TEDI_PRECISION and TEDI_BACKEND, as the server read them
    precision, backend = serving(settings)
    log(f"server up on {url} (pid {pid}, RSS {idle_rss} MiB)")
    import torch  # the raw phases run here, with the server's thread count

    torch_threads, network_threads = thread_counts(threads)  # as the server's (app.py)
    torch.set_num_threads(torch_threads)
    model = load_model(checkpoint, device=settings.device)
    ids = model.config.vocabulary.encode(labels["action"]) if "action" in labels else None

    def raw_fps(sessions: int) -> float:
        rows = bench_sampler(
            model,
            [sessions],
            [s],
            steps=50,
            precision=precision,
            labels=ids,
            guidance=labels.get("guidance"),
            backend=backend,
            threads=network_threads,
        )
        return rows[0].frames_per_s_total

    log(f"realtime phase: {sessions} sessions for {seconds:g} s")
    _wait_idle(pid)  # a server that has just started is still calibrating and filling its pool
    cpu0, t0 = cpu_seconds(pid), time.perf_counter()
    with PeakRss(pid) as peak:
        realtime = asyncio.run(
            _phase(url, sessions, "realtime", seconds, s, seeded, labels, steer_hz)
        )
    cpu1, t1 = cpu_seconds(pid), time.perf_counter()
    cpu = None if cpu0 is None or cpu1 is None else 100 * (cpu1 - cpu0) / (t1 - t0)
    admitted = sum(x.refused_ms is None for x in realtime)  # the overhead at what was admitted
    raw, fast = [], []
    for r in range(ROUNDS):
        log(f"overhead round {r + 1}/{ROUNDS}: raw sampler, then {admitted} fast sessions")
        _wait_idle(pid)  # the server refills its warm pool after each phase: not during raw
        raw.append(raw_fps(max(1, admitted)))
        fast.append(
            asyncio.run(_phase(url, admitted, "fast", fast_seconds / ROUNDS, s, seeded, labels))
        )
    return raw, realtime, fast, cpu, (idle_rss, peak.peak)
