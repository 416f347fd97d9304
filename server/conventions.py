"""The coordinate conventions of a model's frames, and the stream options that convert them
(docs/protocol.md, "GET /skeleton" and "The WebSocket stream").

A model's frames are in its skeleton's units (the bundled models': centimetres, as their BVH
files; a checkpoint's `metadata["units"]` says otherwise), Y up, +Z forward (a heading of 0,
`atan2(x, z)` in tedi_core/sampling/command.py), right-handed, quaternions (w, x, y, z). A
stream may ask for metres (`units=m`) and (x, y, z, w) quaternions (`quaternion=xyzw`).
`model_hash` names the weights and skeleton, so that a client notices another model.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

from tedi_core.model.checkpoint import TediModel
from tedi_core.model.onnx import network_digest

Units = Literal["cm", "m"]
QuaternionOrder = Literal["wxyz", "xyzw"]
METRES_PER_UNIT: dict[str, float] = {"cm": 0.01, "m": 1.0}
UP, FORWARD, HANDEDNESS = "y", "z", "right"


def model_units(model: TediModel) -> Units:
    """The units of the model's skeleton offsets and root positions."""
    units = model.metadata.get("units", "cm")
    if units not in get_args(Units):
        raise ValueError(f"the checkpoint's units must be one of {get_args(Units)}, got {units!r}")
    return units


def model_hash(model: TediModel) -> str:
    """A short digest of the network's weights and the skeleton (names, parents, offsets)."""
    skel = model.skeleton
    return network_digest(
        model.network, list(skel.names), list(skel.parents), skel.offsets.tolist()
    )[:16]


@dataclass(frozen=True)
class WireConventions:
    """How one stream's frames are written: the units and quaternion order it asked for."""

    units: Units
    quaternion: QuaternionOrder
    scale: float  # model units to `units`: positions and root are multiplied by it

    @property
    def xyzw(self) -> bool:
        return self.quaternion == "xyzw"


def parse_conventions(units: str | None, quaternion: str, native: Units) -> WireConventions:
    """The stream's `units` (None: the model's own) and `quaternion` options; ValueError names
    the bad one."""
    chosen = native if units is None else units
    if chosen not in get_args(Units):
        raise ValueError("units must be cm or m")
    if quaternion not in get_args(QuaternionOrder):
        raise ValueError("quaternion must be wxyz or xyzw")
    scale = METRES_PER_UNIT[native] / METRES_PER_UNIT[chosen]
    return WireConventions(chosen, quaternion, scale)  # type: ignore[arg-type]
