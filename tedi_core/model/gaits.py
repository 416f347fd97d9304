"""How fast each action goes: the real ground speeds of the data, saved with the weights.

A conditioned model knows actions by name; a game steers by speed. The speed table links the
two, from the data the model was trained on: per action of the vocabulary, the median over its
clips of their mean root ground speed, in skeleton sizes per second (about legs per second). A
checkpoint stores it under metadata["gaits"] as plain numbers ({"walk": 1.2, "run": 2.65, ...});
the trainer writes it (`gaits_of_corpus`).

Readers:
    - a live command picks the gait of its speed (`Gaits.action_for`) among the locomotion
      actions (GAIT_ACTIONS): the nearest on a log scale, so the switch from one gait to the
      next lies at the geometric mean of their speeds, with HYSTERESIS around it so that a
      speed near the switch does not flicker between two gaits; below STAND x the slowest
      gait's speed the body stands ("no action");
    - a quick label switch paces the root at the new action's speed (`Gaits.speed_of`).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from tedi_core.data.dataset import Corpus
from tedi_core.data.features import FeatureLayout
from tedi_core.data.labels import ACTION_KEY

GAIT_ACTIONS = ("walk", "run", "dash")  # the locomotion gaits a speed picks, where present
STAND = 0.5  # below this fraction of the slowest gait's speed the body stands
HYSTERESIS = 0.1  # a gait in force is kept until the speed is this much (log) past a switch
MIN_CLIP_FRAMES = 60  # shorter clips are left out of the medians


@dataclass(frozen=True)
class Gaits:
    """Actions and their real ground speeds (sizes/s)."""

    speeds: Mapping[str, float]

    def __post_init__(self) -> None:
        for name, speed in self.speeds.items():
            if not (math.isfinite(speed) and speed >= 0):
                raise ValueError(f"action {name!r} needs a speed >= 0, got {speed}")
        if not self.gaits:
            raise ValueError(f"a speed table needs one of the gaits {GAIT_ACTIONS}")

    @property
    def gaits(self) -> list[tuple[str, float]]:
        """The locomotion gaits of the table, slowest first."""
        found = [(a, self.speeds[a]) for a in GAIT_ACTIONS if self.speeds.get(a, 0) > 0]
        return sorted(found, key=lambda item: item[1])

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Gaits:
        """The table of metadata["gaits"]; ValueError unless every value is a number >= 0."""
        speeds = {}
        for name, value in data.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"action {name!r} speed must be a number, got {value!r}")
            speeds[str(name)] = float(value)
        return cls(speeds)

    def to_dict(self) -> dict[str, float]:
        return dict(self.speeds)

    def action_for(self, speed: float, current: str | None = None) -> str | None:
        """The gait of a ground speed in sizes/s (None: standing); `current`, the gait in
        force, is kept while the speed is within HYSTERESIS of its range."""
        gaits = self.gaits
        h = HYSTERESIS
        stand = STAND * gaits[0][1] * math.exp(h if current is None else -h)
        if speed < stand:
            return None

        def distance(gait: tuple[str, float]) -> float:
            return abs(math.log(speed / gait[1])) - (h if gait[0] == current else 0.0)

        return min(gaits, key=distance)[0]

    def speed_of(self, action: str | None) -> float | None:
        """The real speed of `action` in sizes/s: 0 for standing (None); None if unknown."""
        if action is None:
            return 0.0
        return self.speeds.get(action)


def gaits_of(metadata: Mapping[str, Any]) -> Gaits | None:
    """The speed table of a checkpoint's metadata, None where it has none."""
    data = metadata.get("gaits")
    return None if data is None else Gaits.from_dict(data)


def gaits_of_corpus(corpus: Corpus, actions: tuple[str, ...]) -> Gaits | None:
    """The table of a labelled corpus: every action of `actions` with clips of at least
    MIN_CLIP_FRAMES frames; None where no gait has such clips."""
    size = corpus.skeleton.size()
    root_xz = FeatureLayout(corpus.skeleton.num_joints).root_xz
    speeds: dict[str, list[float]] = {}
    for clip, feats in zip(corpus.clips, corpus.features, strict=True):
        action = clip.labels.get(ACTION_KEY)
        if action not in actions or feats.shape[0] < MIN_CLIP_FRAMES:
            continue
        per_frame = feats[:, root_xz].double().norm(dim=1) * corpus.fps / size
        speeds.setdefault(str(action), []).append(float(per_frame.mean()))
    if not any(a in speeds for a in GAIT_ACTIONS):
        return None
    return Gaits({a: statistics.median(v) for a, v in sorted(speeds.items())})
