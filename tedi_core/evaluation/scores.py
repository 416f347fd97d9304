"""The evaluation metrics: generated motion scored against reference motion.

Every definition is written out in docs/evaluation.md; in short:

    fid_kinetic, fid_geometric   Frechet distance between Gaussians fitted to the per-window
                                 feature vectors (features.py), both normalised with the
                                 reference's per-feature mean and std (0: same distribution)
    diversity_*                  mean pairwise distance of those normalised vectors
    divergence                   mean distance between streams of several seeds from one primer,
                                 over time; diverge_s: when it reaches half the reference's
                                 distance between random poses
    foot_skate                   tedi_core.evaluation.metrics.foot_skate (fraction of ground
                                 frames sliding)
    jerk_mean, jerk_p95          tedi_core.evaluation.metrics.jerk over all frames, sizes/s^3
    pj, auj                      peak jerk and area under |jerk - reference mean jerk| in the
                                 TRANSITION_FRAMES frames around each transition (seam, guide)
    speed_curve, variance_curve  per 60-frame window: mean root-relative joint speed and the
                                 variance of root-relative joint positions (the collapse curves)
    speed_ratio_mean             the mean root-relative joint speed over every frame, against the
                                 reference's; under FROZEN the motion is frozen (`is_frozen`)

A figure the motions are too short or too unequal for is NaN in `score`'s row, and `unscored`
says why (the CLI prints it and writes null to JSON); nothing raises for a short or still clip.

Lengths are in skeleton sizes (about a leg), time in seconds.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from tedi_core.data.motion import Motion
from tedi_core.evaluation.bodyparts import BodyParts, facing
from tedi_core.evaluation.features import (
    geometric_features,
    kinetic_features,
    window_frames,
    window_starts,
)
from tedi_core.evaluation.metrics import foot_skate, jerk, root_relative_speed, window_variance

COLLAPSE_WINDOW = 60  # frames per point of the collapse curves (the paper's windowed variance)
TRANSITION_FRAMES = 10  # jerk frames around a transition that PJ and AUJ look at
DIVERSITY_SAMPLES = 1000  # windows drawn for the pairwise distances (all when fewer)


@dataclass(frozen=True)
class FeatureStats:
    """Mean and std of a reference's feature vectors, and the vectors normalised by them."""

    mean: Tensor  # (D,)
    std: Tensor  # (D,)
    normalised: Tensor  # (W, D)

    @classmethod
    def of(cls, features: Tensor) -> FeatureStats:
        mean = features.mean(dim=0)
        std = features.std(dim=0).clamp_min(1e-6)
        return cls(mean, std, (features - mean) / std)

    def normalise(self, features: Tensor) -> Tensor:
        return (features - self.mean) / self.std


@dataclass(frozen=True)
class Reference:
    """What generated motion is read against, computed once from real motions."""

    fps: float
    window: int  # frames per feature window
    kinetic: FeatureStats
    geometric: FeatureStats
    joint_speed: float  # median over clips of the mean root-relative joint speed
    window_variance: float  # median over clips of the mean 60-frame window variance
    jerk_mean: float
    jerk_p95: float
    foot_skate: float  # median over clips
    pose_spread: float  # mean distance between two random heading-aligned poses

    @classmethod
    def build(cls, motions: Sequence[Motion], window_seconds: float = 4.0) -> Reference:
        if not motions:
            raise ValueError("the reference holds no motion")
        fps = motions[0].fps
        window = window_frames(fps, window_seconds)
        long_enough = [m for m in motions if m.num_frames >= COLLAPSE_WINDOW]
        if not long_enough:
            raise ValueError(f"no reference motion has {COLLAPSE_WINDOW} frames or more")
        jerks = torch.cat([jerk(m) for m in long_enough]).double()
        poses = torch.cat([aligned_poses(m) for m in long_enough])
        return cls(
            fps=fps,
            window=window,
            kinetic=FeatureStats.of(_features(motions, window, kinetic_features)),
            geometric=FeatureStats.of(_features(motions, window, geometric_features)),
            joint_speed=statistics.median(
                float(root_relative_speed(m).mean()) for m in long_enough
            ),
            window_variance=statistics.median(
                float(window_variance(m, COLLAPSE_WINDOW).mean()) for m in long_enough
            ),
            jerk_mean=float(jerks.mean()),
            jerk_p95=float(torch.quantile(jerks, 0.95)),
            foot_skate=statistics.median(foot_skate(m) for m in long_enough),
            pose_spread=_mean_pair_distance(poses.flatten(1)),
        )

    def lines(self) -> dict[str, float]:
        """The reference's lines and spreads as plain numbers (reports, JSON)."""
        return {
            "joint_speed": self.joint_speed,
            "window_variance": self.window_variance,
            "jerk_mean": self.jerk_mean,
            "jerk_p95": self.jerk_p95,
            "foot_skate": self.foot_skate,
            "pose_spread": self.pose_spread,
        }


def frechet_distance(a: Tensor, b: Tensor) -> float:
    """Frechet distance between Gaussians fitted to the rows of a (Na, D) and b (Nb, D).

    |mu_a - mu_b|^2 + Tr(S_a + S_b - 2 (S_a^1/2 S_b S_a^1/2)^1/2), square roots by symmetric
    eigendecomposition in float64.
    """
    a, b = a.double(), b.double()
    if a.shape[0] < 2 or b.shape[0] < 2:
        raise ValueError("a Frechet distance needs at least 2 vectors on each side")
    mu = a.mean(dim=0) - b.mean(dim=0)
    cov_a, cov_b = torch.cov(a.T, correction=1), torch.cov(b.T, correction=1)
    root_a = _sqrtm(cov_a)
    cross = _sqrtm(root_a @ cov_b @ root_a)
    return float(mu @ mu + torch.trace(cov_a) + torch.trace(cov_b) - 2 * torch.trace(cross))


def diversity(normalised: Tensor) -> float:
    """Mean Euclidean distance between pairs of normalised feature vectors (W, D)."""
    return _mean_pair_distance(normalised)


def aligned_poses(motion: Motion) -> Tensor:
    """(N, J', 3) root-relative body joint positions turned so every frame faces +Z, sizes."""
    skel = motion.skeleton
    pos = motion.global_positions().double() / skel.size()
    fwd = facing(pos, BodyParts.of(skel))  # (N, 3)
    rel = pos[:, skel.body_joints()] - pos[:, None, skel.root]
    angle = torch.atan2(fwd[:, 0], fwd[:, 2])  # heading about +Y
    cos, sin = angle.cos()[:, None], angle.sin()[:, None]
    x, z = rel[..., 0], rel[..., 2]
    return torch.stack([cos * x - sin * z, rel[..., 1], sin * x + cos * z], dim=-1)


def divergence_curve(streams: Sequence[Motion]) -> Tensor:
    """(N,) mean distance between the heading-aligned poses of every pair of streams per frame.

    The streams share a primer and differ in seed; all are cut to the shortest.
    """
    if len(streams) < 2:
        raise ValueError("divergence needs at least two streams")
    n = min(m.num_frames for m in streams)
    poses = torch.stack([aligned_poses(m)[:n] for m in streams])  # (S, N, J', 3)
    dists = [
        (poses[i] - poses[j]).norm(dim=-1).mean(dim=-1)
        for i in range(len(streams))
        for j in range(i + 1, len(streams))
    ]
    return torch.stack(dists).mean(dim=0)


def transition_jerk(
    motion: Motion, frames: Sequence[int], reference_mean: float
) -> dict[str, float]:
    """Mean over transitions of PJ and AUJ in the TRANSITION_FRAMES jerk frames around each.

    Jerk frame i spans frames i..i+3, so frames t - 5 .. t + 4 are the ones whose span touches
    the step from frame t - 1 to frame t.
    """
    j = jerk(motion).double()
    half = TRANSITION_FRAMES // 2
    peaks, areas = [], []
    for t in frames:
        lo, hi = t - half, t + TRANSITION_FRAMES - half
        if lo < 0 or hi > j.numel():
            continue
        part = j[lo:hi]
        peaks.append(float(part.max()))
        areas.append(float((part - reference_mean).abs().sum()) / motion.fps)
    if not peaks:
        return {"pj": math.nan, "auj": math.nan, "transitions": 0}
    return {
        "pj": statistics.fmean(peaks),
        "auj": statistics.fmean(areas),
        "transitions": len(peaks),
    }


def collapse_curves(motion: Motion, window: int = COLLAPSE_WINDOW) -> tuple[Tensor, Tensor]:
    """((W,), (W,)) mean root-relative joint speed and window variance per `window` frames."""
    speed = root_relative_speed(motion).double()
    n = (speed.numel() // window) * window
    return speed[:n].reshape(-1, window).mean(dim=1), window_variance(motion, window).double()


def score(
    motions: Sequence[Motion], ref: Reference, transitions: Sequence[int] = ()
) -> dict[str, float]:
    """The table row of a set of motions (several seeds of one method) against `ref`.

    Collapse figures are ratios to the reference's lines on the mean curve of the motions
    (seeds of equal length; clips of different lengths are read window by window, and have no
    last minute): `*_min` is the lowest window, `*_last_minute` the mean of the last 60 s,
    `*_worst_minute` the lowest mean over a whole minute.
    """
    if not motions or min(m.num_frames for m in motions) < 4:
        raise ValueError("every motion needs 4 frames or more (jerk is a third difference)")
    row = dict.fromkeys(ROW_KEYS, math.nan)
    windows = sum(len(window_starts(m.num_frames, ref.window)) for m in motions)
    if windows >= 2:  # the feature figures need two windows or more
        kin = ref.kinetic.normalise(_features(motions, ref.window, kinetic_features))
        geo = ref.geometric.normalise(_features(motions, ref.window, geometric_features))
        row["fid_kinetic"] = frechet_distance(kin, ref.kinetic.normalised)
        row["fid_geometric"] = frechet_distance(geo, ref.geometric.normalised)
        row["diversity_kinetic"] = diversity(kin)
        row["diversity_geometric"] = diversity(geo)
    jerks = torch.cat([jerk(m) for m in motions]).double()
    row["foot_skate"] = statistics.fmean(foot_skate(m) for m in motions)
    row["jerk_mean"] = float(jerks.mean())
    row["jerk_p95"] = float(torch.quantile(jerks, 0.95))
    speeds = torch.cat([root_relative_speed(m).double() for m in motions])
    row["speed_ratio_mean"] = float(speeds.mean()) / ref.joint_speed
    long_enough = [m for m in motions if m.num_frames > COLLAPSE_WINDOW]  # a window of speeds
    if long_enough:
        speed, variance = collapse_ratios(long_enough, ref)
        per_minute = max(1, round(60 * ref.fps / COLLAPSE_WINDOW))
        row["speed_ratio_min"] = float(speed.min())
        row["variance_ratio_min"] = float(variance.min())
        if len({m.num_frames for m in long_enough}) == 1:  # one timeline: whole minutes
            row["speed_ratio_last_minute"] = float(speed[-per_minute:].mean())
            row["speed_ratio_worst_minute"] = _worst_minute(speed, per_minute)
            row["variance_ratio_last_minute"] = float(variance[-per_minute:].mean())
            row["variance_ratio_worst_minute"] = _worst_minute(variance, per_minute)
    if transitions:
        seams = [transition_jerk(m, transitions, ref.jerk_mean) for m in motions]
        row["pj"] = statistics.fmean(s["pj"] for s in seams)
        row["auj"] = statistics.fmean(s["auj"] for s in seams)
    return row


ROW_KEYS = (
    "fid_kinetic",
    "fid_geometric",
    "diversity_kinetic",
    "diversity_geometric",
    "foot_skate",
    "jerk_mean",
    "jerk_p95",
    "speed_ratio_mean",
    "speed_ratio_min",
    "speed_ratio_last_minute",
    "speed_ratio_worst_minute",
    "variance_ratio_min",
    "variance_ratio_last_minute",
    "variance_ratio_worst_minute",
)
FROZEN = 0.05  # a mean joint speed under this fraction of the reference's is a frozen motion


def is_frozen(row: dict[str, float]) -> bool:
    """Whether a row's motion barely moves its joints (FROZEN of the reference's speed)."""
    return bool(row["speed_ratio_mean"] < FROZEN)


def unscored(row: dict[str, float], motions: Sequence[Motion], ref: Reference) -> dict[str, str]:
    """Why each figure of `row` that is not a number could not be taken from `motions`."""
    why = {}
    for key, value in row.items():
        if math.isfinite(value):
            continue
        if key.startswith(("fid", "diversity")):
            why[key] = f"needs 2 feature windows of {ref.window} frames; the motions have fewer"
        elif key in ("pj", "auj"):
            why[key] = "no transition lies inside the motions"
        elif key.endswith("_min"):
            why[key] = f"no motion has {COLLAPSE_WINDOW + 1} frames (a collapse window of speeds)"
        elif key.endswith("minute"):
            why[key] = "the motions differ in length (or are shorter than a collapse window)"
        else:
            why[key] = "not a number"
    return why


def _worst_minute(curve: Tensor, per_minute: int) -> float:
    """The lowest mean of the curve over whole minutes (a pause is not a collapse; a minute
    of stillness is)."""
    n = (curve.numel() // per_minute) * per_minute
    if n == 0:
        return float(curve.mean())
    return float(curve[:n].reshape(-1, per_minute).mean(dim=1).min())


def collapse_ratios(motions: Sequence[Motion], ref: Reference) -> tuple[Tensor, Tensor]:
    """(W,), (W,) speed and variance curves over the reference's lines (see `score`)."""
    curves = [collapse_curves(m) for m in motions]
    if len({c[0].numel() for c in curves}) == 1:
        speed = torch.stack([c[0] for c in curves]).mean(dim=0)
        variance = torch.stack([c[1] for c in curves]).mean(dim=0)
    else:
        speed = torch.cat([c[0] for c in curves])
        variance = torch.cat([c[1] for c in curves])
    return speed / ref.joint_speed, variance / ref.window_variance


def guide_error(motion: Motion, target: Motion, at: int) -> dict[str, float]:
    """Root-relative joint error (sizes) over a guide's frames, and the peak jerk into it.

    `target` is the guide clip, scheduled to cover motion frames at .. at + len - 1 (compared
    where the motion has them).
    """
    n = min(target.num_frames, motion.num_frames - at)
    if n <= 0 or at < 1:
        raise ValueError(f"a guide at frame {at} lies outside the {motion.num_frames} frames")
    got = _relative(motion.slice(at, at + n))
    want = _relative(target.slice(0, n))
    j = jerk(motion).double()
    return {
        "joint_error": float((got - want).norm(dim=-1).mean()),
        "pj_into_guide": float(j[max(0, at - TRANSITION_FRAMES) : at].max()),
    }


def path_error(motion: Motion, path_xz: Tensor, start: int) -> dict[str, float]:
    """Mean and max distance (sizes) between the root and a requested (L, 2) path from `start`."""
    got = motion.root_positions[start : start + path_xz.shape[0], [0, 2]].double()
    dist = (got - path_xz.double()[: got.shape[0]]).norm(dim=-1) / motion.skeleton.size()
    return {"path_error_mean": float(dist.mean()), "path_error_max": float(dist.max())}


def _relative(motion: Motion) -> Tensor:
    skel = motion.skeleton
    pos = motion.global_positions()[:, skel.body_joints()].double()
    return (pos - motion.root_positions[:, None].double()) / skel.size()


def _features(
    motions: Sequence[Motion], window: int, extract: Callable[[Motion, int], Tensor]
) -> Tensor:
    rows = [extract(m, window) for m in motions if m.num_frames >= window]
    if not rows:
        raise ValueError(f"no motion is as long as one feature window ({window} frames)")
    return torch.cat(rows)


def _sqrtm(matrix: Tensor) -> Tensor:
    values, vectors = torch.linalg.eigh((matrix + matrix.T) / 2)
    return (vectors * values.clamp_min(0).sqrt()) @ vectors.T


def _mean_pair_distance(rows: Tensor) -> float:
    if rows.shape[0] < 2:
        return math.nan
    if rows.shape[0] > DIVERSITY_SAMPLES:
        gen = torch.Generator().manual_seed(0)
        rows = rows[torch.randperm(rows.shape[0], generator=gen)[:DIVERSITY_SAMPLES]]
    d = torch.cdist(rows.double(), rows.double())
    n = rows.shape[0]
    return float(d.sum() / (n * (n - 1)))
