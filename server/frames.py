"""Streamed frames: generated features decoded to what a game needs, and their wire encodings.

A frame is the pose of one instant of a session's stream (docs/protocol.md, "Frame"):

    seq        gap-free sequence number, 0 for the session's first frame
    t          stream time in seconds, seq / fps
    root       world position (x, y, z) of the skeleton's root joint, the model's units (a
               stream may ask for metres: conventions.py)
    rotations  (J, 4) local rotation of every joint as a unit quaternion (w, x, y, z), or
               (x, y, z, w) for a stream that asks
    contacts   (4,) foot contact labels in [0, 1]: left heel, left toe, right heel, right toe,
               as generated (they drive the foot lock, which corrects the legs' rotations)
    positions  (J, 3) global joint positions, sent only to clients that ask for them
    action     the action label the frame was made with (None: no label), and
    style      its style label: both only in a conditioned model's frames

Decoding runs in the engine's thread, once per tick for every frame the tick produced. A
stream's foot lock (tedi_core/sampling/footlock.py) corrects its frames there, in order,
before anything is encoded: rotations and positions are the corrected pose; frames held for
a guide are not touched.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import msgpack
import numpy as np
from torch import Tensor

from tedi_core.data.features import decode
from tedi_core.data.rotations import matrix_to_quat
from tedi_core.data.skeleton import Skeleton, forward_kinematics
from tedi_core.model.checkpoint import TediModel
from tedi_core.sampling.footlock import FootLock, held_frames, run_locks
from tedi_server.conventions import WireConventions

WireFormat = Literal["msgpack", "json"]
XYZW = [1, 2, 3, 0]  # (w, x, y, z) -> (x, y, z, w)


@dataclass(frozen=True, eq=False)
class Frame:
    seq: int
    t: float
    root: np.ndarray  # (3,) float32
    rotations: np.ndarray  # (J, 4) float32
    contacts: np.ndarray  # (4,) float32
    skeleton: Skeleton
    local: Tensor  # (J, 3, 3) float64 local rotations, kept for positions
    world_root: Tensor  # (3,) float64
    labels: tuple[str | None, str | None] | None = None  # (action, style); None: unconditioned

    @functools.cached_property
    def positions(self) -> np.ndarray:
        """(J, 3) float32 global joint positions, computed on first use: only clients that ask
        for positions pay the forward kinematics, once per frame whatever their number."""
        _, pos = forward_kinematics(self.skeleton, self.local, self.world_root)
        return pos.float().numpy()

    def pose_message(self, root: list[float], rotations: list[list[float]]) -> dict[str, Any]:
        """The frame's message with this root and these rotations (the model's own, converted
        to the stream's conventions, or another rig's: rigs.py); no positions."""
        msg: dict[str, Any] = {
            "type": "frame",
            "seq": self.seq,
            "t": self.t,
            "root": root,
            "rotations": rotations,
            "contacts": self.contacts.tolist(),
        }
        if self.labels is not None:
            msg["action"], msg["style"] = self.labels
        return msg

    def message(self, positions: bool, wire: WireConventions | None = None) -> dict[str, Any]:
        """The frame's message; `wire` (None: the model's own conventions) scales root and
        positions to the stream's units and reorders its quaternions."""
        scale = np.float32(1.0 if wire is None else wire.scale)
        rotations = self.rotations[:, XYZW] if wire is not None and wire.xyzw else self.rotations
        root = self.root * scale if scale != 1 else self.root
        msg = self.pose_message(root.tolist(), rotations.tolist())
        if positions:
            msg["positions"] = (self.positions * scale if scale != 1 else self.positions).tolist()
        return msg


def decode_frames(
    model: TediModel,
    normalised: Tensor,
    origins: Tensor,
    first_seqs: list[int],
    fps: list[float],
    locks: Sequence[FootLock | None] | None = None,
    guides: Sequence[Sequence[tuple[int, int]]] | None = None,
    label_ids: Tensor | None = None,
) -> tuple[list[list[Frame]], Tensor]:
    """Frames of B streams' normalised (B, N, C) features, all decoded in one batch.

    origins (B, 2): each stream's root ground position before its first frame here. locks: each
    stream's foot lock (None: none), advanced through these frames; guides: each stream's guide
    spans [start, stop) in seqs, which its lock leaves alone. label_ids (B, 2, N): the action and
    style ids each frame was made with (a conditioned model's; None: frames carry none).
    Returns per stream its N frames, and the new origins (B, 2): the last frames' ground
    positions.
    """
    raw = model.normalizer.denormalize(normalised.detach().cpu().double())
    rotations, root = decode(raw, model.skeleton, origins.double())  # (B, N, J, 3, 3), (B, N, 3)
    labels = raw[..., model.layout.contacts].clamp(0, 1)  # (B, N, 4)
    n = raw.shape[1]
    if locks is not None:
        holds = [
            held_frames(first, n, guides[b] if guides else [], lock.config.ease_frames)
            if lock is not None
            else []
            for b, (first, lock) in enumerate(zip(first_seqs, locks, strict=True))
        ]
        rotations = run_locks(locks, rotations, root, labels, holds)
    quats = matrix_to_quat(rotations).float().numpy()
    contacts = labels.float().numpy()
    root_np = root.float().numpy()
    named = _names(model, label_ids, raw.shape[:2])
    frames = [
        [
            Frame(
                seq=first + i,
                t=(first + i) / rate,
                root=root_np[b, i],
                rotations=quats[b, i],
                contacts=contacts[b, i],
                skeleton=model.skeleton,
                local=rotations[b, i],
                world_root=root[b, i],
                labels=None if named is None else named[b][i],
            )
            for i in range(n)
        ]
        for b, (first, rate) in enumerate(zip(first_seqs, fps, strict=True))
    ]
    return frames, root[:, -1][:, [0, 2]].float()


def _names(
    model: TediModel, labels: Tensor | None, shape: tuple[int, ...]
) -> list[list[tuple[str | None, str | None]]] | None:
    """Per stream and frame the (action, style) names of (B, 2, N) ids."""
    if labels is None:
        return None
    if tuple(labels.shape) != (shape[0], 2, shape[1]):
        raise ValueError(f"labels must be {(shape[0], 2, shape[1])}, got {tuple(labels.shape)}")
    vocab = model.config.vocabulary
    ids = labels.tolist()
    return [
        [(vocab.name("action", a), vocab.name("style", s)) for a, s in zip(*row, strict=True)]
        for row in ids
    ]


def encode(message: dict[str, Any], wire: WireFormat) -> bytes | str:
    """A message as one WebSocket message: binary msgpack (floats as float32) or JSON text."""
    if wire == "msgpack":
        return msgpack.packb(message, use_single_float=True)
    return json.dumps(message, separators=(",", ":"))


def decode_message(data: bytes | str) -> dict[str, Any]:
    """The inverse of encode() (clients and tests)."""
    out = msgpack.unpackb(data) if isinstance(data, bytes) else json.loads(data)
    if not isinstance(out, dict):
        raise ValueError("a message is a map")
    return out
