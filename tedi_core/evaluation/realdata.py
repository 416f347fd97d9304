"""What labelled streams are read against, from the real clips: their pace, turns and jerk.

Per action, the median over real clips of their mean root-relative joint speed (how much the
body moves, metrics.root_relative_speed), of their mean root speed over the ground
(`root_speed`: how fast it travels) and of their mean turn of the path (`path_turn`: how much
it wanders off its line); per style, that joint-speed median of its walks; and real
jerk: its 95th percentile, per action the median of the clips' mean jerk, and the median peak
of windows as long as a label switch's transition (switching.py). Speeds are in skeleton sizes
per second, jerk in sizes/s^3.
"""

from __future__ import annotations

import statistics
from typing import NamedTuple

import torch
from torch import Tensor

from tedi_core.data.dataset import Corpus, load_corpus
from tedi_core.data.features import decode_motion
from tedi_core.data.labels import ACTION_KEY, STYLE_KEY
from tedi_core.data.motion import Motion, root_relative_speed
from tedi_core.evaluation.metrics import jerk

MIN_FRAMES = 60  # shorter clips are left out (as the collapse reference does)
TURN_SECONDS = 1.0  # path_turn compares the directions of successive 1 s displacements
TURN_MIN_STEP = 0.1  # sizes: a shorter 1 s displacement has no direction worth reading


def root_speed(motion: Motion) -> Tensor:
    """(N - 1,) horizontal speed of the root, sizes/s."""
    xz = motion.root_positions[:, [0, 2]].double()
    return (xz[1:] - xz[:-1]).norm(dim=1) * motion.fps / motion.skeleton.size()


def path_turn(motion: Motion, seconds: float = TURN_SECONDS) -> Tensor:
    """(M,) how far the root's path turns, degrees per second: the angle between each
    `seconds`-long ground displacement and the next, over `seconds`. Displacements shorter than
    TURN_MIN_STEP sizes (standing, turning on the spot) have no direction and are left out, with
    the turns on either side of them; empty for a clip shorter than two displacements.

    A walk that keeps its line turns a few degrees a second; a heading that sways from step to
    step makes the path zigzag, and the figure shows it where the ground speed does not."""
    span = max(1, round(seconds * motion.fps))
    xz = motion.root_positions[::span, [0, 2]].double()
    step = xz[1:] - xz[:-1]  # (M + 1, 2), one per `seconds`
    moving = step.norm(dim=1) >= TURN_MIN_STEP * motion.skeleton.size()
    angle = torch.atan2(step[:, 1], step[:, 0])
    turn = torch.remainder(angle[1:] - angle[:-1] + torch.pi, 2 * torch.pi) - torch.pi
    keep = moving[1:] & moving[:-1]
    return turn[keep].abs().rad2deg() / (span / motion.fps)


class RealReference(NamedTuple):
    """What generated streams are compared with, from the real clips (see `real_reference`)."""

    medians: dict[str, float]  # per action: median of the clips' mean root-relative joint speed
    roots: dict[str, float]  # per action: median of the clips' mean root (ground) speed
    jerk: dict[str, float]  # "p95" and "window_peak_median", sizes/s^3
    walk_styles: dict[str, float]  # per style: the joint-speed median of its walk clips
    action_jerk: dict[str, float]  # per action: median of the clips' mean jerk, sizes/s^3
    turns: dict[str, float]  # per action: median of the clips' mean path_turn, degrees/s


def real_reference(corpus: Corpus, span: int) -> RealReference:
    """The reference of every clip of `corpus` of at least MIN_FRAMES frames; the jerk
    windows are `span` frames long (what a transition's peak jerk compares with)."""
    per_action: dict[str, list[float]] = {}
    per_action_root: dict[str, list[float]] = {}
    walk_styles: dict[str, list[float]] = {}
    jerks: list[Tensor] = []
    per_action_jerk: dict[str, list[float]] = {}
    peaks: list[float] = []
    per_action_turn: dict[str, list[float]] = {}
    for clip, feats in zip(corpus.clips, corpus.features, strict=True):
        if feats.shape[0] < MIN_FRAMES:
            continue
        motion = decode_motion(feats.double(), corpus.skeleton, corpus.fps)
        action = clip.labels.get(ACTION_KEY, "")
        speed = float(root_relative_speed(motion).mean())
        per_action.setdefault(action, []).append(speed)
        if action == "walk":
            walk_styles.setdefault(clip.labels.get(STYLE_KEY, ""), []).append(speed)
        per_action_root.setdefault(action, []).append(float(root_speed(motion).mean()))
        turn = path_turn(motion)
        if turn.numel():
            per_action_turn.setdefault(action, []).append(float(turn.mean()))
        j = jerk(motion).double()
        jerks.append(j)
        per_action_jerk.setdefault(action, []).append(float(j.mean()))
        peaks += [float(j[i : i + span].max()) for i in range(0, j.numel() - span + 1, span)]
    if not jerks:
        raise ValueError(f"no clip of the corpus has {MIN_FRAMES} frames or more")
    return RealReference(
        medians={a: statistics.median(v) for a, v in per_action.items()},
        roots={a: statistics.median(v) for a, v in per_action_root.items()},
        jerk={
            "p95": float(torch.quantile(torch.cat(jerks), 0.95)),
            "window_peak_median": statistics.median(peaks),
        },
        walk_styles={st: statistics.median(v) for st, v in walk_styles.items()},
        action_jerk={a: statistics.median(v) for a, v in per_action_jerk.items()},
        turns={a: statistics.median(v) for a, v in per_action_turn.items()},
    )


def real_speeds(data: str, fps: float, span: int) -> RealReference:
    """`real_reference` of the data folder's clips, loaded (or read from the cache) at `fps`."""
    return real_reference(load_corpus(data, fps=fps, progress=False), span)
