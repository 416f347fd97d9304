"""A model for an engine without torch: the whole x0 estimate as ONNX, and a JSON sidecar.

`export_denoiser(model, folder)` writes two files (docs/in-engine.md walks through them):

    denoiser.onnx   x (B, C, K) float32 normalised noisy buffer, levels (B, K) int64 and, for
                    a conditioned model, labels (B, 2, K) int64 -> x0 (B, C, K) float32: the
                    network with what Denoiser adds to it (the target parametrisation "x0",
                    "skip" or "v", and the heading frame of the root displacement), so a port
                    only feeds the buffer and reads the clean estimate. B is dynamic.
    denoiser.json   plain lists and numbers: the staircase per frames-per-step, the posterior
                    coefficients of every jump between levels (table lookups, no schedule
                    maths), the normaliser, the feature layout, the skeleton, the sampling
                    advice with its smoothing kernel, the label vocabulary and the margin.

The posterior tables are read off NoiseSchedule.posterior itself (x0 = 1, x_a = 0 gives the
x0 coefficient, and so on), so a port that does the step with them computes what
RollingSampler computes, in float32. Floats are written as the shortest decimals that read
back to the same float32; the skeleton's offsets keep float64.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from tedi_core.data.features import FeatureLayout
from tedi_core.data.labels import NULL
from tedi_core.data.skeleton import CONTACT_NAMES
from tedi_core.model.checkpoint import TediModel
from tedi_core.model.denoiser import Denoiser
from tedi_core.model.onnx import MAX_BATCH, OPSET, _write_atomically, export_graph
from tedi_core.model.rootframe import heading_frame
from tedi_core.model.schedule import CLEAN, NoiseSchedule, staircase
from tedi_core.sampling.sampler import DEFAULT_MARGIN, smoothing_kernel

FORMAT = "tedi-portable/1"
GRAPH, SIDECAR = "denoiser.onnx", "denoiser.json"


class X0Graph(nn.Module):
    """Denoiser.__call__ with plain tensor arguments, as the exporter needs."""

    def __init__(self, denoiser: Denoiser) -> None:
        super().__init__()
        self.network = denoiser.network  # registered, so its weights are the graph's
        self.denoiser = denoiser

    def forward(self, x: Tensor, levels: Tensor, labels: Tensor | None = None) -> Tensor:
        return self.denoiser(x, levels, labels=labels)  # (B, C, K)


@dataclass(frozen=True)
class Exported:
    graph: Path  # denoiser.onnx
    sidecar: Path  # denoiser.json


def denoiser_of(model: TediModel) -> Denoiser:
    """The Denoiser RollingSampler builds for `model` (eager network, CPU)."""
    config = model.config
    return Denoiser(
        model.network,
        NoiseSchedule(config.window),
        config.target,
        config.skip_power,
        heading_frame(config.root_frame, model.skeleton, model.layout, model.normalizer),
    )


def export_denoiser(model: TediModel, folder: str | Path) -> Exported:
    """Write `folder`/denoiser.onnx and `folder`/denoiser.json, each atomically."""
    out = Path(folder)
    network = model.network
    if any(p.device.type != "cpu" for p in network.parameters()):
        raise ValueError("export a model on the CPU (load_model(path) puts it there)")
    was_training = network.training
    network.eval()
    try:
        _export_x0(model, out / GRAPH)
    finally:
        network.train(was_training)
    text = _dump(sidecar(model))
    _write_atomically(out / SIDECAR, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    return Exported(out / GRAPH, out / SIDECAR)


def _export_x0(model: TediModel, path: Path) -> None:
    c, k = model.layout.channels, model.config.window
    batch = 2  # an example batch over 1, so that the exporter keeps it symbolic
    gen = torch.Generator().manual_seed(0)
    args: tuple[Tensor, ...] = (
        torch.randn(batch, c, k, generator=gen),
        torch.randint(0, k, (batch, k), generator=gen),
    )
    names = ["x", "levels"]
    if model.config.unet.conditioned:
        args += (torch.zeros(batch, 2, k, dtype=torch.long),)
        names.append("labels")
    dim = torch.export.Dim("batch", min=1, max=MAX_BATCH)
    export_graph(
        X0Graph(denoiser_of(model)),
        args,
        path,
        dynamic_shapes=tuple({0: dim} for _ in args),
        input_names=names,
        output_names=["x0"],
    )


def sidecar(model: TediModel) -> dict[str, Any]:
    """Everything besides the graph that a port needs, as plain data (see the module doc)."""
    config, advice, layout = model.config, model.advice, model.layout
    k, fps = config.window, config.fps
    conditioned = config.unet.conditioned
    inputs: dict[str, Any] = {"x": ["B", layout.channels, k], "levels": ["B", k]}
    if conditioned:
        inputs["labels"] = ["B", 2, k]
    cutoff = advice.smoothing_cutoff
    return {
        "format": FORMAT,
        "graph": {
            "file": GRAPH,
            "opset": OPSET,
            "inputs": inputs,  # x float32, levels and labels int64
            "output": {"x0": ["B", layout.channels, k]},
            "max_batch": MAX_BATCH,
        },
        "fps": fps,
        "window": k,
        "channels": layout.channels,
        "frames_per_step": list(config.frames_per_step),
        "staircase": {str(s): staircase(k, s).tolist() for s in config.frames_per_step},
        "parametrisation": {  # already inside the graph: for the record only
            "target": config.target,
            "skip_power": config.skip_power,
            "root_frame": config.root_frame,
        },
        "schedule": schedule_tables(NoiseSchedule(k)),
        "normalizer": {
            "mean": _floats(model.normalizer.mean),
            "std": _floats(model.normalizer.std),
        },
        "layout": layout_of(layout, model.layout.channel_names(model.skeleton)),
        "skeleton": {
            "names": list(model.skeleton.names),
            "parents": list(model.skeleton.parents),
            "offsets": model.skeleton.offsets.tolist(),
            "root": model.skeleton.root,
        },
        "advice": {
            "temperature": advice.temperature,
            "hot_from": advice.hot_from,
            "smoothing": advice.smoothing,
            "smoothing_cutoff": cutoff,
            "smoothing_kernel": _floats(smoothing_kernel(advice.smoothing, cutoff, fps)),
            "guidance": advice.guidance,
        },
        "labels": {
            "conditioned": conditioned,
            "null": NULL,
            "actions": {n: i + 1 for i, n in enumerate(config.vocabulary.actions)},
            "styles": {n: i + 1 for i, n in enumerate(config.vocabulary.styles)},
        },
        "margin": DEFAULT_MARGIN,
    }


def schedule_tables(schedule: NoiseSchedule) -> dict[str, Any]:
    """alpha_bar (T,) and the posterior q(x_b | x_a, x0) of every jump b < a as (T, T + 1)
    tables indexed [a][b + 1] (b = -1 is the clean level): x_b = coef_x0 x0 + coef_xa x_a +
    std noise. Entries with b >= a are 0 (no such jump)."""
    t = schedule.num_levels
    a, b1 = torch.meshgrid(torch.arange(t), torch.arange(t + 1), indexing="ij")  # (T, T + 1)
    valid = b1 - 1 < a
    src, dst = a[valid][None], b1[valid][None] - 1  # (1, N) every jump, b from CLEAN up
    one = torch.ones(1, 1, src.shape[1])
    coef_x0 = schedule.posterior(one, torch.zeros_like(one), src, dst).mean[0, 0]  # (N,)
    post = schedule.posterior(torch.zeros_like(one), one, src, dst)
    tables = {}
    for name, values in (
        ("coef_x0", coef_x0),
        ("coef_xa", post.mean[0, 0]),
        ("std", post.variance.sqrt()[0, 0]),
    ):
        grid = torch.zeros(t, t + 1)
        grid[valid] = values
        tables[name] = [_floats(row) for row in grid]
    return {
        "num_levels": t,
        "clean": CLEAN,
        "alphas_cumprod": _floats(schedule.alphas_cumprod),
        **tables,
    }


def layout_of(layout: FeatureLayout, channel_names: list[str]) -> dict[str, Any]:
    """The named channel slices as [start, stop) pairs; joint j's 6D rotation is
    rotations[0] + 6 j .. + 6 (the first two columns of its matrix)."""

    def pair(sl: slice) -> list[int]:
        return [sl.start, sl.stop]

    return {
        "num_joints": layout.num_joints,
        "root_xz": pair(layout.root_xz),
        "root_height": pair(layout.root_height),
        "rotations": pair(layout.rotations),
        "contacts": pair(layout.contacts),
        "contact_names": list(CONTACT_NAMES),
        "channel_names": channel_names,
    }


def _floats(t: Tensor) -> list[float]:
    """float32 values as the shortest decimals that read back to the same float32."""
    return [float(str(v)) for v in t.detach().cpu().float().numpy().astype(np.float32)]


def _dump(data: dict[str, Any]) -> str:
    """JSON with one line per top-level field: readable in an editor, tables kept compact."""
    lines = [f"  {json.dumps(key)}: {json.dumps(value)}" for key, value in data.items()]
    return "{\n" + ",\n".join(lines) + "\n}\n"
