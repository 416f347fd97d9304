"""How fast the denoiser runs: milliseconds per forward pass and frames generated per second.

One streaming step is one forward pass of the network over the (B, C, K) buffer with the
staircase conditioning of `frames_per_step` (s), embedded once as the streaming sampler does;
each step pops s clean frames per session. So for B sessions:

    frames_per_s_total        = B * s / (p50 seconds per step)
    frames_per_s_per_session  = s / (p50 seconds per step)
    gflop_per_frame           = FLOPs of one batch-1 forward / s / 1e9

FLOPs are those torch.utils.flop_counter counts (matmuls, convolutions, attention); norms and
activations are left out, so the figure is a floor. The conditioning is cached, so its FLOPs are
not part of a step.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor
from torch.utils.flop_counter import FlopCounterMode

from tedi_core.model.checkpoint import TediModel
from tedi_core.model.schedule import staircase
from tedi_core.model.unet import LevelConditioning, Unet1D

__all__ = [
    "TARGETS",
    "Device",
    "ModelBenchReport",
    "ModelBenchRow",
    "Target",
    "TargetCheck",
    "bench_model",
    "check_targets",
    "count_gflop_per_frame",
]

Device = Literal["cpu", "cuda"]


@dataclass(frozen=True)
class ModelBenchRow:
    """The timing of one (batch, frames_per_step) pair."""

    batch: int  # B: sessions served by one forward pass
    frames_per_step: int  # s: frames each session gets per forward pass
    ms_per_step_p50: float  # median wall time of one forward pass, milliseconds
    ms_per_step_p99: float  # 99th percentile of the same
    frames_per_s_total: float  # B * s / p50 seconds: frames produced for all sessions
    frames_per_s_per_session: float  # s / p50 seconds: frames one session receives
    gflop_per_frame: float  # batch-1 forward FLOPs / s, in GFLOP


@dataclass(frozen=True)
class ModelBenchReport:
    """A whole `tedi-bench model` run; `to_dict()` is its JSON form."""

    gflop_per_frame: float  # at s = 1: GFLOP of one batch-1 forward pass
    parameters: int  # network parameters
    window: int  # K
    device: str
    threads: int  # torch CPU threads
    torch: str  # torch version
    results: tuple[ModelBenchRow, ...]

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "results": [asdict(r) for r in self.results]}

    def row(self, batch: int, frames_per_step: int) -> ModelBenchRow | None:
        """The row of (batch, frames_per_step), or None where it was not measured."""
        for r in self.results:
            if (r.batch, r.frames_per_step) == (batch, frames_per_step):
                return r
        return None


@dataclass(frozen=True)
class Target:
    """A real-time requirement: at (batch, s), `frames_per_s_<measure>` >= minimum."""

    name: str
    batch: int
    frames_per_step: int
    measure: Literal["total", "per_session"]
    minimum: float  # frames per second


@dataclass(frozen=True)
class TargetCheck:
    target: Target
    value: float  # measured frames per second
    met: bool


TARGETS = (
    Target("one session at 60 fps", 1, 1, "per_session", 60.0),
    Target("8 sessions at 240 fps total", 8, 1, "total", 240.0),
)


def check_targets(
    report: ModelBenchReport, targets: Sequence[Target] = TARGETS
) -> list[TargetCheck]:
    """Each target whose row was measured, with whether it holds; unmeasured ones are left out."""
    checks = []
    for target in targets:
        row = report.row(target.batch, target.frames_per_step)
        if row is None:
            continue
        value = (
            row.frames_per_s_total if target.measure == "total" else row.frames_per_s_per_session
        )
        checks.append(TargetCheck(target, value, value >= target.minimum))
    return checks


def staircase_conditioning(
    network: Unet1D, window: int, frames_per_step: int, device: torch.device
) -> LevelConditioning:
    """The cached level embedding of the inference staircase, batch 1 (serves any batch)."""
    levels = staircase(window, frames_per_step).unsqueeze(0).to(device)  # (1, K)
    with torch.inference_mode():
        return network.embed_levels(levels)


def count_gflop_per_frame(
    network: Unet1D, cond: LevelConditioning, frames_per_step: int, device: torch.device
) -> float:
    """GFLOP of one batch-1 forward pass with `cond`, per generated frame (divided by s)."""
    x = torch.randn(1, network.config.channels, cond.num_frames, device=device)  # (1, C, K)
    counter = FlopCounterMode(display=False)
    with torch.inference_mode(), counter:
        network(x, cond=cond)
    return counter.get_total_flops() / frames_per_step / 1e9


def time_steps(
    network: Unet1D, x: Tensor, cond: LevelConditioning, steps: int, warmup: int
) -> list[float]:
    """Wall seconds of each of `steps` forward passes on x (B, C, K), after `warmup` untimed."""
    cuda = x.device.type == "cuda"
    times = []
    with torch.inference_mode():
        for i in range(warmup + steps):
            start = time.perf_counter()
            network(x, cond=cond)
            if cuda:
                torch.cuda.synchronize(x.device)  # kernels are async: wait before reading the clock
            if i >= warmup:
                times.append(time.perf_counter() - start)
    return times


def bench_model(
    model: TediModel,
    batches: Sequence[int] = (1, 8, 32),
    frames_per_step: Sequence[int] | None = None,
    steps: int = 50,
    warmup: int = 5,
    on_row: Callable[[ModelBenchRow], None] | None = None,
) -> ModelBenchReport:
    """Time the forward pass for every (batch, frames_per_step) on the model's device.

    frames_per_step defaults to those the model was trained for; any other value raises
    ValueError. `on_row` is called with each row as soon as it is measured (progress).
    """
    trained = model.config.frames_per_step
    svals = tuple(trained if frames_per_step is None else frames_per_step)
    _check_arguments(batches, svals, trained, steps, warmup)
    network, window = model.network.eval(), model.config.window
    device = next(network.parameters()).device
    generator = torch.Generator(device=device).manual_seed(0)
    rows = []
    gflop = {}
    for s in svals:
        cond = staircase_conditioning(network, window, s, device)
        gflop[s] = count_gflop_per_frame(network, cond, s, device)
        for b in batches:
            shape = (b, network.config.channels, window)  # (B, C, K)
            x = torch.randn(shape, generator=generator, device=device)
            times = time_steps(network, x, cond, steps, warmup)
            row = _row(b, s, times, gflop[s])
            rows.append(row)
            if on_row is not None:
                on_row(row)
    return ModelBenchReport(
        gflop_per_frame=gflop[svals[0]] * svals[0],  # a step's FLOPs do not depend on s
        parameters=network.num_parameters(),
        window=window,
        device=str(device),
        threads=torch.get_num_threads(),
        torch=torch.__version__,
        results=tuple(rows),
    )


def _row(batch: int, frames_per_step: int, times: Sequence[float], gflop: float) -> ModelBenchRow:
    p50, p99 = (float(q) for q in np.percentile(np.asarray(times), [50, 99]))
    return ModelBenchRow(
        batch=batch,
        frames_per_step=frames_per_step,
        ms_per_step_p50=p50 * 1e3,
        ms_per_step_p99=p99 * 1e3,
        frames_per_s_total=batch * frames_per_step / p50,
        frames_per_s_per_session=frames_per_step / p50,
        gflop_per_frame=gflop,
    )


def _check_arguments(
    batches: Sequence[int],
    frames_per_step: Sequence[int],
    trained: Sequence[int],
    steps: int,
    warmup: int,
) -> None:
    if not batches or min(batches) < 1:
        raise ValueError(f"batch sizes must be positive, got {list(batches)}")
    if not frames_per_step:
        raise ValueError("give at least one frames-per-step value")
    untrained = [s for s in frames_per_step if s not in trained]
    if untrained:
        raise ValueError(
            f"frames-per-step {untrained} not trained for; this model supports {list(trained)}"
        )
    if steps < 1 or warmup < 0:
        raise ValueError(f"steps must be >= 1 and warmup >= 0, got {steps} and {warmup}")
