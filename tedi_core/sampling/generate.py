"""Offline generation: run one stream for N frames and decode it to motion.

The streaming server does the same stepping for many sessions at once; this is the single
stream, as-fast-as-possible path used by `tedi-generate` and the evaluation. Its stepping loop,
`emitted_features`, takes any batch of streams (the benchmarks step many labelled streams at
once, tedi_core/evaluation/streams.py). Guides and a trajectory (inpainting.py) are scheduled
on the stream before its first step, and so are label switches (a conditioned model's action
and style from an output frame on, sampler.py "Labels"). With a foot lock config the decoded
motion goes through the foot lock (footlock.py), as the server's frames do, leaving the guides'
frames as generated. (Bare module names here are this subpackage's, tedi_core/sampling/.)
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import Tensor

from tedi_core.data.features import decode_motion
from tedi_core.data.motion import Motion
from tedi_core.data.primer import Primer
from tedi_core.model.checkpoint import TediModel
from tedi_core.sampling.footlock import FootLockConfig, foot_lock_for, held_frames
from tedi_core.sampling.inpainting import Controller, Guide, Trajectory
from tedi_core.sampling.sampler import RollingSampler, Stream


def generate_features(
    model: TediModel,
    frames: int,
    seed: int = 0,
    primer: Primer | None = None,
    frames_per_step: int = 1,
    on_step: Callable[[int], None] | None = None,
    *,
    guides: Sequence[Guide] = (),
    trajectory: Trajectory | None = None,
    warmup_stride: int | None = None,
    temperature: float | None = None,
    smoothing: int | None = None,
    labels: Tensor | None = None,
    switches: Sequence[tuple[int, Tensor]] = (),
    guidance: float | None = None,
) -> Tensor:
    """(frames, C) raw features of the first `frames` emitted frames of one stream.

    Raises guidance.ScheduleError when a guide or the trajectory cannot be honoured.
    `warmup_stride` as in RollingSampler.start (the server starts streams with a larger one);
    `temperature`, `smoothing` and `guidance` as in RollingSampler (None: the model's
    recommendation). `labels` (2,) long: the action and style ids of every frame; `switches`:
    (output frame n, (2,) ids) from which frames carry other labels (set_labels: planned over
    the K frames before n; a later switch at or before an earlier one's frame drops it).
    """
    sampler = RollingSampler(
        model, frames_per_step, temperature=temperature, smoothing=smoothing, guidance=guidance
    )
    features = None if primer is None else primer.features
    stream = sampler.start(seed, features, warmup_stride, labels=labels)
    for frame, ids in switches:
        if frame < 0:
            raise ValueError(f"a label switch frame must not be negative, got {frame}")
        sampler.set_labels(stream, ids, frame)
    controller = Controller(sampler, stream, None if primer is None else primer.end_xz)
    for guide in guides:
        controller.schedule_guide(guide)
    if trajectory is not None:
        controller.set_trajectory(trajectory)
    return emitted_features(sampler, [stream], frames, on_step)[0]


def emitted_features(
    sampler: RollingSampler,
    streams: Sequence[Stream],
    frames: int,
    on_step: Callable[[int], None] | None = None,
) -> list[Tensor]:
    """Per stream, (frames, C) raw features of its first `frames` emitted frames.

    The streams are stepped as one batch until each has emitted `frames` (a stream's frames
    depend on the batch it shares in the last float bits only, sampler.py); `on_step(n)` is told
    of each stream's n frames as they are kept.
    """
    if frames < 1:
        raise ValueError(f"frames must be at least 1, got {frames}")
    batch = list(streams)
    kept: list[list[Tensor]] = [[] for _ in batch]
    counts = [0] * len(batch)
    while batch and min(counts) < frames:
        for i, step in enumerate(sampler.step(batch)):
            if step.emitted and counts[i] < frames:
                kept[i].append(step.frames)  # (s, C) normalised
                counts[i] += step.frames.shape[0]
                if on_step is not None:
                    on_step(step.frames.shape[0])
    denormalize = sampler.model.normalizer.denormalize
    return [denormalize(torch.cat(parts)[:frames]) for parts in kept]


def decode_generated(
    model: TediModel,
    features: Tensor,
    primer: Primer | None = None,
    foot_lock: FootLockConfig | None = None,
    guides: Sequence[Guide] = (),
) -> Motion:
    """Generated (N, C) features as a Motion, continuing from the primer's root position.

    With `foot_lock`, planted feet are held by a foot lock run over the frames in order (a
    no-op on a skeleton without leg chains); the `guides`' frames are left as generated.
    """
    origin = None if primer is None else primer.end_xz.double()
    motion = decode_motion(features.double(), model.skeleton, model.config.fps, origin)
    lock = foot_lock_for(model.skeleton, foot_lock)
    if lock is None:
        return motion
    spans = [(g.start, g.start + g.features.shape[0]) for g in guides]
    hold = held_frames(0, motion.num_frames, spans, lock.config.ease_frames)
    contacts = features[:, model.layout.contacts].double().clamp(0, 1)
    rotations = lock.run(motion.rotations, motion.root_positions, contacts, hold)
    return Motion(motion.skeleton, rotations, motion.root_positions, motion.fps)


def generate_motion(
    model: TediModel,
    frames: int,
    seed: int = 0,
    primer: Primer | None = None,
    frames_per_step: int = 1,
    on_step: Callable[[int], None] | None = None,
    *,
    guides: Sequence[Guide] = (),
    trajectory: Trajectory | None = None,
    temperature: float | None = None,
    smoothing: int | None = None,
    foot_lock: FootLockConfig | None = None,
    labels: Tensor | None = None,
    switches: Sequence[tuple[int, Tensor]] = (),
    guidance: float | None = None,
) -> Motion:
    """The generated frames as a Motion, continuing from the primer's root position.

    `foot_lock` as in decode_generated (None: the frames as generated); `labels`, `switches`
    and `guidance` as in generate_features."""
    feats = generate_features(
        model,
        frames,
        seed,
        primer,
        frames_per_step,
        on_step,
        guides=guides,
        trajectory=trajectory,
        temperature=temperature,
        smoothing=smoothing,
        labels=labels,
        switches=switches,
        guidance=guidance,
    )
    return decode_generated(model, feats, primer, foot_lock, guides)
