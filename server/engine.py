"""The engine: one thread that steps every session needing frames, batched per tick.

Each tick takes the sessions whose next frame is wanted (a client is within `lookahead` frames
of it, session.py), groups them by frames per step (streams of one s share one staircase, so
each group is one forward pass of up to `max_batch` streams), steps them, decodes the popped
frames and appends them to the sessions' rings. The event loop is told through
`call_soon_threadsafe`, so it is never blocked by the model. Sessions join and leave between
ticks; the lock is held for a whole tick and by every request that changes a stream (in a
worker thread: the event loop never waits for it).

Decoding overlaps stepping. The popped frames of a batch are decoded (features to rotations,
positions, the foot lock) by one decoder thread while the engine thread runs the next forward
pass: the network's kernels release the GIL, so on two cores the decoding costs the engine
little. One batch is in flight at a time, in order; `Session.in_flight` counts its frames, so
the lookahead is not overrun, and `locked` waits for it first, so a request always sees a
session's frames and stream agree.

Backend (TEDI_BACKEND; auto: ONNX Runtime for float32 on a CPU). Between two kernels of an
eager forward pass the engine thread runs Python and needs the GIL back; whenever the decoder
thread or the event loop holds it then, the engine waits (up to the interpreter's switch
interval). ONNX Runtime (tedi_core/model/onnx.py) holds no GIL for the whole pass and is faster
on a CPU. One OnnxNetwork serves the samplers of every frames-per-step; `start` runs each
sampler's first pass (`prepare`) before the server takes its first request.

Warm pool. A cold start costs `warmup_steps` forward passes before its first frame, and a burst
of new sessions shares those passes with every other session. So when it has nothing else to do
the engine keeps `warm_pool` streams of each frames-per-step already warmed to the staircase,
each from a fresh random seed, and a session created with no seed or primer takes one
(`take_warm`, which puts its labels on at once): its first frame is one step away. The pool is
refilled only while no new session is starting (`Session.starting`: its first client is on the
way, or its lookahead is still filling; `STARTING_S` at most): in a burst of creations a refill
pass would run ahead of the new sessions' first steps.
A pooled stream is the stream a session created with its seed would have, up to float rounding
(the pool warms streams in batches, and the CPU kernels may round a batch differently from a
single stream), so the seed a session reports still reproduces its (unlabelled) motion.

Isolation. A batched step that raises puts every stream back as it was (Stream.save and
restore) and steps each alone, so one failing stream costs the others one retry. The measured
overheads of decoding, tracing and the pool are in docs/reliability.md.
"""

from __future__ import annotations

import asyncio
import logging
import secrets
import threading
import time
from collections import defaultdict, deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, TypeVar

import torch
from torch import Tensor

from tedi_core.data.primer import Primer
from tedi_core.model.advice import check_guidance
from tedi_core.model.checkpoint import TediModel
from tedi_core.model.onnx import OnnxNetwork
from tedi_core.model.unet import Unet1D
from tedi_core.sampling.footlock import FootLock, FootLockConfig, foot_lock_for
from tedi_core.sampling.inpainting import Controller
from tedi_core.sampling.sampler import Backend, Precision, RollingSampler, StepOutput, Stream
from tedi_server import steering
from tedi_server.capacity import BUDGET, CALIBRATION_ROWS, Capacity, Group, Load, network_rows
from tedi_server.errors import ApiError
from tedi_server.frames import decode_frames
from tedi_server.metrics import Metrics
from tedi_server.session import Session

T = TypeVar("T")
log = logging.getLogger("tedi_server.engine")


class Engine:
    def __init__(
        self,
        model: TediModel,
        metrics: Metrics,
        device: str = "cpu",
        max_batch: int = 64,
        lookahead: int = 8,
        warmup_steps: int = 4,
        foot_lock: FootLockConfig | None = None,
        precision: Precision = "float32",
        warm_pool: int = 0,
        backend: Backend = "torch",
        threads: int = 1,
        capacity_budget: float = BUDGET,
        control_rate: float = 60.0,
    ) -> None:
        self.model = model
        self.control_rate = control_rate  # live commands applied per session per second
        self.metrics = metrics
        self.device = torch.device(device)
        self.max_batch = max_batch
        self.lookahead = lookahead
        self.foot_lock = foot_lock  # None: streams go out as generated
        self.conditioned = model.config.unet.conditioned  # frames carry their labels
        # one ONNX Runtime session of the network for every frames-per-step (threads: its
        # intra-op threads, as torch's for an eager network)
        network = model.network.to(self.device)
        shared: Backend | OnnxNetwork = backend
        if backend == "onnx" and isinstance(network, Unet1D):  # a test's module runs eagerly
            try:
                shared = OnnxNetwork(network, model.config.window, threads=max(1, threads))
            except Exception:  # any failure of the exporter: serve in torch rather than not at all
                log.warning(
                    "the ONNX backend failed to start; the network runs in torch", exc_info=True
                )
                shared = "torch"
        self.samplers = {
            s: RollingSampler(model, s, device=self.device, precision=precision, backend=shared)
            for s in model.config.frames_per_step
        }
        self.backend: Backend = "onnx" if isinstance(shared, OnnxNetwork) else "torch"
        self.precision = precision
        k = model.config.window
        self.warmup_stride = {  # levels per warm-up step so a start takes `warmup_steps` passes
            s: max(1, min(k - s, -(-(k - s) // warmup_steps))) for s in self.samplers
        }
        self.lock = threading.Lock()
        self.sessions: dict[str, Session] = {}
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self.ticks = 0
        self.frames_total = 0
        self.warm_pool = warm_pool  # warmed streams kept per frames-per-step (0: none)
        self._pool: dict[int, deque[tuple[int, Stream]]] = {s: deque() for s in self.samplers}
        self._warming: list[tuple[int, int, Stream]] = []  # (s, seed, stream) being warmed
        # what this machine streams in real time, calibrated by start() (capacity.py)
        self.capacity = Capacity(model.config.fps, budget=capacity_budget)
        self._decoder = ThreadPoolExecutor(1, thread_name_prefix="tedi-decode")
        self._decoding: Future[None] | None = None  # the batch being decoded

    # -- life cycle -------------------------------------------------------------------------
    def start(self, loop: asyncio.AbstractEventLoop, calibrate: bool = True) -> None:
        for sampler in self.samplers.values():
            sampler.prepare()  # the backend's first pass, before the server takes a request
        if calibrate:
            self.calibrate()
        self._loop = loop
        self._thread = threading.Thread(target=self._run, name="tedi-engine", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        self._decoder.shutdown(wait=True)

    def wake(self) -> None:
        """A client moved or a session changed: run a tick soon."""
        self._wake.set()

    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # -- capacity (capacity.py) ---------------------------------------------------------------
    @torch.inference_mode()
    def calibrate(self, repeats: int = 3) -> None:
        """Time steady steps at CALIBRATION_ROWS rows per frames-per-step, and the decoding
        of 1 and 8 sessions' frames, and fit the capacity to them (before the engine runs)."""
        most = max(CALIBRATION_ROWS)
        steps: dict[int, list[tuple[int, float]]] = {}
        decodes: list[tuple[int, float]] = []
        for s, sampler in self.samplers.items():
            streams = [
                sampler.start(seed, warmup_stride=self.model.config.window - s)
                for seed in range(most)
            ]
            while sampler.warmup_steps(streams[0]) > 0:
                sampler.step(streams)
            steps[s] = []
            for rows in CALIBRATION_ROWS:
                batch = streams[:rows]
                sampler.step(batch)  # the first call of a batch size may allocate
                steps[s].append((rows, _median_seconds(repeats, sampler.step, batch)))
            for sessions in (1, 8):
                out = sampler.step(streams[:sessions])
                args = (
                    self.model,
                    torch.stack([o.frames for o in out]),  # (B, s, C)
                    torch.zeros(sessions, 2),  # origins
                    [0] * sessions,
                    [1.0] * sessions,
                    [self.new_foot_lock() for _ in range(sessions)],
                )
                decodes.append((sessions * s, _median_seconds(repeats, decode_frames, *args)))
        self.capacity.fit(steps, decodes)

    def load(self, sessions: list[Session] | None = None) -> dict[int, Group]:
        """The live sessions (or `sessions`) grouped by frames per step, with their rows."""
        groups: dict[int, Group] = {}
        for x in list(self.sessions.values()) if sessions is None else sessions:
            groups[x.s] = groups.get(x.s, Group()).plus(self.rows(x.stream))
        return groups

    def rows(self, stream: Stream) -> int:
        """Network rows `stream` takes per step (capacity.network_rows)."""
        labelled = stream.labels is not None and bool(stream.labels.any())
        return network_rows(self.conditioned, labelled, stream.guidance)

    def fits(self, s: int, rows: int, load: Load | None = None) -> bool:
        return self.capacity.fits(self.load() if load is None else load, s, rows)

    # -- sessions (call under no lock; they take it) ----------------------------------------
    def new_stream(
        self,
        seed: int,
        s: int,
        primer: Primer | None,
        labels: Tensor | None = None,
        guidance: float | None = None,
    ) -> tuple[Stream, Controller]:
        """A started stream; `labels` (2,) ids and `guidance` as in RollingSampler.start."""
        sampler = self.samplers[s]
        with torch.inference_mode():
            stream = sampler.start(
                seed,
                None if primer is None else primer.features,
                warmup_stride=self.warmup_stride[s],
                labels=labels,
                guidance=guidance,
            )
        controller = Controller(sampler, stream, None if primer is None else primer.end_xz)
        return stream, controller

    def take_warm(
        self, s: int, labels: Tensor | None = None, guidance: float | None = None
    ) -> tuple[int, Stream, Controller] | None:
        """A pooled stream already at the staircase, with its seed; None if the pool is empty.
        (deque.popleft is atomic: the event loop takes while the engine thread refills.)

        `labels` (2,) are put on every buffer frame at once (RollingSampler.set_labels at the
        head): the pooled buffer was warmed without them, so its first frames move into the
        labels over less than K frames, where a from-scratch start carries them throughout."""
        try:
            seed, stream = self._pool[s].popleft()
        except IndexError:
            return None
        sampler = self.samplers[s]
        if labels is not None and bool(labels.any()):
            sampler.set_labels(stream, labels, stream.head)
        if guidance is not None:
            stream.guidance = check_guidance(guidance)
        return seed, stream, Controller(sampler, stream, None)

    def _refill_pool(self) -> bool:
        """One warm-up step of new streams for the emptiest pool; False if every pool is full.

        Pooled streams are the engine thread's alone until taken, so no lock is needed, and a
        step at a time lets a tick in between: refilling never delays a session's frames by
        more than one forward pass."""
        if not self._warming:
            s, pool = min(self._pool.items(), key=lambda item: len(item[1]))
            missing = self.warm_pool - len(pool)
            if missing <= 0:
                return False
            seeds = [secrets.randbelow(2**63) for _ in range(missing)]
            with torch.inference_mode():
                starts = [
                    self.samplers[s].start(x, warmup_stride=self.warmup_stride[s]) for x in seeds
                ]
            self._warming = [(s, x, st) for x, st in zip(seeds, starts, strict=True)]
        s = self._warming[0][0]
        sampler = self.samplers[s]
        streams = [st for _, _, st in self._warming]
        if sampler.warmup_steps(streams[0]) > 0:
            sampler.step(streams)
        if sampler.warmup_steps(streams[0]) == 0:
            self._pool[s].extend((x, st) for _, x, st in self._warming)
            self._warming = []
        return True

    def new_foot_lock(self, state: dict[str, Any] | None = None) -> FootLock | None:
        """A session's foot lock (from a snapshot's `state`); None when off or legless."""
        return foot_lock_for(self.model.skeleton, self.foot_lock, state)

    # add() and remove() run on the event loop, so they must not wait for a tick (up to tens of
    # milliseconds) on the lock: a burst of creations would queue behind the model. A single
    # dict store or pop is atomic under the GIL, and a tick only reads the dict once, copying
    # its values (`list(...)`, also atomic), so a session added or removed mid-tick simply joins
    # or leaves at the next one. A tick may still append frames to a session removed under
    # it; nobody reads them.
    def add(self, session: Session) -> None:
        self.sessions[session.id] = session
        self.wake()

    def remove(self, session_id: str) -> Session | None:
        session = self.sessions.pop(session_id, None)
        if session is not None:
            session.closed = True
        return session

    def locked(self, fn: Callable[[], T]) -> T:
        """Run `fn` between ticks (a request changing a stream); wakes the engine after."""
        with self.lock:
            self._flush()
            out = fn()
        self.wake()
        return out

    # -- the loop ---------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.clear()
            try:
                worked = self.tick()
            except Exception:  # a bug must not end every session: log it, count it, go on
                log.exception("engine tick failed")
                self.metrics.engine_errors.inc()
                time.sleep(0.05)
                continue
            if not worked and not self._refill_idle():
                self._wake.wait(timeout=0.05)

    def _refill_idle(self) -> bool:
        """Refill the warm pool while no session wants frames; True if it did some work."""
        if not self.warm_pool:
            return False
        if any(x.starting(STARTING_S) for x in list(self.sessions.values())):
            return False  # a burst of creations: their first frames come before the pool
        try:
            return self._refill_pool()
        except Exception:
            self._warming = []
            log.exception("warming pooled streams failed")
            self.metrics.engine_errors.inc()
            return False

    def tick(self) -> bool:
        """One batched step of the sessions below their lookahead; False if none was due.

        A tick runs once some session is down to half its lookahead (or has none yet), and
        then tops up every session below its full lookahead, so sessions that consume at the
        same pace are stepped in the same forward passes instead of one after another.
        """
        with self.lock:
            low = max(1, self.lookahead // 2)
            live = list(self.sessions.values())
            for x in live:  # watched, and its lookahead full: no longer starting
                if (
                    not x.primed
                    and x.clients
                    and x.next_seq + x.in_flight >= x.wanted(self.lookahead)
                ):
                    x.primed = True
            self._apply_controls(live)
            if not any(x.next_seq + x.in_flight < x.wanted(low) for x in live):
                return False
            groups: dict[int, list[Session]] = defaultdict(list)
            for session in live:
                if session.next_seq + session.in_flight < session.wanted(self.lookahead):
                    groups[session.s].append(session)
            for s, group in groups.items():
                for i in range(0, len(group), self.max_batch):
                    done = self._step_isolated(s, group[i : i + self.max_batch])
                    self._submit(done)
            self.ticks += 1
        return True

    def _apply_controls(self, live: list[Session]) -> None:
        """Under the lock: each session's newest pending command (steering.py), before the
        step that answers it, if its rate allows (ratelimit.py: else it waits, and its sender
        woke the engine for when it is due); one that fails is logged, the session goes on."""
        now = time.monotonic()
        for x in live:
            command = x.commands.take_due(now, self.control_rate)
            if command is None or x.closed:
                continue
            try:
                rows = self.rows(x.stream)
                steering.apply(x, self.samplers[x.s], command)
                self.metrics.controls_applied.inc()
                if self.rows(x.stream) > rows and not self.capacity.holds(self.load(live)):
                    # the command's gait labelled a stream with guidance: a second pass the
                    # capacity has no room for, so it follows its label unguided (one pass)
                    x.stream.guidance = 1.0
                    log.info("session %s: gait label at guidance 1 (at capacity)", x.id)
            except (ApiError, ValueError):
                log.warning("session %s: a control message was refused", x.id, exc_info=True)

    # -- decoding, one batch in flight ------------------------------------------------------
    def _submit(self, done: list[tuple[Session, StepOutput]]) -> None:
        """Hand a stepped batch to the decoder, once the batch before it is decoded."""
        self._flush()
        if not done:
            return
        for session, out in done:
            session.in_flight = int(out.frames.shape[0])
        self._decoding = self._decoder.submit(self._decode_batch, done)

    def _decode_batch(self, done: list[tuple[Session, StepOutput]]) -> None:
        try:
            changed = self._decode_isolated(done)
        finally:
            for session, _ in done:
                session.in_flight = 0
        self._notify(changed)

    def _flush(self) -> None:
        """Wait for the batch being decoded (the engine thread, or a request under the lock)."""
        decoding, self._decoding = self._decoding, None
        if decoding is not None:
            decoding.result()

    # -- isolation: one failing stream must not stop the others -----------------------------
    def _step_isolated(self, s: int, batch: list[Session]) -> list[tuple[Session, StepOutput]]:
        """Step `batch` as one forward pass; if that raises, put every stream back as it was
        and step each alone, so a stream that keeps failing costs the others one retry.

        A session failing alone MAX_FAILURES times in a row is closed (Session.error)."""
        sampler = self.samplers[s]
        saved = [x.stream.save() for x in batch]
        started = time.perf_counter()
        try:
            outputs = sampler.step([x.stream for x in batch])
        except Exception:
            log.exception("engine step of %d sessions failed; stepping them one by one", len(batch))
            self.metrics.engine_errors.inc()
            for x, state in zip(batch, saved, strict=True):
                x.stream.restore(state)
            return [pair for x in batch if (pair := self._step_alone(sampler, x)) is not None]
        seconds = time.perf_counter() - started
        self.metrics.step_seconds.observe(seconds)
        self.metrics.batch_size.observe(len(batch))
        if all(o.emitted for o in outputs):  # a steady step: the capacity's fit follows it
            self.capacity.observe(s, sum(self.rows(x.stream) for x in batch), seconds)
        for x in batch:
            x.failures = 0
        return [(x, o) for x, o in zip(batch, outputs, strict=True) if o.emitted]

    def _step_alone(self, sampler: RollingSampler, x: Session) -> tuple[Session, StepOutput] | None:
        saved = x.stream.save()
        try:
            out = sampler.step([x.stream])[0]
        except Exception as err:
            x.stream.restore(saved)
            x.failures += 1
            log.warning("session %s: step failed (%d in a row): %s", x.id, x.failures, err)
            if x.failures >= MAX_FAILURES:
                self._fail(x, f"{type(err).__name__}: {err}")
            return None
        x.failures = 0
        return (x, out) if out.emitted else None

    def _decode_isolated(self, done: list[tuple[Session, StepOutput]]) -> list[Session]:
        """Decode the popped frames of every session together, else one by one; a session
        whose frames cannot be decoded is closed (its frames are gone: a gap otherwise)."""
        if not done:
            return []
        try:
            return self._decode(done)
        except Exception:
            log.exception("decoding %d sessions failed; decoding them one by one", len(done))
            self.metrics.engine_errors.inc()
        changed = []
        for pair in done:
            try:
                changed += self._decode([pair])
            except Exception as err:
                self._fail(pair[0], f"{type(err).__name__}: {err}")
        return changed

    def _decode(self, done: list[tuple[Session, StepOutput]]) -> list[Session]:
        frames, origins = decode_frames(
            self.model,
            torch.stack([o.frames for _, o in done]),
            torch.stack([x.origin for x, _ in done]),
            [x.next_seq for x, _ in done],
            [x.fps for x, _ in done],
            [x.foot_lock for x, _ in done],
            [x.guide_spans() for x, _ in done],
            label_ids=torch.stack([_ids(o) for _, o in done]) if self.conditioned else None,
        )
        for (session, _), new, origin in zip(done, frames, origins, strict=True):
            session.append(new, origin)
        count = sum(len(f) for f in frames)
        self.frames_total += count
        self.metrics.frames.inc(count)
        return [session for session, _ in done]

    def _fail(self, session: Session, reason: str) -> None:
        """Give up on `session`: closed, out of the engine, its clients told (stream.py: 1011)."""
        log.error("session %s closed by an engine failure: %s", session.id, reason)
        self.metrics.engine_errors.inc()
        session.error = reason
        self.remove(session.id)
        self._notify([session])

    def _notify(self, sessions: list[Session]) -> None:
        loop = self._loop
        if loop is not None:
            for session in sessions:
                loop.call_soon_threadsafe(session.notify)


MAX_FAILURES = 3  # a session whose step fails alone this many times in a row is closed
STARTING_S = 2.0  # a new session holds the pool's refill this long at most (Session.starting)


def _ids(out: StepOutput) -> Tensor:
    """(2, s) the labels the popped frames were made with."""
    if out.labels is None:
        raise ValueError("a conditioned model's step output carries no labels")
    return out.labels


def _median_seconds(repeats: int, fn: Callable[..., object], *args: Any) -> float:
    """The median wall time of `repeats` calls of fn(*args)."""
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - started)
    return sorted(times)[len(times) // 2]
