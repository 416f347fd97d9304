"""Frames on the user's rig: a stream's `rig` option and a session's uploaded rig.

    WS /sessions/{id}/stream?rig=vrm|mixamo|ue5   a built-in T-pose rig (tedi_client.retarget)
    PUT /sessions/{id}/rig                       a rig of the client's own, then ?rig=session

The model's frames are retargeted as they are sent (tedi_client.retarget, delta-world with the
source's rest matched to the target's rest): rotations are the target joints' local rotations,
root the target root's world position, the path scaled by the ratio of leg lengths. The
source's natural pose, from which the rest match takes each bone's twist, is the data's mean
pose (tedi_core.data.features.mean_pose), the same one GET /skeleton reports as "pose".
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tedi_client.records import Skeleton as ClientSkeleton
from tedi_client.retarget import (
    BUILTIN_MAPS,
    Retarget,
    TargetRig,
    forward_kinematics,
    retarget_for,
)
from tedi_client.rigs import rig_from_json
from tedi_core.data.features import mean_pose
from tedi_core.data.rotations import matrix_to_quat
from tedi_core.model.checkpoint import TediModel
from tedi_server.frames import XYZW, Frame

SESSION = "session"  # ?rig=session: the rig uploaded to the session
MAX_JOINTS = 256  # joints an uploaded rig may have


@dataclass(frozen=True, eq=False)
class StreamRig:
    """One rig frames are sent on: the retarget, and whether its units are the model's."""

    retarget: Retarget
    name: str  # the built-in rig's name, or "session"
    model_units: bool  # a built-in rig shares the skeleton's units; an uploaded one has its own
    upload: dict[str, Any] | None = None  # an uploaded rig's body as given (snapshots carry it)

    def describe(self, scale: float) -> dict[str, Any]:
        """The hello's "rig": the joints frames list, in order, with offsets in wire units."""
        target = self.retarget.target
        return {
            "name": self.name,
            "names": list(target.names),
            "parents": list(target.parents),
            "offsets": (np.asarray(target.offsets) * scale).tolist(),
            "rest": target.rest_rotations().tolist(),
            "root": target.root,
        }

    def messages(
        self, frames: Sequence[Frame], positions: bool, scale: float, xyzw: bool
    ) -> list[dict[str, Any]]:
        """The frames' messages on this rig, retargeted as one batch."""
        root = np.stack([f.root for f in frames]).astype(np.float64)
        rotations = np.stack([f.rotations for f in frames]).astype(np.float64)
        root_t, local_t = self.retarget.apply(root, rotations)
        pos = forward_kinematics(self.retarget.target, root_t, local_t)[1] if positions else None
        quats = (local_t[..., XYZW] if xyzw else local_t).astype(np.float32)
        root_t = (root_t * scale).astype(np.float32)
        out = []
        for i, frame in enumerate(frames):
            msg = frame.pose_message(root_t[i].tolist(), quats[i].tolist())
            if pos is not None:
                msg["positions"] = (pos[i] * scale).astype(np.float32).tolist()
            out.append(msg)
        return out


class ModelRigs:
    """The model's skeleton as the retargeting sees it, and its built-in rigs (made once)."""

    def __init__(self, model: TediModel) -> None:
        skel = model.skeleton
        self.pose = matrix_to_quat(mean_pose(model.normalizer.mean, skel)).double().numpy()
        self.skeleton = ClientSkeleton(
            names=tuple(skel.names),
            parents=tuple(skel.parents),
            offsets=np.asarray(skel.offsets, dtype=np.float64),
            root=skel.root,
            fps=model.config.fps,
            frames_per_step=tuple(model.config.frames_per_step),
            contacts=(),
        )
        self._made: dict[str, StreamRig] = {}

    @functools.cached_property
    def builtin(self) -> tuple[str, ...]:
        """The built-in rigs this skeleton can drive (all of them for the bundled skeleton)."""
        return tuple(n for n, m in BUILTIN_MAPS.items() if set(m) <= set(self.skeleton.names))

    def named(self, name: str) -> StreamRig:
        """A built-in rig, made on first use; ValueError says which exist."""
        if name not in self.builtin:
            raise ValueError(
                f"rig must be one of {[*self.builtin, SESSION]}"
                if self.builtin
                else f"this model's skeleton has no built-in rig: upload one and use {SESSION}"
            )
        if name not in self._made:
            retarget = retarget_for(self.skeleton, name, reference=self.pose)
            self._made[name] = StreamRig(retarget, name, True)
        return self._made[name]

    def uploaded(self, body: Mapping[str, Any]) -> StreamRig:
        """A rig from PUT /sessions/{id}/rig: {"rig": {...}, "map": name, object or null}."""
        rig = rig_from_json(body.get("rig"), MAX_JOINTS)
        names = self._map(body.get("map"), rig)
        retarget = retarget_for(self.skeleton, rig, names, reference=self.pose)
        upload = {"rig": body.get("rig"), "map": body.get("map")}
        return StreamRig(retarget, SESSION, False, upload)

    def _map(self, value: Any, rig: TargetRig) -> dict[str, str] | None:
        if value is None:
            return None
        if isinstance(value, str):
            if value not in BUILTIN_MAPS:
                raise ValueError(f"map must be one of {sorted(BUILTIN_MAPS)} or an object")
            known = self.skeleton.names
            return {s: t for s, t in BUILTIN_MAPS[value].items() if s in known and t in rig.names}
        if isinstance(value, dict) and all(
            isinstance(k, str) and isinstance(v, str) for k, v in value.items()
        ):
            return dict(value)
        raise ValueError("map is a built-in map's name or an object {model joint: rig joint}")
