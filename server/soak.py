"""`tedi-bench soak`: N realtime sessions against a real server process for many minutes.

Every `sample_s` seconds it records the server's resident memory (/proc), the engine's step
latency over the interval (the mean and the p99 bucket of `tedi_step_seconds` on /metrics) and
the frames every session received. At the end: frames lost or duplicated (each client checks
its seqs are gap-free), the slowest session's fps, and memory growth after the warm-up (the
first minute, or the first fifth of a shorter run: the history rings fill in TEDI_HISTORY_S),
against a stated bound, `MAX_GROWTH_MB`. `plot()` draws the series.
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass, field
from typing import Any

import httpx
from websockets.asyncio.client import connect

from tedi_server.bench import rss_mb
from tedi_server.frames import decode_message
from tedi_server.process import ServerProcess

MAX_GROWTH_MB = 32.0  # resident memory growth allowed after the warm-up, whatever the length


@dataclass
class Reader:
    """One realtime client: frames received, gaps and repeats in its seqs."""

    received: int = 0
    lost: int = 0
    duplicated: int = 0
    last_seq: int | None = None
    error: str | None = None

    def take(self, seq: int) -> None:
        if self.last_seq is not None:
            if seq <= self.last_seq:
                self.duplicated += 1
                return
            self.lost += seq - self.last_seq - 1
        self.last_seq = seq
        self.received += 1


@dataclass
class Sample:
    t_s: float  # since the clients started
    rss_mb: float | None
    step_ms_mean: float | None  # engine steps of the interval
    step_ms_p99: float | None  # upper edge of the bucket holding the interval's 99th percentile
    fps_min: float  # slowest session's received frames per second over the interval
    engine_errors: int


@dataclass
class Histogram:
    """A Prometheus histogram read from /metrics text: cumulative counts per upper bound."""

    buckets: dict[float, float] = field(default_factory=dict)
    count: float = 0.0
    total: float = 0.0

    @classmethod
    def parse(cls, text: str, name: str) -> Histogram:
        h = cls()
        for line in text.splitlines():
            if line.startswith(f"{name}_bucket{{"):
                le = line.split('le="', 1)[1].split('"', 1)[0]
                h.buckets[math.inf if le == "+Inf" else float(le)] = float(line.rsplit(" ", 1)[1])
            elif line.startswith(f"{name}_count "):
                h.count = float(line.rsplit(" ", 1)[1])
            elif line.startswith(f"{name}_sum "):
                h.total = float(line.rsplit(" ", 1)[1])
        return h

    def since(self, before: Histogram) -> tuple[float | None, float | None]:
        """(mean, p99 bucket edge) in ms of the observations made after `before`."""
        n = self.count - before.count
        if n <= 0:
            return None, None
        mean = (self.total - before.total) / n * 1e3
        for edge in sorted(self.buckets):
            if self.buckets[edge] - before.buckets.get(edge, 0.0) >= 0.99 * n:
                return mean, edge * 1e3
        return mean, None


def counter(text: str, name: str) -> float:
    for line in text.splitlines():
        if line.startswith(f"{name} "):
            return float(line.rsplit(" ", 1)[1])
    return 0.0


async def _read(url: str, s: int, seed: int, reader: Reader, stop: asyncio.Event) -> None:
    """Create a session, read it at pace=realtime until `stop`, then delete it."""
    try:
        async with httpx.AsyncClient(base_url=url, timeout=30) as http:
            r = await http.post("/sessions", json={"seed": seed, "frames_per_step": s})
            r.raise_for_status()
            made = r.json()
            stream = f"ws{url[4:]}{made['stream']}?token={made['token']}"
            async with connect(stream, max_queue=64) as ws:
                await ws.recv()  # hello
                while not stop.is_set():
                    reader.take(int(decode_message(await ws.recv())["seq"]))
            auth = {"Authorization": f"Bearer {made['token']}"}
            await http.delete(f"/sessions/{made['id']}", headers=auth)
    except Exception as err:  # reported, not raised: one failed client must not hide the rest
        reader.error = f"{type(err).__name__}: {err}"


async def _sample(
    url: str, pid: int, readers: list[Reader], seconds: float, sample_s: float, log: Any
) -> list[Sample]:
    """A Sample every sample_s seconds for `seconds`."""
    out: list[Sample] = []
    async with httpx.AsyncClient(base_url=url, timeout=30) as http:
        start = last_t = time.monotonic()
        text = (await http.get("/metrics")).text
        last_h, last_counts = Histogram.parse(text, "tedi_step_seconds"), [0] * len(readers)
        while (t := len(out) * sample_s + sample_s) <= seconds + 1e-6:
            await asyncio.sleep(max(0.0, start + t - time.monotonic()))
            text = (await http.get("/metrics")).text
            now, h = time.monotonic(), Histogram.parse(text, "tedi_step_seconds")
            counts = [r.received for r in readers]
            mean, p99 = h.since(last_h)
            fps = [(c - b) / (now - last_t) for c, b in zip(counts, last_counts, strict=True)]
            errors = int(counter(text, "tedi_engine_errors_total"))
            out.append(Sample(round(now - start, 2), rss_mb(pid), mean, p99, min(fps), errors))
            log(f"{now - start:.0f} s: {out[-1].rss_mb} MiB, step {mean} ms, fps {min(fps):.1f}")
            last_t, last_h, last_counts = now, h, counts
    return out


async def _run(
    url: str, pid: int, sessions: int, seconds: float, s: int, sample_s: float, log: Any
) -> tuple[list[Reader], list[Sample]]:
    readers = [Reader() for _ in range(sessions)]
    stop = asyncio.Event()
    clients = [asyncio.create_task(_read(url, s, i, r, stop)) for i, r in enumerate(readers)]
    samples = await _sample(url, pid, readers, seconds, sample_s, log)
    stop.set()
    await asyncio.gather(*clients)
    return readers, samples


def soak(
    sessions: int,
    minutes: float,
    checkpoint: str | None = None,
    threads: int = 1,
    frames_per_step: int = 1,
    sample_s: float = 5.0,
    log: Any = print,
) -> dict[str, Any]:
    """Run the soak; the report (figures, targets, every sample) as plain data."""
    if sessions < 1 or minutes <= 0 or sample_s <= 0:
        raise ValueError("--sessions, --minutes and --sample-seconds must be positive")
    seconds = minutes * 60
    env = {"TEDI_MAX_SESSIONS": str(max(64, 2 * sessions))}
    with ServerProcess(checkpoint, threads, env) as server:
        idle = rss_mb(server.pid)
        log(f"server up on {server.url} (pid {server.pid}), {idle} MiB; {sessions} sessions")
        readers, samples = asyncio.run(
            _run(server.url, server.pid, sessions, seconds, frames_per_step, sample_s, log)
        )
        alive = server.alive()
    return _report(sessions, minutes, frames_per_step, threads, idle, readers, samples, alive)


def _report(
    sessions: int,
    minutes: float,
    s: int,
    threads: int,
    idle: float | None,
    readers: list[Reader],
    samples: list[Sample],
    alive: bool,
) -> dict[str, Any]:
    warm_s = min(60.0, minutes * 60 / 5)
    after = [x for x in samples if x.t_s >= warm_s] or samples[-1:]
    rss = [x.rss_mb for x in after if x.rss_mb is not None]
    growth = round(max(rss) - rss[0], 1) if rss else None
    means = [x.step_ms_mean for x in after if x.step_ms_mean is not None]
    p99s = [x.step_ms_p99 for x in after if x.step_ms_p99 is not None]
    lost = sum(r.lost for r in readers)
    dup = sum(r.duplicated for r in readers)
    errors = [r.error for r in readers if r.error]
    fps_min = min(x.fps_min for x in after)
    engine_errors = samples[-1].engine_errors if samples else 0
    return {
        "sessions": sessions,
        "minutes": minutes,
        "frames_per_step": s,
        "threads": threads,
        "frames_received": sum(r.received for r in readers),
        "lost": lost,
        "duplicated": dup,
        "client_errors": errors,
        "engine_errors": engine_errors,
        "server_alive": alive,
        "fps_min_after_warmup": round(fps_min, 2),
        "warmup_s": warm_s,
        "rss_mb_idle": idle,
        "rss_mb_after_warmup": rss[0] if rss else None,
        "rss_mb_max": max(rss) if rss else None,
        "rss_growth_mb": growth,
        "step_ms_mean": round(sum(means) / len(means), 2) if means else None,
        "step_ms_p99_max": max(p99s) if p99s else None,
        "targets": {
            "lost == 0 and duplicated == 0": lost == 0 and dup == 0,
            "no client error": not errors,
            "no engine error and the server alive": engine_errors == 0 and alive,
            f"rss growth after warm-up <= {MAX_GROWTH_MB:g} MiB": growth is not None
            and growth <= MAX_GROWTH_MB,
            "fps_min_after_warmup >= 29": fps_min >= 29.0,
        },
        "samples": [vars(x) for x in samples],
    }


def plot(report: dict[str, Any], path: str) -> None:
    """RSS, step latency and the slowest session's fps over the run, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    samples = report["samples"]
    t = [x["t_s"] / 60 for x in samples]
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    axes[0].plot(t, [x["rss_mb"] for x in samples], color="tab:blue")
    axes[0].set_ylabel("server RSS (MiB)")
    axes[1].plot(t, [x["step_ms_mean"] for x in samples], label="mean")
    axes[1].plot(t, [x["step_ms_p99"] for x in samples], label="p99 (bucket edge)")
    axes[1].set_ylabel("engine step (ms)")
    axes[1].legend(loc="upper right")
    axes[2].plot(t, [x["fps_min"] for x in samples], color="tab:green")
    axes[2].set_ylabel("slowest session fps")
    axes[2].set_xlabel("minutes")
    for ax in axes:
        ax.axvline(report["warmup_s"] / 60, color="grey", lw=0.8, ls=":")
        ax.grid(alpha=0.3)
    fig.suptitle(
        f"tedi-bench soak: {report['sessions']} sessions, s = {report['frames_per_step']}, "
        f"{report['minutes']:g} min; lost {report['lost']}, RSS growth "
        f"{report['rss_growth_mb']} MiB after warm-up"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
