"""Offline generation: run one stream for N frames and decode it to motion.

The streaming server does the same stepping for many sessions at once; this is the single
stream, as-fast-as-possible path used by `tedi-generate` and the evaluation.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from tedi_core.checkpoint import TediModel
from tedi_core.features import decode_motion
from tedi_core.motion import Motion
from tedi_core.primer import Primer
from tedi_core.sampler import RollingSampler


def generate_features(
    model: TediModel,
    frames: int,
    seed: int = 0,
    primer: Primer | None = None,
    frames_per_step: int = 1,
    on_step: Callable[[int], None] | None = None,
) -> Tensor:
    """(frames, C) raw features of the first `frames` emitted frames of one stream."""
    sampler = RollingSampler(model, frames_per_step)
    stream = sampler.start(seed, None if primer is None else primer.features)
    out: list[Tensor] = []
    emitted = 0
    while emitted < frames:
        step = sampler.step([stream])[0]
        if step.emitted:
            out.append(step.frames)
            emitted += step.frames.shape[0]
            if on_step is not None:
                on_step(step.frames.shape[0])
    normalised = torch.cat(out)[:frames]
    return model.normalizer.denormalize(normalised)


def generate_motion(
    model: TediModel,
    frames: int,
    seed: int = 0,
    primer: Primer | None = None,
    frames_per_step: int = 1,
    on_step: Callable[[int], None] | None = None,
) -> Motion:
    """The generated frames as a Motion, continuing from the primer's root position."""
    feats = generate_features(model, frames, seed, primer, frames_per_step, on_step)
    origin = None if primer is None else primer.end_xz.double()
    return decode_motion(feats.double(), model.skeleton, model.config.fps, origin)
