"""Streaming speed: whole sampler steps (forward pass, inpainting, posterior, shift) per batch.

`tedi-bench model` times the network alone; this times what a session really costs, through
RollingSampler.step on streams that are already streaming (warm-up done), so the numbers are
the frames per second a server loop can deliver.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
from torch import Tensor

from tedi_core.model.checkpoint import TediModel
from tedi_core.model.onnx import OnnxNetwork
from tedi_core.sampling.sampler import Backend, Precision, RollingSampler


@dataclass(frozen=True)
class SamplerBenchRow:
    streams: int
    frames_per_step: int
    ms_per_step_p50: float
    ms_per_step_p99: float
    frames_per_s_total: float
    frames_per_s_per_stream: float


def bench_sampler(
    model: TediModel,
    streams: Sequence[int] = (1, 8),
    frames_per_step: Sequence[int] | None = None,
    steps: int = 50,
    on_row: Callable[[SamplerBenchRow], None] | None = None,
    precision: Precision = "float32",
    labels: Tensor | None = None,
    guidance: float | None = None,
    backend: Backend = "torch",
    threads: int = 1,
) -> list[SamplerBenchRow]:
    """Seconds per step of `streams` streams; `labels` (2,) ids and `guidance` as in
    RollingSampler.start (a conditioned model's streams at w != 1 cost two network rows);
    `backend` "onnx" runs the network's passes in ONNX Runtime with `threads` intra-op threads,
    as the server does (tedi_core/model/onnx.py); "torch" runs it eagerly with torch's threads."""
    if steps < 1 or any(b < 1 for b in streams):
        raise ValueError("steps and stream counts must be positive")
    rows = []
    device = next(model.network.parameters()).device  # where load_model put it
    shared: Backend | OnnxNetwork = backend
    if backend == "onnx":
        shared = OnnxNetwork(model.network, model.config.window, threads=threads)
    for s in frames_per_step or model.config.frames_per_step:
        sampler = RollingSampler(model, s, device=device, precision=precision, backend=shared)
        for b in streams:
            batch = [sampler.start(seed, labels=labels, guidance=guidance) for seed in range(b)]
            for _ in range(sampler.warmup_steps(batch[0]) + 2):
                sampler.step(batch)
            times = []
            for _ in range(steps):
                start = time.perf_counter()
                sampler.step(batch)
                times.append(time.perf_counter() - start)
            p50 = float(np.percentile(times, 50))
            row = SamplerBenchRow(
                b,
                s,
                round(p50 * 1e3, 3),
                round(float(np.percentile(times, 99)) * 1e3, 3),
                round(b * s / p50, 1),
                round(s / p50, 1),
            )
            rows.append(row)
            if on_row is not None:
                on_row(row)
    return rows


def rows_to_dicts(rows: Sequence[SamplerBenchRow]) -> list[dict[str, float]]:
    return [asdict(r) for r in rows]
