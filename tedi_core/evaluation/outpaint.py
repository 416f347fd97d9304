"""The fixed-window diffusion baseline, made long by outpainting (how the paper ran MDM).

A model trained with one noise level for every frame of a window (standard DDPM: TrainConfig
p_random = 1, curriculum_steps = steps) generates a window of K frames by T = K plain DDPM
steps from pure noise. The motion goes on window after window: each new window's first half is
inpainted from the previous window's last half (its x0 prediction is replaced by those clean
frames at every step, the same pinning the rolling sampler uses), and only its second half is
new. A window boundary is a seam: SEAMS(K) lists the first frame of every new half.

Cost: T forward passes per K/2 new frames, 2 per frame at T = K (TEDi: 1 per frame).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import Tensor

from tedi_core.model.checkpoint import TediModel
from tedi_core.model.denoiser import Denoiser
from tedi_core.model.rootframe import heading_frame
from tedi_core.model.schedule import NoiseSchedule


def seam_frames(window: int, frames: int, primed: bool = False) -> list[int]:
    """First new frame of every window after the first (of every window when primed)."""
    hop = window // 2
    return list(range(0 if primed else window, frames, hop))


@torch.no_grad()
def outpaint_features(
    model: TediModel,
    frames: int,
    seeds: Sequence[int],
    primer: Tensor | None = None,
    on_window: Callable[[int], None] | None = None,
) -> Tensor:
    """(B, frames, C) raw features of one outpainted stream per seed.

    `primer` (L, C): raw features of clean frames; its last K/2 frames are the first window's
    known half (then the first window also emits only its new half).
    """
    k = model.config.window
    hop = k // 2
    schedule = NoiseSchedule(k)
    heading = heading_frame(model.config.root_frame, model.skeleton, model.layout, model.normalizer)
    denoiser = Denoiser(
        model.network, schedule, model.config.target, model.config.skip_power, heading
    )
    gens = [torch.Generator().manual_seed(seed) for seed in seeds]
    c = model.layout.channels
    known: Tensor | None = None  # (B, C, k - hop) clean normalised frames
    if primer is not None:
        if primer.shape[0] < k - hop:
            raise ValueError(f"a primer needs at least {k - hop} frames, got {primer.shape[0]}")
        tail = model.normalizer.normalize(primer[-(k - hop) :].float()).T  # (C, k - hop)
        known = tail[None].repeat(len(seeds), 1, 1)
    out: list[Tensor] = []
    emitted = 0
    while emitted < frames:
        x = torch.stack([torch.randn(c, k, generator=g) for g in gens])  # (B, C, K)
        for t in range(k - 1, -1, -1):
            levels = torch.full((1, k), t, dtype=torch.long)
            x0 = denoiser(x, levels)
            if known is not None:
                x0[:, :, : k - hop] = known
            if t == 0:
                x = x0
                break
            noise = torch.stack([torch.randn(c, k, generator=g) for g in gens])
            x = schedule.step(x0, x, levels, levels - 1, noise)
        new = x if known is None else x[:, :, k - hop :]
        known = x[:, :, hop:]
        out.append(new)
        emitted += new.shape[2]
        if on_window is not None:
            on_window(new.shape[2])
    normalised = torch.cat(out, dim=2)[:, :, :frames].transpose(1, 2)  # (B, frames, C)
    return model.normalizer.denormalize(normalised)
