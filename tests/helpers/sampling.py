"""Reading a stream's frames off a RollingSampler, as a client of the sampler would."""

from __future__ import annotations

import torch

from tedi_core.sampling.sampler import RollingSampler, Stream


def frames(sampler: RollingSampler, stream: Stream, count: int) -> torch.Tensor:
    """The next `count` frames `stream` emits (warm-up steps emit none), (count, C)."""
    out: list[torch.Tensor] = []
    while sum(f.shape[0] for f in out) < count:
        step = sampler.step([stream])[0]
        if step.emitted:
            out.append(step.frames)
    return torch.cat(out)[:count]
