"""How fast the reference sampler streams, against RollingSampler (torch and ONNX backends).

    python -m bench.portable --seconds 10

One stream of the model (default the bundled one), one thread everywhere (torch, ONNX
Runtime), s = 1 and 2, unlabelled and, for a conditioned model, labelled with the model's
guidance (two rows a pass where w is not 0 or 1). Each sampler first warms its stream up to
the staircase, then is timed for --seconds; frames/s is frames emitted over wall time, and
ms/step the median step. The reference sampler runs the exported graph (tedi-export onnx,
written to a temporary folder unless --exported names one), which computes the level and
label embedding every pass; RollingSampler caches it. The figures are in docs/in-engine.md.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from tedi_core.model.checkpoint import TediModel, load_model
from tedi_core.model.onnx import OnnxNetwork
from tedi_core.portable.export import export_denoiser
from tedi_core.portable.sampler import ReferenceSampler
from tedi_core.sampling.sampler import Backend, RollingSampler
from tedi_core.sampling.stream import Stream

Step = Callable[[], int]  # one step; returns the frames it emitted


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m bench.portable", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--checkpoint", help="model checkpoint (default: the bundled model)")
    parser.add_argument(
        "--seconds", type=float, default=10.0, help="timed seconds per row (default 10)"
    )
    parser.add_argument(
        "--frames-per-step", type=int, nargs="+", default=[1, 2], metavar="S", help="default 1 2"
    )
    parser.add_argument(
        "--action", default="walk", help="a labelled stream's action (default walk)"
    )
    parser.add_argument(
        "--exported",
        metavar="DIR",
        help="a tedi-export onnx folder of the same checkpoint (default: export it first)",
    )
    return parser


def timed(step: Step, seconds: float) -> tuple[float, float]:
    """(frames/s, median ms/step) of `step` called for about `seconds`."""
    times, frames = [], 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        t = time.perf_counter()
        frames += step()
        times.append(time.perf_counter() - t)
    return frames / sum(times), float(np.median(times)) * 1e3


def steppers(
    model: TediModel, folder: Path, s: int, labels: torch.Tensor | None, onnx: OnnxNetwork
) -> dict[str, Step]:
    """Each sampler's step on its own stream, warmed up to the staircase."""
    out: dict[str, Step] = {}
    backends: list[tuple[str, Backend | OnnxNetwork]] = [("torch", "torch"), ("onnx", onnx)]
    for name, backend in backends:
        sampler = RollingSampler(model, s, backend=backend)
        stream = sampler.start(0, labels=labels)
        for _ in range(sampler.warmup_steps(stream) + 2):
            sampler.step([stream])

        def roll(sampler: RollingSampler = sampler, stream: Stream = stream) -> int:
            return int(sampler.step([stream])[0].frames.shape[0])

        out[f"RollingSampler {name}"] = roll
    reference = ReferenceSampler(folder, s)
    ids = None if labels is None else (int(labels[0]), int(labels[1]))
    mine = reference.start(0, labels=ids)
    reference.frames(mine, 1)  # warmed up

    def ref_step() -> int:
        return int(reference.step(mine).frames.shape[0])

    out["reference (numpy + ORT)"] = ref_step
    return out


def main() -> int:
    args = parser().parse_args()
    torch.set_num_threads(1)
    model = load_model(args.checkpoint)
    labelled: list[torch.Tensor | None] = [None]
    if model.config.unet.conditioned:
        labelled.append(model.config.vocabulary.encode(args.action, None))
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(args.exported or tmp)
        if not args.exported:
            export_denoiser(model, folder)
        onnx = OnnxNetwork(model.network, model.config.window, threads=1)
        print("| s | stream | sampler | frames/s | ms/step |\n|---|---|---|---|---|")
        for s in args.frames_per_step:
            for labels in labelled:
                w = model.advice.guidance
                kind = "unlabelled" if labels is None else f"{args.action}, w {w:g}"
                for name, step in steppers(model, folder, s, labels, onnx).items():
                    fps, ms = timed(step, args.seconds)
                    print(f"| {s} | {kind} | {name} | {fps:.0f} | {ms:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
