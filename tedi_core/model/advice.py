"""How a checkpoint advises sampling it: the defaults of RollingSampler, saved with the weights.

A checkpoint stores its advice under metadata["sampling"] as plain numbers (so older files and
other readers see a dict); `load_model` turns it into a SamplingAdvice once, and every reader
(the sampler, the trainer's warm start, the evaluation reports) goes through this type. Keys are
checked when read: a misspelt key or a value out of range is a CheckpointError at load, not a
silent default at the first stream.

Fields (all optional in the file; absent ones take the plain sampler's value)
    temperature       noise scale of posterior steps into the levels >= hot_from (1: exact)
    hot_from          the first level whose posterior noise is scaled by `temperature`
    smoothing         output smoothing half-width w in frames (0: off)
    smoothing_cutoff  low-pass cutoff in Hz of the smoothing kernel (None: the Gaussian)
    guidance          classifier-free guidance scale w of a labelled stream (1: one pass)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

MAX_GUIDANCE = 10.0


@dataclass(frozen=True)
class SamplingAdvice:
    temperature: float = 1.0
    hot_from: int = 0
    smoothing: int = 0
    smoothing_cutoff: float | None = None
    guidance: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.temperature) and self.temperature > 0):
            raise ValueError(f"temperature must be positive, got {self.temperature}")
        if self.smoothing < 0:
            raise ValueError(f"smoothing must be at least 0, got {self.smoothing}")
        if self.smoothing_cutoff is not None and not (
            math.isfinite(self.smoothing_cutoff) and self.smoothing_cutoff > 0
        ):
            raise ValueError(f"smoothing_cutoff must be positive, got {self.smoothing_cutoff}")
        check_guidance(self.guidance)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SamplingAdvice:
        """The advice of a checkpoint's metadata["sampling"]; ValueError on an unknown key or
        a value that is not a number. A cutoff of 0 (or none) means the Gaussian."""
        unknown = sorted(set(data) - set(FIELDS))
        if unknown:
            raise ValueError(f"unknown sampling advice {unknown}; known: {list(FIELDS)}")
        values: dict[str, Any] = {}
        for key, raw in data.items():
            if raw is None or isinstance(raw, bool) or not isinstance(raw, (int, float)):
                if key == "smoothing_cutoff" and raw is None:
                    continue
                raise ValueError(f"sampling advice {key} must be a number, got {raw!r}")
            values[key] = _typed(key, raw)
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        """Plain numbers for the checkpoint (the cutoff left out where it is the Gaussian)."""
        data = dataclasses.asdict(self)
        if self.smoothing_cutoff is None:
            del data["smoothing_cutoff"]
        return data

    def overridden(self, spec: str) -> SamplingAdvice:
        """This advice with "key=value,..." items replacing fields (a command's --advice)."""
        values = self.to_dict()
        for item in spec.split(","):
            key, sep, value = (part.strip() for part in item.partition("="))
            if not sep or key not in FIELDS:
                raise ValueError(f"advice wants KEY=VALUE, KEY in {list(FIELDS)}: {item!r}")
            try:
                values[key] = float(value)
            except ValueError:
                raise ValueError(f"advice {key}: {value!r} is not a number") from None
        return SamplingAdvice.from_dict(values)


FIELDS = tuple(f.name for f in dataclasses.fields(SamplingAdvice))


def _typed(key: str, raw: float) -> Any:
    if key in ("hot_from", "smoothing"):
        if raw != int(raw):
            raise ValueError(f"sampling advice {key} must be a whole number, got {raw}")
        return int(raw)
    if key == "smoothing_cutoff":
        return float(raw) or None  # 0: the Gaussian
    return float(raw)


def check_guidance(scale: float) -> float:
    """`scale` if it is a usable classifier-free guidance scale (finite, 0 to MAX_GUIDANCE)."""
    if not (math.isfinite(scale) and 0.0 <= scale <= MAX_GUIDANCE):
        raise ValueError(f"guidance must lie in [0, {MAX_GUIDANCE}], got {scale}")
    return float(scale)
