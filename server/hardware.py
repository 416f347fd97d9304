"""What this machine's CPU can do, and the settings that follow from it (`auto` precision and
backend).

bfloat16 arithmetic pays only on a CPU with bfloat16 units (AVX-512 BF16 or AMX); without them
torch emulates it, slower than float32 (figures: docs/reliability.md). ONNX Runtime serves
float32 on a CPU with its own kernels and the GIL released (docs/reliability.md, "Backend");
bfloat16 and GPUs stay with torch.
"""

from __future__ import annotations

import functools
import os
import platform
from pathlib import Path
from typing import Any, Literal

import torch

from tedi_core.sampling.sampler import Backend, Precision

BF16_FLAGS = ("avx512_bf16", "amx_bf16")
SHOWN_FLAGS = ("avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")


@functools.cache
def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags as Linux lists them (empty where /proc/cpuinfo is not there)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return frozenset()
    for line in text.splitlines():
        if line.startswith(("flags", "Features")):
            return frozenset(line.split(":", 1)[1].split())
    return frozenset()


@functools.cache
def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def has_bf16_units(flags: frozenset[str] | None = None) -> bool:
    return bool((cpu_flags() if flags is None else flags) & set(BF16_FLAGS))


def describe_cpu() -> str:
    """e.g. "AMD EPYC (avx2 fma)": the name and the flags that decide the network's speed."""
    shown = [f for f in SHOWN_FLAGS if f in cpu_flags()]
    return f"{cpu_name()} ({' '.join(shown) or 'no vector flags listed'})"


def resolve_precision(
    setting: Literal["auto", "float32", "bfloat16"],
    device: str,
    flags: frozenset[str] | None = None,
) -> Precision:
    """`auto`: bfloat16 on a CPU with bfloat16 units or on a GPU that has them, else float32."""
    if setting != "auto":
        return setting
    if torch.device(device).type == "cuda":
        return "bfloat16" if torch.cuda.is_bf16_supported() else "float32"
    return "bfloat16" if has_bf16_units(flags) else "float32"


def resolve_backend(
    setting: Literal["auto", "onnx", "torch"], device: str, precision: Precision
) -> Backend:
    """`auto`: ONNX Runtime for float32 on a CPU, torch otherwise. An explicit `onnx` with
    bfloat16 or a GPU is refused: ONNX Runtime would not run those passes."""
    cpu32 = torch.device(device).type == "cpu" and precision == "float32"
    if setting == "auto":
        return "onnx" if cpu32 else "torch"
    if setting == "onnx" and not cpu32:
        raise ValueError("TEDI_BACKEND=onnx serves float32 on a CPU; use torch for this device")
    return setting


def thread_counts(setting: int) -> tuple[int, int]:
    """(torch threads, network threads) of TEDI_THREADS: 0 (auto) gives torch one, whose
    threads crowd out the event loop, and ONNX Runtime every core this process may use, whose
    threads do not (docs/reliability.md, "Backend"); N gives both N."""
    if setting:
        return setting, setting
    return 1, len(os.sched_getaffinity(0))


def serving(settings: Any) -> tuple[Precision, Backend]:
    """The precision and backend a server with these Settings runs (auto resolved)."""
    precision = resolve_precision(settings.precision, settings.device)
    return precision, resolve_backend(settings.backend, settings.device, precision)
