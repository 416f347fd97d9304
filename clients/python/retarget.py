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

import functools
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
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


def _hamilton() -> np.ndarray:
    """(16, 4) H with q * r = (q_i r_j) H over the 16 products i, j (w, x, y, z order)."""
    h = np.zeros((4, 4, 4))
    for i, j, k, sign in [
        (0, 0, 0, 1), (1, 1, 0, -1), (2, 2, 0, -1), (3, 3, 0, -1),
        (0, 1, 1, 1), (1, 0, 1, 1), (2, 3, 1, 1), (3, 2, 1, -1),
        (0, 2, 2, 1), (1, 3, 2, -1), (2, 0, 2, 1), (3, 1, 2, 1),
        (0, 3, 3, 1), (1, 2, 3, 1), (2, 1, 3, -1), (3, 0, 3, 1),
    ]:  # fmt: skip
        h[i, j, k] = sign
    return h.reshape(16, 4)


_HAMILTON = _hamilton()


def quat_mul(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(..., 4) Hamilton product q * r (apply r, then q), broadcasting over leading axes.

    One outer product and one matrix product (the products' signs in _HAMILTON), a few
    numpy calls whatever the batch: retargeting calls this per level of a skeleton per frame.
    """
    outer = np.asarray(q, dtype=np.float64)[..., :, None] * np.asarray(r)[..., None, :]
    return outer.reshape(*outer.shape[:-2], 16) @ _HAMILTON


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
    units: str | None = None  # of offsets ("cm", "m", ...); None: the file did not say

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
        self._mapped = np.full(len(target.parents), -1)  # (Jt,) pair index of each target joint
        self._mapped[self._pairs[:, 1]] = np.arange(len(self._pairs))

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

    @property
    def names(self) -> dict[str, str]:
        """The name map in use: source joint -> target joint."""
        return {self.source.names[s]: self.target.names[t] for s, t in self._pairs.tolist()}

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
        parents = np.asarray(self.target.parents)
        world_t = np.empty((*rotations.shape[:-2], len(parents), 4))  # (N, Jt, 4)
        for level in depth_levels(self.target.parents):  # a level's parents are all placed
            m = self._mapped[level]
            on, off = level[m >= 0], level[m < 0]
            world_t[..., on, :] = quat_mul(
                world_s[..., self._pairs[m[m >= 0], 0], :], self._bridge[m[m >= 0]]
            )
            top, hang = off[parents[off] < 0], off[parents[off] >= 0]
            world_t[..., top, :] = self._target_rest[top]
            world_t[..., hang, :] = quat_mul(
                world_t[..., parents[hang], :], self._target_rest[hang]
            )
        local_t = world_t.copy()
        below = np.flatnonzero(parents >= 0)
        local_t[..., below, :] = quat_mul(
            quat_inv(world_t[..., parents[below], :]), world_t[..., below, :]
        )
        unmapped = np.flatnonzero(self._mapped < 0)
        local_t[..., unmapped, :] = self._target_rest[unmapped]  # exactly their bind
        return self.scale * np.asarray(root, dtype=np.float64), local_t


def forward_kinematics(
    rig: Rig, root: np.ndarray, rotations: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) world root, (N, J, 4) locals -> (N, J, 4) world rotations, (N, J, 3) positions.

    The root joint sits at `root`; joints above it are carriers at their offsets.
    """
    world = _world(rig.parents, rotations)
    pos = np.zeros((*rotations.shape[:-1], 3))
    for j in topological_order(rig.parents):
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


def topological_order(parents: Sequence[int]) -> list[int]:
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
    """(..., J, 4) locals to world rotations, W_j = W_p * q_j, one depth level at a time."""
    local = np.asarray(local, dtype=np.float64)
    world = np.empty_like(local)
    index = np.asarray(parents)
    for level in depth_levels(parents):
        top, hang = level[index[level] < 0], level[index[level] >= 0]
        world[..., top, :] = local[..., top, :]
        world[..., hang, :] = quat_mul(world[..., index[hang], :], local[..., hang, :])
    return world


@functools.lru_cache(maxsize=64)
def _levels(parents: tuple[int, ...]) -> tuple[np.ndarray, ...]:
    depth = {j: 0 for j in topological_order(parents)}
    for j in topological_order(parents):
        if parents[j] >= 0:
            depth[j] = depth[parents[j]] + 1
    most = max(depth.values(), default=-1)
    return tuple(np.array([j for j in depth if depth[j] == d], dtype=int) for d in range(most + 1))


def depth_levels(parents: Sequence[int]) -> tuple[np.ndarray, ...]:
    """The joints by depth: the tops first, then their children, and so on (each level's
    parents lie in the levels before it)."""
    return _levels(tuple(int(p) for p in parents))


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


def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 4) the smallest rotation taking direction a to direction b ((..., 3), any length).

    Opposite directions turn by half a turn about an axis perpendicular to a.
    """
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    w = 1.0 + np.sum(a * b, axis=-1, keepdims=True)
    axis = np.cross(a, b)
    flat = w[..., 0] < 1e-9  # a = -b: any axis perpendicular to a
    if np.any(flat):
        side = np.where(np.abs(a[..., :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
        axis = np.where(flat[..., None], np.cross(a, side), axis)
        w = np.where(flat[..., None], 0.0, w)
    return quat_normalize(np.concatenate([w, axis], axis=-1))


def best_rotation(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(4,) the rotation that best takes the (M, 3) directions src onto dst (Kabsch).

    One direction: the smallest rotation between them. Two or more that are not all parallel
    fix the rotation completely; each counts the same, whatever its length.
    """
    src = src / np.linalg.norm(src, axis=-1, keepdims=True)
    dst = dst / np.linalg.norm(dst, axis=-1, keepdims=True)
    if len(src) == 1:
        return between(src[0], dst[0])
    u, _, vt = np.linalg.svd(src.T @ dst)  # H = sum src dst^T = U S V^T; R = V diag U^T
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    return matrix_to_quat(vt.T @ np.diag([1.0, 1.0, d]) @ u.T)


def matching_rest(
    source: Rig, reference: np.ndarray, target: TargetRig, names: Mapping[str, str]
) -> np.ndarray:
    """(J, 4) source rest locals that pose the source as the target's rest pose stands.

    The delta-world method needs both rest poses alike (a T-pose onto a T-pose, an A-pose onto
    an A-pose). `reference` (J, 4) is a natural pose of the source, such as the data's mean
    pose (GET /skeleton "pose"): it gives each bone its twist about its own length, which bone
    directions alone cannot. It is turned as a whole to face the way the target's rest faces
    (the best rotation over every mapped bone), then each mapped joint turns by the best
    rotation taking its mapped bones (to its mapped children) onto the target's rest bones.
    Joints with no mapped child turn as their nearest turned ancestor.
    """
    reference = _rest_or_identity(reference, len(source.names))
    world_ref, _ = forward_kinematics(source, np.zeros(3), reference)
    _, pos_t = forward_kinematics(target, np.zeros(3), target.rest_rotations())
    t_index = {s: target.names.index(t) for s, t in names.items() if t in target.names}
    bones: dict[int, tuple[list[np.ndarray], list[np.ndarray]]] = {}
    for c, p in enumerate(source.parents):
        name_c, name_p = source.names[c], source.names[p] if p >= 0 else None
        if p < 0 or name_c not in t_index or name_p not in t_index:
            continue
        vs = quat_rotate(world_ref[p], np.asarray(source.offsets[c], dtype=np.float64))
        vt = pos_t[t_index[name_c]] - pos_t[t_index[name_p]]
        if np.linalg.norm(vs) < 1e-9 or np.linalg.norm(vt) < 1e-9:
            continue
        bones.setdefault(p, ([], []))[0].append(vs)
        bones[p][1].append(vt)
    if not bones:
        raise ValueError("the name map pairs no bone of the two rigs: nothing to align")
    facing = best_rotation(
        np.array([v for vs, _ in bones.values() for v in vs]),
        np.array([v for _, vts in bones.values() for v in vts]),
    )
    turn = np.empty((len(source.parents), 4))
    for j in topological_order(source.parents):
        p = source.parents[j]
        if j in bones:
            vs = quat_rotate(facing, np.array(bones[j][0]))
            turn[j] = quat_mul(best_rotation(vs, np.array(bones[j][1])), facing)
        else:
            turn[j] = facing if p < 0 else turn[p]
    world = quat_mul(turn, world_ref)
    local = np.empty_like(world)
    for j, p in enumerate(source.parents):
        local[j] = world[j] if p < 0 else quat_mul(quat_inv(world[p]), world[j])
    return local


# How the bundled model's bones lie in a T-pose, facing +z with the left side at +x: the bone
# from a joint's parent to the joint. Bones not named keep the reference pose's direction.
_UP = ("Spine", "Chest", "Neck", "Head")
_LATERAL = ("UpperArm", "LowerArm", "Hand")
_DOWN = ("LowerLeg", "Foot")


def _t_pose_direction(name: str) -> np.ndarray | None:
    bone, _, side = name.rpartition("_")
    if name in _UP:
        return np.array([0.0, 1.0, 0.0])
    if bone in _LATERAL and side in ("L", "R"):
        return np.array([1.0 if side == "L" else -1.0, 0.0, 0.0])
    if bone in _DOWN and side in ("L", "R"):
        return np.array([0.0, -1.0, 0.0])
    return None


def builtin_target(
    name: str, skeleton: Rig, reference: np.ndarray | None = None
) -> tuple[TargetRig, dict[str, str]]:
    """A built-in rig ("mixamo", "vrm", "ue5") and its name map from the bundled skeleton.

    The rig is the map's joints in a T-pose with identity binds (every joint's frame the
    world's, as VRM's normalized bones are), facing +z, the skeleton's bone lengths and units:
    spine, neck and head straight up, arms straight out to the sides, legs straight down, the
    rest (hips to thighs, chest to shoulders, feet to toes) as in `reference` turned to face
    +z, each branching joint's bones turned as one; the hips stand at the feet's height above
    the ground. A rig with other binds is loaded from its file (tedi_client.rigs.load_rig).
    """
    if name not in BUILTIN_MAPS:
        raise ValueError(f"unknown rig {name!r}: the built-in rigs are {sorted(BUILTIN_MAPS)}")
    names = {s: t for s, t in BUILTIN_MAPS[name].items() if s in skeleton.names}
    missing = sorted(set(BUILTIN_MAPS[name]) - set(names))
    if missing:
        raise ValueError(
            f"the {name} rig is built on the bundled model's skeleton; this one lacks {missing}"
        )
    reference = _rest_or_identity(reference, len(skeleton.names))
    world, pos = forward_kinematics(skeleton, np.zeros(3), reference)
    left, right = (skeleton.names.index(f"UpperLeg_{s}") for s in "LR")
    across = pos[left] - pos[right]
    face = between(np.array([across[0], 0.0, across[2]]), np.array([1.0, 0.0, 0.0]))
    offsets = np.asarray(skeleton.offsets, dtype=np.float64)
    # A branching joint's bones (the hips' to spine and thighs, the chest's to neck and
    # shoulders) turn together, so that the one with a T-pose direction takes it: the group
    # keeps the reference's shape, which matching_rest then matches exactly.
    group = np.tile(face, (len(skeleton.names), 1))
    for j, p in enumerate(skeleton.parents):
        direction = _t_pose_direction(skeleton.names[j])
        if p >= 0 and direction is not None and skeleton.parents.count(p) > 1:
            bone = quat_rotate(face, quat_rotate(world[p], offsets[j]))
            group[p] = quat_mul(between(bone, direction), face)
    placed = np.zeros((len(skeleton.names), 3))
    for j in topological_order(skeleton.parents):
        p = skeleton.parents[j]
        if p < 0 or j == skeleton.root:
            continue
        direction = _t_pose_direction(skeleton.names[j])
        bone = (
            quat_rotate(group[p], quat_rotate(world[p], offsets[j]))
            if direction is None or skeleton.parents.count(p) > 1
            else np.linalg.norm(offsets[j]) * direction
        )
        placed[j] = placed[p] + bone
    order = [j for j in topological_order(skeleton.parents) if skeleton.names[j] in names]
    t_names, t_parents, t_offsets = [], [], []
    for j in order:
        p = skeleton.parents[j]
        while p >= 0 and skeleton.names[p] not in names:
            p = skeleton.parents[p]
        t_names.append(names[skeleton.names[j]])
        t_parents.append(-1 if p < 0 else t_names.index(names[skeleton.names[p]]))
        t_offsets.append(placed[j] - placed[p] if p >= 0 else [0.0, -placed[:, 1].min(), 0.0])
    root = t_names.index(names[skeleton.names[skeleton.root]])
    units = getattr(skeleton, "units", None)
    rig = TargetRig(tuple(t_names), tuple(t_parents), np.array(t_offsets, float), root, None, units)
    return rig, names


def retarget_for(
    skeleton: Rig,
    rig: str | TargetRig,
    names: Mapping[str, str] | None = None,
    reference: np.ndarray | None = None,
) -> Retarget:
    """A Retarget from the model's skeleton onto a built-in rig's name or a loaded rig.

    names: the source-to-target joint map (a built-in rig's own by default; for a loaded rig,
    the built-in map whose target names it has most of, else the joints both rigs name alike).
    reference: the source's natural pose (GET /skeleton "pose"; the skeleton's own `pose` where
    it has one), from which the source's rest is made to match the target's (matching_rest).
    """
    if reference is None:
        reference = getattr(skeleton, "pose", None)
    if isinstance(rig, str):
        target, builtin = builtin_target(rig, skeleton, reference)
        names = builtin if names is None else names
    else:
        target = rig
        names = guess_name_map(skeleton, target) if names is None else names
        top = names.get(skeleton.names[skeleton.root])
        if top in target.names:  # the target's root is where the source's root goes
            target = replace(target, root=target.names.index(top))
    rest = matching_rest(skeleton, _rest_or_identity(reference, len(skeleton.names)), target, names)
    return Retarget(skeleton, target, names, source_rest=rest)


def guess_name_map(source: Rig, target: TargetRig) -> dict[str, str]:
    """The built-in map that names most of the target's joints (ties: the first), restricted to
    joints both rigs have; where none names two, the joints both rigs name alike."""
    best: dict[str, str] = {}
    for mapping in BUILTIN_MAPS.values():
        found = {s: t for s, t in mapping.items() if s in source.names and t in target.names}
        if len(found) > len(best):
            best = found
    if len(best) >= 2:
        return best
    same = {n: n for n in source.names if n in target.names}
    if not same:
        raise ValueError(
            "no built-in map fits the rig and no joint has the same name in both: pass a name map"
        )
    return same
