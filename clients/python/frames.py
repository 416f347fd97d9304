"""Stream messages decoded to numpy: the hello, the frames and the errors (docs/protocol.md,
section 4).

A frame is one instant of a session's motion. J joints, in GET /skeleton order:

    seq        gap-free sequence number, 0 for the session's first frame
    t          stream time in seconds, seq / fps (float32 on msgpack: prefer seq for long runs)
    root       (3,) world position of the skeleton's `root` joint, the model's units, Y up
    rotations  (J, 4) every joint's local rotation, unit quaternions (w, x, y, z)
    contacts   (4,) foot contact labels in [0, 1], in the skeleton's `contacts` order
    positions  (J, 3) global joint positions, only when the stream was opened with positions
    action     the action label the frame was made with, and `style` its style (None: no
               label, or a model that takes none)
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Literal

import msgpack
import numpy as np

WireFormat = Literal["msgpack", "json"]


@dataclass(frozen=True, eq=False)
class Frame:
    seq: int
    t: float
    root: np.ndarray  # (3,) float32
    rotations: np.ndarray  # (J, 4) float32, (w, x, y, z)
    contacts: np.ndarray  # (4,) float32
    positions: np.ndarray | None  # (J, 3) float32, or None
    received: float  # time.monotonic() when the message was decoded
    action: str | None = None
    style: str | None = None

    @classmethod
    def from_message(cls, msg: dict[str, Any], received: float) -> Frame:
        positions = msg.get("positions")
        return cls(
            seq=int(msg["seq"]),
            t=float(msg["t"]),
            root=np.asarray(msg["root"], dtype=np.float32).reshape(3),
            rotations=np.asarray(msg["rotations"], dtype=np.float32).reshape(-1, 4),
            contacts=np.asarray(msg["contacts"], dtype=np.float32).reshape(-1),
            positions=None
            if positions is None
            else np.asarray(positions, dtype=np.float32).reshape(-1, 3),
            received=received,
            action=msg.get("action"),
            style=msg.get("style"),
        )


@dataclass(frozen=True)
class Hello:
    """The first message of every connection: `next_seq` is the first frame it sends."""

    session: str
    fps: float
    frames_per_step: int
    next_seq: int
    format: str
    positions: bool
    protocol: int
    units: str | None = None  # of root and positions ("rig": an uploaded rig's own)
    rig: dict[str, Any] | None = None  # the rig frames are on: names, parents, offsets, ...
    regenerated: int = 0  # frames remade after a crash before this stream's first (docs)
    lost: int = 0  # frames asked for (resume) that no longer exist

    @classmethod
    def from_message(cls, msg: dict[str, Any]) -> Hello:
        return cls(
            session=str(msg["session"]),
            fps=float(msg["fps"]),
            frames_per_step=int(msg["frames_per_step"]),
            next_seq=int(msg["next_seq"]),
            format=str(msg["format"]),
            positions=bool(msg["positions"]),
            protocol=int(msg["protocol"]),
            units=None if msg.get("units") is None else str(msg["units"]),
            rig=msg.get("rig"),
            regenerated=int(msg.get("regenerated", 0)),
            lost=int(msg.get("lost", 0)),
        )


@dataclass(frozen=True)
class ErrorMessage:
    """An error message on the stream: the server refused a message of this client (`about`:
    its type, e.g. "control") and the stream goes on."""

    about: str | None
    message: str
    received: float  # time.monotonic() when the message was decoded

    @classmethod
    def from_message(cls, msg: dict[str, Any], received: float) -> ErrorMessage:
        about = msg.get("for")
        return cls(None if about is None else str(about), str(msg.get("message", "")), received)


def decode_message(data: bytes | str) -> dict[str, Any]:
    """One WebSocket message as a dict: binary messages are msgpack, text ones JSON."""
    out = msgpack.unpackb(data) if isinstance(data, bytes) else json.loads(data)
    if not isinstance(out, dict) or "type" not in out:
        raise ValueError("a stream message is a map with a 'type'")
    return out
