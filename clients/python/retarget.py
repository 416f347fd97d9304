"""Retargeting frames onto a user's rig, with numpy alone (games install this without torch).

Glossary (one convention throughout, the frames' own):

    q            unit quaternion (w, x, y, z), scalar first; q * r applies r, then q
    local        a joint's rotation in its parent's frame (Frame.rotations)
    world        the product of locals from the top of the hierarchy down, W_j = W_p * q_j
    rest / bind  the rig's local rotations in its rest pose (identity unless the rig says);
                 R_j is the rest pose's world rotation, built the same way
    offset       a joint's rest translation in its parent's frame, as in records.Skeleton

The delta-world method: a source joint s that moved from its rest world rotation R_s to W_s
has turned by W_s * R_s^-1 in the world; its target joint t turns its own rest world rotation
by the same amount,

    W_t = W_s * R_s^-1 * R_t

and its local rotation follows from its parent's world rotation, q_t = W_p^-1 * W_t. Target
joints the map leaves out (a twist bone, a toe the source lacks) keep their rest local
rotation, so they follow their parent. When both rigs' rest poses have their bones pointing
the same way in the world (a T-pose onto a T-pose, whatever each joint's local frame), every
mapped bone points where the source bone points, frame by frame.

The root's world path is scaled by the ratio of leg lengths, target over source, each summed
along the rest offsets from a foot up to the root, so the feet of a longer-legged rig still
meet the ground where the source's did.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tedi_client.records import Rig

# The bundled model's (Bandai Namco) joint names onto common rigs. joint_Root, a carrier above
# Hips, maps to nothing. Where a rig has more spine joints than the model, Chest goes to the
# one the neck and shoulders hang from, and the joints in between keep their rest rotations.
_SIDES = (("_L", "Left", "left", "_l"), ("_R", "Right", "right", "_r"))

MIXAMO: dict[str, str] = {
    "Hips": "mixamorig:Hips",
    "Spine": "mixamorig:Spine",
    "Chest": "mixamorig:Spine2",
    "Neck": "mixamorig:Neck",
    "Head": "mixamorig:Head",
} | {
    f"{bone}{sfx}": f"mixamorig:{side}{their}"
    for sfx, side, _, _ in _SIDES
    for bone, their in (
        ("Shoulder", "Shoulder"),
        ("UpperArm", "Arm"),
        ("LowerArm", "ForeArm"),
        ("Hand", "Hand"),
        ("UpperLeg", "UpLeg"),
        ("LowerLeg", "Leg"),
        ("Foot", "Foot"),
        ("Toes", "ToeBase"),
    )
}

# VRM / Unity HumanBodyBones (camelCase, as VRM 1.0 names them); upperChest is optional there.
VRM: dict[str, str] = {
    "Hips": "hips",
    "Spine": "spine",
    "Chest": "chest",
    "Neck": "neck",
    "Head": "head",
} | {
    f"{bone}{sfx}": f"{side}{bone}"
    for sfx, _, side, _ in _SIDES
    for bone in ("Shoulder", "UpperArm", "LowerArm", "Hand", "UpperLeg", "LowerLeg", "Foot", "Toes")
}

# Unreal Engine 5's Manny / Quinn: spine_01 to spine_05, clavicles hang from spine_05.
UE5_MANNY: dict[str, str] = {
    "Hips": "pelvis",
    "Spine": "spine_01",
    "Chest": "spine_05",
    "Neck": "neck_01",
    "Head": "head",
} | {
    f"{bone}{sfx}": f"{their}{ue}"
    for sfx, _, _, ue in _SIDES
    for bone, their in (
        ("Shoulder", "clavicle"),
        ("UpperArm", "upperarm"),
        ("LowerArm", "lowerarm"),
        ("Hand", "hand"),
        ("UpperLeg", "thigh"),
        ("LowerLeg", "calf"),
        ("Foot", "foot"),
        ("Toes", "ball"),
    )
}

BUILTIN_MAPS: dict[str, dict[str, str]] = {"mixamo": MIXAMO, "vrm": VRM, "ue5": UE5_MANNY}


def quat_mul(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(..., 4) Hamilton product q * r (apply r, then q), broadcasting over leading axes."""
    w1, x1, y1, z1 = np.moveaxis(q, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(r, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def quat_inv(q: np.ndarray) -> np.ndarray:
    """(..., 4) q^-1, the conjugate over the squared norm (the conjugate for unit q)."""
    return q * np.array([1.0, -1.0, -1.0, -1.0]) / np.sum(q * q, axis=-1, keepdims=True)


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """(..., 4) q / |q|."""
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(..., 3) unit q applied to v: v + 2w (u x v) + 2 u x (u x v), u the vector part."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices to (..., 4) unit quaternions with w >= 0.

    Each of the four candidates 4w^2 = 1 + tr, 4x^2 = 1 + m00 - m11 - m22, ... is solved from
    its own squared component; the largest is the best conditioned (Shepperd's method).
    """
    m = np.asarray(m, dtype=np.float64)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    s21, s02, s10 = (
        m[..., 2, 1] - m[..., 1, 2],
        m[..., 0, 2] - m[..., 2, 0],
        m[..., 1, 0] - m[..., 0, 1],
    )
    a01, a02, a12 = (
        m[..., 0, 1] + m[..., 1, 0],
        m[..., 0, 2] + m[..., 2, 0],
        m[..., 1, 2] + m[..., 2, 1],
    )
    cand = np.stack(
        [
            np.stack([1 + m00 + m11 + m22, s21, s02, s10], axis=-1),
            np.stack([s21, 1 + m00 - m11 - m22, a01, a02], axis=-1),
            np.stack([s02, a01, 1 - m00 + m11 - m22, a12], axis=-1),
            np.stack([s10, a02, a12, 1 - m00 - m11 + m22], axis=-1),
        ],
        axis=-2,
    )  # (..., 4, 4): row i is 4 q_i q, the i-th candidate up to scale
    best = np.argmax(
        np.stack(
            [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22],
            axis=-1,
        ),
        axis=-1,
    )
    q = quat_normalize(np.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :])
    return np.where(q[..., :1] < 0, -q, q)


@dataclass(frozen=True, eq=False)
class TargetRig:
    """A user's rig: a records.Rig plus the local rotations of its rest (bind) pose."""

    names: tuple[str, ...]
    parents: tuple[int, ...]  # -1 for the top of the hierarchy
    offsets: np.ndarray  # (Jt, 3) rest translations in the parent's frame
    root: int  # the joint whose world position the output carries
    rest: np.ndarray | None = None  # (Jt, 4) bind local rotations (w, x, y, z); None: identity

    @classmethod
    def from_rig(cls, rig: Rig, rest: np.ndarray | None = None) -> TargetRig:
        return cls(tuple(rig.names), tuple(rig.parents), np.asarray(rig.offsets), rig.root, rest)

    def rest_rotations(self) -> np.ndarray:
        """(Jt, 4) the bind local rotations, identity where the rig gave none."""
        return _rest_or_identity(self.rest, len(self.names))


def read_name_map(
    path: str | os.PathLike[str], base: Mapping[str, str] | None = None
) -> dict[str, str]:
    """`base` overridden by a JSON object {source joint: target joint or null (drop it)}."""
    data = json.loads(Path(path).read_text(encoding="utf-8"))
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a name map is a JSON object, not {type(data).__name__}")
    names = dict(base or {})
    for src, dst in data.items():
        if dst is None:
            names.pop(src, None)
        else:
            names[str(src)] = str(dst)
    return names


class Retarget:
    """Frames posed on `source` (the model's skeleton) re-posed on `target`.

    names maps source joint names to target joint names; entries naming a joint either rig
    lacks raise ValueError. foot is the source joint the leg length is measured to (default:
    the first mapped source joint whose name has "foot" in it).
    """

    def __init__(
        self,
        source: Rig,
        target: TargetRig,
        names: Mapping[str, str],
        *,
        source_rest: np.ndarray | None = None,
        foot: str | None = None,
    ) -> None:
        missing = [s for s in names if s not in source.names]
        missing += [t for t in names.values() if t not in target.names]
        if missing:
            raise ValueError(f"the name map names joints the rigs lack: {missing}")
        self.source, self.target = source, target
        self._pairs = np.array(
            [(source.names.index(s), target.names.index(t)) for s, t in names.items()], dtype=int
        ).reshape(-1, 2)  # (M, 2): source joint, target joint
        if len(set(self._pairs[:, 1].tolist())) != len(self._pairs):
            raise ValueError("the name map sends two source joints to one target joint")
        self._source_rest = _rest_or_identity(source_rest, len(source.names))  # (J, 4)
        self._target_rest = target.rest_rotations()  # (Jt, 4)
        rest_world_s = _world(source.parents, self._source_rest)  # (J, 4) R_s
        rest_world_t = _world(target.parents, self._target_rest)  # (Jt, 4) R_t
        # W_t = W_s * (R_s^-1 * R_t): the bracket is fixed per pair
        self._bridge = quat_mul(
            quat_inv(rest_world_s[self._pairs[:, 0]]), rest_world_t[self._pairs[:, 1]]
        )  # (M, 4)
        self.scale = self._leg_scale(names, foot)

    def _leg_scale(self, names: Mapping[str, str], foot: str | None) -> float:
        if foot is None:
            feet = [s for s in names if "foot" in s.lower()]
            if not feet:
                raise ValueError("no mapped source joint has 'foot' in its name: pass foot=")
            foot = feet[0]
        if foot not in names:
            raise ValueError(f"the foot {foot!r} is not in the name map")
        src = _chain_length(self.source, self.source.names.index(foot))
        dst = _chain_length(self.target, self.target.names.index(names[foot]))
        return dst / src

    def apply(self, root: np.ndarray, rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) world root, (N, J, 4) local rotations -> (N, 3) target root, (N, Jt, 4).

        The target root is the source root's world path times `scale`, height included.
        """
        rotations = np.asarray(rotations, dtype=np.float64)
        if rotations.shape[-2:] != (len(self.source.names), 4):
            raise ValueError(
                f"rotations are {rotations.shape}, the source has J={len(self.source.names)}"
            )
        world_s = _world(self.source.parents, rotations)  # (N, J, 4)
        parents = self.target.parents
        mapped = np.full(len(parents), -1)
        mapped[self._pairs[:, 1]] = np.arange(len(self._pairs))
        world_t = np.empty((*rotations.shape[:-2], len(parents), 4))  # (N, Jt, 4)
        local_t = np.empty_like(world_t)
        for j in _topological(parents):
            p, m = parents[j], mapped[j]
            above = world_t[..., p, :] if p >= 0 else None
            if m >= 0:
                world_t[..., j, :] = quat_mul(world_s[..., self._pairs[m, 0], :], self._bridge[m])
                local_t[..., j, :] = (
                    world_t[..., j, :]
                    if above is None
                    else quat_mul(quat_inv(above), world_t[..., j, :])
                )
            else:
                local_t[..., j, :] = self._target_rest[j]
                world_t[..., j, :] = (
                    local_t[..., j, :] if above is None else quat_mul(above, local_t[..., j, :])
                )
        return self.scale * np.asarray(root, dtype=np.float64), local_t


def forward_kinematics(
    rig: Rig, root: np.ndarray, rotations: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) world root, (N, J, 4) locals -> (N, J, 4) world rotations, (N, J, 3) positions.

    The root joint sits at `root`; joints above it are carriers at their offsets.
    """
    world = _world(rig.parents, rotations)
    pos = np.zeros((*rotations.shape[:-1], 3))
    for j in _topological(rig.parents):
        p = rig.parents[j]
        if j == rig.root:
            pos[..., j, :] = root
        elif p < 0:
            pos[..., j, :] = rig.offsets[j]
        else:
            pos[..., j, :] = pos[..., p, :] + quat_rotate(
                world[..., p, :], np.asarray(rig.offsets[j])
            )
    return world, pos


def _rest_or_identity(rest: np.ndarray | None, count: int) -> np.ndarray:
    if rest is None:
        return np.tile([1.0, 0.0, 0.0, 0.0], (count, 1))
    rest = quat_normalize(np.asarray(rest, dtype=np.float64))
    if rest.shape != (count, 4):
        raise ValueError(f"rest rotations are {rest.shape}, the rig needs ({count}, 4)")
    return rest


def _topological(parents: Sequence[int]) -> list[int]:
    """Joint indices with every parent before its children."""
    children: list[list[int]] = [[] for _ in parents]
    order = [j for j, p in enumerate(parents) if p < 0]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    for j in order:  # grows while iterated: a breadth-first walk
        order.extend(children[j])
    if len(order) != len(parents):
        raise ValueError("the parents hold a cycle")
    return order


def _world(parents: Sequence[int], local: np.ndarray) -> np.ndarray:
    """(..., J, 4) locals to world rotations, W_j = W_p * q_j."""
    world = np.empty_like(local, dtype=np.float64)
    for j in _topological(parents):
        p = parents[j]
        world[..., j, :] = (
            local[..., j, :] if p < 0 else quat_mul(world[..., p, :], local[..., j, :])
        )
    return world


def _chain_length(rig: Rig, joint: int) -> float:
    """Sum of the rest offsets' lengths from `joint` up to (not including) the root."""
    total, j = 0.0, joint
    while j != rig.root:
        if j < 0:
            raise ValueError(f"{rig.names[joint]!r} does not hang below the root")
        total += float(np.linalg.norm(rig.offsets[j]))
        j = rig.parents[j]
    if total == 0.0:
        raise ValueError(f"{rig.names[joint]!r} is at the root: no leg to measure")
    return total
