"""What a client sends to steer a session: clips (primers, guides), trajectories, labels and
live commands (a ground velocity and facing).

A `Clip` is motion given one of the ways the server takes it (docs/protocol.md, "motion
input"): a clip's name from GET /clips, BVH text of the model's skeleton (read here from a file
when given a path), or frames in the stream's own format.
"""

from __future__ import annotations

import enum
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from tedi_client.frames import Frame


class _Keep(enum.Enum):
    KEEP = "keep"


KEEP = _Keep.KEEP  # set_labels: leave this label as it is in force (None clears it)
LabelArg = str | None | Literal[_Keep.KEEP]
GroundVector = Sequence[float] | np.ndarray  # world [x, z]: a tuple, a list, a numpy array
Transition = Literal["quick", "planned"]  # how set_labels makes a change (docs/protocol.md)
TRANSITIONS: tuple[Transition, ...] = ("quick", "planned")


def ground_vector(name: str, value: GroundVector | None) -> list[float] | None:
    """`value` as the [x, z] floats a command sends (None stays None, for null); ValueError
    for anything but two finite numbers."""
    if value is None:
        return None
    try:
        xz = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be [x, z], two numbers, got {value!r}") from None
    if xz.shape != (2,):
        raise ValueError(f"{name} must be [x, z], two numbers, got shape {xz.shape}")
    if not np.isfinite(xz).all():
        raise ValueError(f"{name} must be finite, got {xz.tolist()}")
    return [float(xz[0]), float(xz[1])]


def control_body(velocity: GroundVector | None, facing: GroundVector | None) -> dict[str, Any]:
    """A live command's fields, {"velocity": [x, z] | None, "facing": [x, z] | None}."""
    return {
        "velocity": ground_vector("velocity", velocity),
        "facing": ground_vector("facing", facing),
    }


@dataclass(frozen=True)
class Clip:
    """Motion for a primer or a guide; build it with `named`, `bvh`, `file` or `from_frames`."""

    body: dict[str, Any]  # the request fields: {"clip": name}, {"bvh": text} or {"frames": ...}
    label: str  # for messages: the name, the file, or "BVH text"

    @classmethod
    def named(cls, name: str) -> Clip:
        """A clip the server offers by name (GET /clips)."""
        return cls({"clip": name}, name)

    @classmethod
    def bvh(cls, text: str) -> Clip:
        """BVH text of the model's skeleton, at any frame rate (the server resamples)."""
        return cls({"bvh": text}, "BVH text")

    @classmethod
    def file(cls, path: str | os.PathLike[str]) -> Clip:
        """A BVH file of the model's skeleton (read now; OSError if it cannot be read)."""
        return cls({"bvh": Path(path).read_text(encoding="utf-8-sig")}, os.fspath(path))

    @classmethod
    def from_frames(cls, frames: Sequence[Frame], fps: float) -> Clip:
        """Frames as the stream sends them (e.g. a recording), sent back as a clip."""
        if not frames:
            raise ValueError("a clip needs at least one frame")
        body = {
            "fps": float(fps),
            "root": np.stack([f.root for f in frames]).astype(np.float64).tolist(),
            "rotations": np.stack([f.rotations for f in frames]).astype(np.float64).tolist(),
        }
        return cls({"frames": body}, f"{len(frames)} frames")


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A ground path for the root from session frame `start` on, one point per frame.

    xz (N, 2) world x and z of the root; height (N,) its y, or None to leave it to the model.
    """

    start: int
    xz: np.ndarray  # (N, 2) float64
    height: np.ndarray | None = None  # (N,) float64

    def __post_init__(self) -> None:
        xz = np.asarray(self.xz, dtype=np.float64)
        if xz.ndim != 2 or xz.shape[1] != 2 or len(xz) == 0:
            raise ValueError(f"xz must be (N, 2) with N >= 1, got shape {xz.shape}")
        object.__setattr__(self, "xz", xz)
        if self.height is not None:
            height = np.asarray(self.height, dtype=np.float64)
            if height.shape != (len(xz),):
                raise ValueError(f"height must have one value per xz point ({len(xz)})")
            object.__setattr__(self, "height", height)
        if not (np.isfinite(xz).all() and (self.height is None or np.isfinite(self.height).all())):
            raise ValueError("a trajectory holds only finite numbers")

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Trajectory:
        """{"start": n, "xz": [[x, z], ...], "height": [y, ...]} (height optional)."""
        unknown = set(data) - {"start", "xz", "height"}
        if unknown or "start" not in data or "xz" not in data:
            raise ValueError(
                'a trajectory is {"start": n, "xz": [[x, z], ...], "height": [...]}'
                + (f"; unknown fields {sorted(unknown)}" if unknown else "")
            )
        start, height = data["start"], data.get("height")
        if not isinstance(start, int) or isinstance(start, bool):
            raise ValueError(f"start must be a whole frame number, got {start!r}")
        return cls(start, np.asarray(data["xz"]), None if height is None else np.asarray(height))

    @classmethod
    def from_file(cls, path: str | os.PathLike[str]) -> Trajectory:
        """A trajectory JSON file (ValueError if malformed, OSError if unreadable)."""
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except json.JSONDecodeError as err:
            raise ValueError(f"{os.fspath(path)}: not JSON: {err}") from err
        if not isinstance(data, dict):
            raise ValueError(f"{os.fspath(path)}: a trajectory file holds one JSON object")
        try:
            return cls.from_json(data)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{os.fspath(path)}: {err}") from err

    def body(self) -> dict[str, Any]:
        out: dict[str, Any] = {"start": self.start, "xz": self.xz.tolist()}
        if self.height is not None:
            out["height"] = self.height.tolist()
        return out
