"""Long-term stability of rolling generation, minute by minute, against the real data.

Per minute of a stream: the mean root-relative joint speed and the 60-frame window variance
of root-relative joint positions (metrics.py), each as a ratio to the real clips' median, and
foot skate as a ratio to theirs (after the foot lock too, where a locked copy is given). A
frozen character reads near 0 on both ratios, however smoothly its root glides.
bench/stability.py writes the report.
"""

from __future__ import annotations

import statistics
from typing import TypedDict

import torch

from tedi_core.data.dataset import Corpus
from tedi_core.data.features import decode_motion
from tedi_core.data.motion import Motion, root_relative_speed
from tedi_core.evaluation.metrics import foot_skate, window_variance

MIN_FRAMES = 60  # real clips shorter than this are left out


class StabilityReference(TypedDict):
    """Medians over the real clips of each clip's mean figure."""

    joint_speed: float  # sizes/s
    window_variance: float  # sizes^2
    foot_skate: float  # share of ground frames sliding


def stability_reference(corpus: Corpus) -> StabilityReference:
    """The reference of every clip of `corpus` of MIN_FRAMES frames or more."""
    speeds, variances, skates = [], [], []
    for feats in corpus.features:
        if feats.shape[0] < MIN_FRAMES:
            continue
        motion = decode_motion(feats.double(), corpus.skeleton, corpus.fps)
        speeds.append(float(root_relative_speed(motion).mean()))
        variances.append(float(window_variance(motion).mean()))
        skates.append(foot_skate(motion))
    return StabilityReference(
        joint_speed=statistics.median(speeds),
        window_variance=statistics.median(variances),
        foot_skate=statistics.median(skates),
    )


def minute_rows(
    motion: Motion, ref: StabilityReference, locked: Motion | None = None
) -> list[dict[str, object]]:
    """One row per whole minute of `motion`; `locked`: the same frames after the foot lock,
    whose skate is reported too."""
    minute = round(60 * motion.fps)
    rows: list[dict[str, object]] = []
    for start in range(0, motion.num_frames - minute + 1, minute):
        part = motion.slice(start, start + minute)
        row: dict[str, object] = {
            "minute": start // minute + 1,
            "joint_speed_ratio": round(
                float(root_relative_speed(part).mean()) / ref["joint_speed"], 3
            ),
            "window_variance_ratio": round(
                float(window_variance(part).mean()) / ref["window_variance"], 3
            ),
            "foot_skate_ratio": round(foot_skate(part) / ref["foot_skate"], 2),
        }
        if locked is not None:
            skate = foot_skate(locked.slice(start, start + minute))
            row["foot_skate_ratio_locked"] = round(skate / ref["foot_skate"], 2)
        row["finite"] = bool(torch.isfinite(part.root_positions).all())
        row["root_height"] = [
            round(float(part.root_positions[:, 1].min()), 1),
            round(float(part.root_positions[:, 1].max()), 1),
        ]
        rows.append(row)
    return rows
