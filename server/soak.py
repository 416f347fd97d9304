"""`tedi-bench soak`: N realtime sessions against a real server process for many minutes.

Every `sample_s` seconds it records the server's resident memory (/proc), the engine's step
latency over the interval (the mean and the p99 bucket of `tedi_step_seconds` on /metrics) and
the frames every session received. At the end: frames lost or duplicated (each client checks
its seqs are gap-free), the slowest session's fps, and memory growth after the warm-up (the
first minute, or the first fifth of a shorter run: the history rings fill in TEDI_HISTORY_S),
against a stated bound, `MAX_GROWTH_MB`. `plot()` draws the series.

With `churn_s`, sessions come and go all the time: each of the N clients deletes its session
after a lifetime drawn from [churn_s / 2, 3 churn_s / 2] and creates the next one at once (a
429 at capacity is waited out, as Retry-After says, and counted). The slowest fps of an
interval then counts only sessions that streamed through all of it. With `state_dir`, the
server writes its sessions there for crash recovery (TEDI_STATE_DIR): the session files are
counted at every sample, and none may be left once every session is deleted.
"""

from __future__ import annotations

import asyncio
import math
import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from websockets.asyncio.client import connect

from tedi_server.bench import rss_mb
from tedi_server.frames import decode_message
from tedi_server.process import ServerProcess

MAX_GROWTH_MB = 32.0  # resident memory growth allowed after the warm-up, whatever the length


@dataclass
class Reader:
    """One realtime client (its sessions one after another): frames received, gaps and
    repeats in each session's seqs."""

    received: int = 0
    lost: int = 0
    duplicated: int = 0
    last_seq: int | None = None
    error: str | None = None
    created: int = 0  # sessions made
    refused: int = 0  # creations answered 429 (at capacity), then retried
    since: float = 0.0  # time.monotonic() when the current session's stream began
    streaming: bool = False  # reading a session's stream now

    def begin(self) -> None:
        """A new session: its seqs start over."""
        self.created += 1
        self.last_seq = None
        self.since = time.monotonic()
        self.streaming = True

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
    fps_min: float | None  # slowest session's frames per second over the interval (None:
    # no session streamed through all of it)
    engine_errors: int
    state_files: int | None = None  # session files in TEDI_STATE_DIR (None: not set)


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


async def _read(
    url: str,
    s: int,
    seed: int,
    reader: Reader,
    stop: asyncio.Event,
    churn_s: float | None = None,
) -> None:
    """Create a session, read it at pace=realtime until `stop` (or for a drawn lifetime with
    `churn_s`, then the next one), then delete it."""
    rng = random.Random(seed)
    try:
        async with httpx.AsyncClient(base_url=url, timeout=30) as http:
            while not stop.is_set():
                life = None if churn_s is None else rng.uniform(0.5, 1.5) * churn_s
                r = await http.post(
                    "/sessions", json={"seed": rng.randrange(2**31), "frames_per_step": s}
                )
                if r.status_code == 429:
                    reader.refused += 1
                    await asyncio.sleep(float(r.headers.get("retry-after", "1")))
                    continue
                r.raise_for_status()
                made = r.json()
                stream = f"ws{url[4:]}{made['stream']}?token={made['token']}"
                async with connect(stream, max_queue=64) as ws:
                    await ws.recv()  # hello
                    reader.begin()
                    end = math.inf if life is None else time.monotonic() + life
                    while not stop.is_set() and time.monotonic() < end:
                        reader.take(int(decode_message(await ws.recv())["seq"]))
                    reader.streaming = False
                auth = {"Authorization": f"Bearer {made['token']}"}
                (await http.delete(f"/sessions/{made['id']}", headers=auth)).raise_for_status()
                if churn_s is None:
                    return
    except Exception as err:  # reported, not raised: one failed client must not hide the rest
        reader.error = f"{type(err).__name__}: {err}"


def session_files(state_dir: Path | None) -> int | None:
    """The session files in the server's TEDI_STATE_DIR (None: it has none)."""
    return None if state_dir is None else len(list(state_dir.glob("*.json")))


async def _sample(
    url: str,
    pid: int,
    readers: list[Reader],
    seconds: float,
    sample_s: float,
    log: Any,
    state_dir: Path | None = None,
) -> list[Sample]:
    """A Sample every sample_s seconds for `seconds`."""
    out: list[Sample] = []
    async with httpx.AsyncClient(base_url=url, timeout=30) as http:
        start = last_t = time.monotonic()
        text = (await http.get("/metrics")).text
        last_h, last_counts = Histogram.parse(text, "tedi_step_seconds"), [0] * len(readers)
        last_made = [0] * len(readers)
        while (t := len(out) * sample_s + sample_s) <= seconds + 1e-6:
            await asyncio.sleep(max(0.0, start + t - time.monotonic()))
            text = (await http.get("/metrics")).text
            now, h = time.monotonic(), Histogram.parse(text, "tedi_step_seconds")
            counts, made = [r.received for r in readers], [r.created for r in readers]
            mean, p99 = h.since(last_h)
            fps = [  # sessions that streamed through the whole interval
                (c - b) / (now - last_t)
                for c, b, r, m, n in zip(counts, last_counts, readers, made, last_made, strict=True)
                if m == n and r.since <= last_t and r.streaming
            ]
            errors = int(counter(text, "tedi_engine_errors_total"))
            files = session_files(state_dir)
            sample = Sample(
                round(now - start, 2), rss_mb(pid), mean, p99, min(fps, default=None), errors, files
            )
            out.append(sample)
            log(
                f"{now - start:.0f} s: {sample.rss_mb} MiB, step {mean} ms, fps {sample.fps_min}, "
                f"sessions made {sum(made)}" + ("" if files is None else f", files {files}")
            )
            last_t, last_h, last_counts, last_made = now, h, counts, made
    return out


async def _run(
    url: str,
    pid: int,
    sessions: int,
    seconds: float,
    s: int,
    sample_s: float,
    log: Any,
    churn_s: float | None = None,
    state_dir: Path | None = None,
) -> tuple[list[Reader], list[Sample]]:
    readers = [Reader() for _ in range(sessions)]
    stop = asyncio.Event()
    clients = [
        asyncio.create_task(_read(url, s, i, r, stop, churn_s)) for i, r in enumerate(readers)
    ]
    samples = await _sample(url, pid, readers, seconds, sample_s, log, state_dir)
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
    churn_s: float | None = None,
    state_dir: str | None = None,
) -> dict[str, Any]:
    """Run the soak; the report (figures, targets, every sample) as plain data."""
    if sessions < 1 or minutes <= 0 or sample_s <= 0:
        raise ValueError("--sessions, --minutes and --sample-seconds must be positive")
    if churn_s is not None and churn_s <= 0:
        raise ValueError("--churn-seconds must be positive")
    seconds = minutes * 60
    env = {"TEDI_MAX_SESSIONS": str(max(64, 2 * sessions))}
    folder = None if state_dir is None else Path(state_dir)
    if folder is not None:
        if folder.exists() and any(folder.iterdir()):
            raise ValueError(f"--state-dir {folder} is not empty: give a new or empty folder")
        env["TEDI_STATE_DIR"] = str(folder)
    with ServerProcess(checkpoint, threads, env) as server:
        idle = rss_mb(server.pid)
        log(f"server up on {server.url} (pid {server.pid}), {idle} MiB; {sessions} sessions")
        readers, samples = asyncio.run(
            _run(
                server.url,
                server.pid,
                sessions,
                seconds,
                frames_per_step,
                sample_s,
                log,
                churn_s,
                folder,
            )
        )
        left = _files_left(folder)
        alive = server.alive()
    report = _report(sessions, minutes, frames_per_step, threads, idle, readers, samples, alive)
    report["churn_s"] = churn_s
    report["sessions_created"] = sum(r.created for r in readers)
    report["creations_refused"] = sum(r.refused for r in readers)
    if folder is not None:
        report["state_files_max"] = max((x.state_files or 0) for x in samples) if samples else 0
        report["state_files_left"] = left
        report["targets"]["no session file left after every session is deleted"] = left == 0
    return report


def _files_left(folder: Path | None, wait_s: float = 3.0) -> int | None:
    """Session files still in `folder` after the recovery loop's next passes (it deletes a
    deleted session's file within a second)."""
    deadline = time.monotonic() + wait_s
    while (left := session_files(folder)) and time.monotonic() < deadline:
        time.sleep(0.1)
    return left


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
    fps_min = min((x.fps_min for x in after if x.fps_min is not None), default=0.0)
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
    files = [x.get("state_files") for x in samples]
    panels = 4 if any(f is not None for f in files) else 3
    fig, axes = plt.subplots(panels, 1, figsize=(8, 2.3 * panels), sharex=True)
    axes[0].plot(t, [x["rss_mb"] for x in samples], color="tab:blue")
    axes[0].set_ylabel("server RSS (MiB)")
    axes[1].plot(t, [x["step_ms_mean"] for x in samples], label="mean")
    axes[1].plot(t, [x["step_ms_p99"] for x in samples], label="p99 (bucket edge)")
    axes[1].set_ylabel("engine step (ms)")
    axes[1].legend(loc="upper right")
    axes[2].plot(t, [x["fps_min"] for x in samples], color="tab:green")
    axes[2].set_ylabel("slowest session fps")
    if panels == 4:
        axes[3].plot(t, files, color="tab:purple", drawstyle="steps-post")
        axes[3].set_ylabel("session files")
    axes[-1].set_xlabel("minutes")
    for ax in axes:
        ax.axvline(report["warmup_s"] / 60, color="grey", lw=0.8, ls=":")
        ax.grid(alpha=0.3)
    fig.suptitle(
        f"tedi-bench soak: {report['sessions']} sessions, s = {report['frames_per_step']}, "
        f"{report['minutes']:g} min"
        + ("" if report.get("churn_s") is None else f", {report['sessions_created']} made in all")
        + f"\nlost {report['lost']}, RSS growth "
        f"{report['rss_growth_mb']} MiB after warm-up"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
