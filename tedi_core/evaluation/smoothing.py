"""What the sampler's output smoothing takes from the motion, and what it removes.

For one smoothing kernel (RollingSampler's `smoothing` w and `smoothing_cutoff`,
sampler.smoothing_kernel):
- real: every real clip of the given actions, filtered with the sampler's own weights
  (`filtered`), as a ratio of its root-relative joint speed to the unfiltered clip's. Real
  motion has no jitter to lose, so this is what the filter takes from the motion itself.
- generated: one labelled stream per action (streams.py), sampled with that kernel: mean jerk
  and mean root-relative joint speed against the real walking median. The filter does not feed
  back into the buffer, so every kernel draws the same streams for the same seeds.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor

from tedi_core.data.dataset import Corpus
from tedi_core.data.features import decode_motion
from tedi_core.data.labels import ACTION_KEY
from tedi_core.data.motion import Motion, root_relative_speed
from tedi_core.data.skeleton import Skeleton
from tedi_core.evaluation.metrics import jerk
from tedi_core.evaluation.streams import ids, run_streams
from tedi_core.model.checkpoint import TediModel
from tedi_core.sampling.sampler import RollingSampler

MIN_FRAMES = 60  # real clips shorter than this are left out


def filtered(features: Tensor, kernel: Tensor) -> Tensor:
    """(N, C) features, each frame the kernel-weighted mean of its neighbours (ends repeated)."""
    w = (kernel.numel() - 1) // 2
    x = features.T[:, None, :]  # (C, 1, N)
    padded = torch.nn.functional.pad(x, (w, w), mode="replicate")
    weights = (kernel / kernel.sum()).to(features)
    return torch.nn.functional.conv1d(padded, weights.flip(0)[None, None])[:, 0].T


def clip_speed(features: Tensor, skeleton: Skeleton, fps: float) -> float:
    """Mean root-relative joint speed (sizes/s) of a real clip's (N, C) features."""
    return float(root_relative_speed(decode_motion(features, skeleton, fps)).mean())


class RealClip(NamedTuple):
    action: str
    features: Tensor  # (N, C) float64 raw features
    speed: float  # its unfiltered mean root-relative joint speed, sizes/s


@dataclass(frozen=True)
class RealClips:
    """The real clips a kernel is tried on, with the skeleton and fps they decode with."""

    skeleton: Skeleton
    fps: float
    clips: tuple[RealClip, ...]

    @classmethod
    def of(cls, corpus: Corpus, actions: Sequence[str]) -> RealClips:
        """Every clip of `corpus` labelled with one of `actions`, of MIN_FRAMES or more."""
        skeleton, fps = corpus.skeleton, corpus.fps
        clips = tuple(
            RealClip(action, f.double(), clip_speed(f.double(), skeleton, fps))
            for clip, f in zip(corpus.clips, corpus.features, strict=True)
            if (action := clip.labels.get(ACTION_KEY, "")) in actions and f.shape[0] >= MIN_FRAMES
        )
        return cls(skeleton, fps, clips)

    def walk_median(self) -> float:
        """The median joint speed of the real walks (what generated speed is a ratio to)."""
        return statistics.median(clip.speed for clip in self.clips if clip.action == "walk")

    def speed_ratios(self, kernel: Tensor) -> list[float]:
        """Per clip, its joint speed filtered with `kernel` over its unfiltered speed."""
        return [
            clip_speed(filtered(c.features, kernel), self.skeleton, self.fps) / c.speed
            for c in self.clips
        ]


@dataclass(frozen=True)
class KernelRun:
    """One kernel's figures (JSON) and its generated streams, one per action."""

    row: dict[str, object]  # real_speed_ratio_median, real_speed_ratio_min, generated
    motions: list[Motion]


def kernel_run(
    sampler: RollingSampler,
    real: RealClips,
    actions: Sequence[str],
    frames: int,
    seed: int,
    desc: str | None = None,
) -> KernelRun:
    """The figures of `sampler`'s kernel: on the real clips, and on `frames` frames of one
    stream per action (stream i has seed + i); `desc` labels the progress bar."""
    model: TediModel = sampler.model
    ratios = real.speed_ratios(sampler.kernel.cpu())
    streams = [sampler.start(seed + i, labels=ids(model, a)) for i, a in enumerate(actions)]
    motions = run_streams(sampler, streams, frames, desc)
    walk = real.walk_median()
    generated = {
        a: {
            "jerk_mean": round(float(jerk(m).mean()), 1),
            "speed_vs_walk": round(float(root_relative_speed(m).mean()) / walk, 3),
        }
        for a, m in zip(actions, motions, strict=True)
    }
    row: dict[str, object] = {
        "real_speed_ratio_median": round(statistics.median(ratios), 4),
        "real_speed_ratio_min": round(min(ratios), 4),
        "generated": generated,
    }
    return KernelRun(row, motions)
