"""The server's JSON answers as typed, frozen records (docs/protocol.md, section 3).

Each record has `from_json`, which reads the fields it knows and ignores the rest, so a newer
server that adds fields does not break an older client.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np

GuideState = Literal["scheduled", "playing", "done", "cancelled"]


class Rig(Protocol):
    """What posing needs of a skeleton (this Skeleton and tedi_core's both have it)."""

    @property
    def names(self) -> tuple[str, ...]: ...
    @property
    def parents(self) -> tuple[int, ...]: ...
    @property
    def offsets(self) -> np.ndarray: ...  # (J, 3) rest translations in the parent's frame
    @property
    def root(self) -> int: ...  # the joint whose world position frames carry


@dataclass(frozen=True, eq=False)
class Skeleton:
    """GET /skeleton: the hierarchy frames are posed on. J joints, in frame order.

    `root` is the joint whose world position frames carry; joints above it are static carriers
    at their offsets (they still rotate what hangs below them).
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]  # -1 for the top of the hierarchy
    offsets: np.ndarray  # (J, 3) float64, each joint's rest translation in its parent's frame
    root: int
    fps: float
    frames_per_step: tuple[int, ...]  # the values sessions may be created with
    contacts: tuple[str, ...]  # the order of a frame's contacts
    units: str | None = None  # of offsets and root ("cm", "m"); None: the server did not say
    pose: np.ndarray | None = None  # (J, 4) a natural pose (w, x, y, z); None: not given

    @property
    def num_joints(self) -> int:
        return len(self.names)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Skeleton:
        joints = data["joints"]
        return cls(
            names=tuple(str(j["name"]) for j in joints),
            parents=tuple(int(j["parent"]) for j in joints),
            offsets=np.array([j["offset"] for j in joints], dtype=np.float64).reshape(-1, 3),
            root=int(data["root"]),
            fps=float(data["fps"]),
            frames_per_step=tuple(int(s) for s in data["frames_per_step"]),
            contacts=tuple(str(c) for c in data["contacts"]),
            units=None if data.get("units") is None else str(data["units"]),
            pose=None
            if data.get("pose") is None
            else np.array(data["pose"], dtype=np.float64).reshape(-1, 4),
        )


@dataclass(frozen=True)
class ClipInfo:
    """An element of GET /clips: a clip usable by name as a primer or a guide."""

    name: str
    frames: int
    seconds: float
    source: str  # "bundled" or "clips_dir"

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ClipInfo:
        return cls(str(data["name"]), int(data["frames"]), float(data["seconds"]), data["source"])


@dataclass(frozen=True)
class Guide:
    """A scheduled guide: it plays on session frames `start` to `last` (both included)."""

    id: int
    name: str  # the clip's name, "upload.bvh" or "upload.frames"
    start: int
    last: int
    state: GuideState

    @property
    def frames(self) -> range:
        """The seqs the guide covers."""
        return range(self.start, self.last + 1)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Guide:
        return cls(
            int(data["id"]), str(data["name"]), int(data["start"]), int(data["last"]), data["state"]
        )


@dataclass(frozen=True)
class TrajectorySpan:
    """The session frames a trajectory covers, `start` to `last` (both included)."""

    start: int
    last: int

    @property
    def frames(self) -> range:
        return range(self.start, self.last + 1)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> TrajectorySpan:
        return cls(int(data["start"]), int(data["last"]))


@dataclass(frozen=True)
class SessionInfo:
    """POST /sessions: what a new session was created with (the token is kept by the session)."""

    id: str
    seed: int
    fps: float
    frames_per_step: int
    next_seq: int  # the first frame a new client receives

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> SessionInfo:
        return cls(
            str(data["id"]),
            int(data["seed"]),
            float(data["fps"]),
            int(data["frames_per_step"]),
            int(data["next_seq"]),
        )


@dataclass(frozen=True)
class ModelLabels:
    """GET /labels: the action and style names the server's model knows."""

    conditioned: bool  # False: the model takes no labels (set_labels raises Conflict)
    actions: tuple[str, ...]
    styles: tuple[str, ...]
    guidance: float  # the default classifier-free guidance scale

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ModelLabels:
        return cls(
            bool(data["conditioned"]),
            tuple(str(a) for a in data["actions"]),
            tuple(str(s) for s in data["styles"]),
            float(data["guidance"]),
        )


@dataclass(frozen=True)
class Labels:
    """An action and a style label (None: no label)."""

    action: str | None
    style: str | None

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Labels:
        return cls(data.get("action"), data.get("style"))


@dataclass(frozen=True)
class LabelChange:
    """A planned change: frames from seq `frame` on carry these labels."""

    frame: int
    action: str | None
    style: str | None

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> LabelChange:
        return cls(int(data["frame"]), data.get("action"), data.get("style"))


@dataclass(frozen=True)
class LabelSet:
    """PUT /sessions/{id}/labels: the labels are fully in force from seq `frame` on; frames
    from `planned_from` on may differ from before (they share the buffer with the change)."""

    frame: int
    planned_from: int
    action: str | None
    style: str | None
    guidance: float
    transition: str = "planned"  # "quick" or "planned", as the server made it
    pace: float | None = None  # a quick switch's root ground speed (units/s); None: the model's

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> LabelSet:
        pace = data.get("pace")
        return cls(
            int(data["frame"]),
            int(data["planned_from"]),
            data.get("action"),
            data.get("style"),
            float(data["guidance"]),
            str(data.get("transition", "planned")),
            None if pace is None else float(pace),
        )


@dataclass(frozen=True)
class ControlSet:
    """PUT /sessions/{id}/control: the command answers from seq `frame` on, reached over
    `ramp_frames` frames; `action` is the action label in force from `frame` (the gait the
    speed picked, or the client's own; None: no label, or a model that takes none).

    `superseded` (202): the command came faster than the server's TEDI_CONTROL_RATE and a
    newer one replaced it while it waited for its slot; it was never applied (`frame` None).
    """

    frame: int | None
    velocity: tuple[float, float] | None  # as asked: the root's ground velocity (units/s)
    facing: tuple[float, float] | None  # as asked: the direction the body faces
    action: str | None
    ramp_frames: int
    superseded: bool = False

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ControlSet:
        frame = data.get("frame")
        return cls(
            None if frame is None else int(frame),
            _pair(data.get("velocity")),
            _pair(data.get("facing")),
            data.get("action"),
            int(data.get("ramp_frames", 0)),
            bool(data.get("superseded", False)),
        )


@dataclass(frozen=True)
class ControlState:
    """The `control` of GET /sessions/{id}: the live command in force from seq `frame` on."""

    velocity: tuple[float, float] | None
    facing: tuple[float, float] | None
    frame: int

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ControlState:
        return cls(_pair(data.get("velocity")), _pair(data.get("facing")), int(data["frame"]))


@dataclass(frozen=True)
class ControlInfo:
    """GET /control: what a live command takes on the server's model."""

    max_speed: float  # the fastest velocity accepted (units/s)
    gaits: dict[str, float]  # each gait's real median ground speed (units/s); {}: no table
    fps: float
    units: str | None = None  # the skeleton's length unit ("cm" for the bundled model)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ControlInfo:
        gaits = data.get("gaits") or {}
        units = data.get("units")
        return cls(
            float(data["max_speed"]),
            {str(k): float(v) for k, v in gaits.items()},
            float(data["fps"]),
            None if units is None else str(units),
        )


@dataclass(frozen=True)
class SessionStatus:
    """GET /sessions/{id}."""

    id: str
    seed: int
    fps: float
    frames_per_step: int
    next_seq: int  # the next frame the engine generates
    oldest_seq: int  # the oldest frame still kept for resuming
    earliest_schedulable: int  # the first seq a guide or trajectory sent now can start at
    clients: int
    lookahead: int
    guides: tuple[Guide, ...]  # pending ones: scheduled or playing
    trajectory: TrajectorySpan | None
    primer: str | None
    idle_s: float
    labels: Labels | None = None  # in force at next_seq; None: the model takes no labels
    planned: tuple[LabelChange, ...] = ()  # later frames where the labels change
    guidance: float | None = None  # the session's guidance scale (None: no labels)
    control: ControlState | None = None  # the live command (None: the motion is the model's)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> SessionStatus:
        traj, labels, guidance = data.get("trajectory"), data.get("labels"), data.get("guidance")
        control = data.get("control")
        return cls(
            id=str(data["id"]),
            seed=int(data["seed"]),
            fps=float(data["fps"]),
            frames_per_step=int(data["frames_per_step"]),
            next_seq=int(data["next_seq"]),
            oldest_seq=int(data["oldest_seq"]),
            earliest_schedulable=int(data["earliest_schedulable"]),
            clients=int(data["clients"]),
            lookahead=int(data["lookahead"]),
            guides=tuple(Guide.from_json(g) for g in data.get("guides", [])),
            trajectory=None if traj is None else TrajectorySpan.from_json(traj),
            primer=data.get("primer"),
            idle_s=float(data["idle_s"]),
            labels=None if labels is None else Labels.from_json(labels),
            planned=tuple(LabelChange.from_json(p) for p in data.get("planned", [])),
            guidance=None if guidance is None else float(guidance),
            control=None if control is None else ControlState.from_json(control),
        )


@dataclass(frozen=True)
class PrimerSet:
    """PUT /sessions/{id}/primer: the new motion starts at seq `starts_at`."""

    starts_at: int
    primer_frames: int
    guides_cancelled: int

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> PrimerSet:
        return cls(
            int(data["starts_at"]), int(data["primer_frames"]), int(data["guides_cancelled"])
        )


def _pair(value: Any) -> tuple[float, float] | None:
    """An [x, z] of the server as a tuple of floats (None stays None)."""
    return None if value is None else (float(value[0]), float(value[1]))
