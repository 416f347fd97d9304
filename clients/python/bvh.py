"""Frames to a BVH file, with numpy alone (games install this package without torch).

The file holds the server's skeleton (GET /skeleton) with its joints in depth-first order,
the order BVH nests them (the skeleton's own order whenever it came from a BVH file). Channels:

    the top joint (parent -1)   Xposition Yposition Zposition Zrotation Xrotation Yrotation
    the root joint              Xposition Yposition Zposition Zrotation Xrotation Yrotation
    every other joint           Zrotation Xrotation Yrotation

Rotations are Euler angles in degrees with R = Rz(a) @ Rx(b) @ Ry(c) acting on column vectors,
the order of the bundled data. The top joint's position is its static offset: it is a carrier
(docs/protocol.md, "Posing a rig"), unless it is the root itself. The root's position channels
hold its translation in its parent's frame,

    t = G_p^T (root - P_p)

with G_p, P_p the parent's global rotation and position from forward kinematics of the
carriers above it, so that a reader's forward kinematics puts the root joint at the frame's
world `root` whatever the carriers' rotations.

Leaves get an End Site continuing their bone by half its length: the skeleton does not say
where a leaf bone ends, and readers such as Blender draw a leaf bone up to its End Site.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tedi_client.frames import Frame
from tedi_client.records import Rig, Skeleton

POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
ROTATION_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")
_LOCKED = 16 * np.finfo(np.float64).eps


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (w, x, y, z), normalised here, to (..., 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    m = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(row, axis=-1) for row in m], axis=-2)


def matrix_to_euler_zxy(m: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations to (..., 3) angles (a, b, c) in radians, R = Rz(a) Rx(b) Ry(c).

    R[2, 1] = sin b and hypot(R[0, 1], R[1, 1]) = cos b, so b lies in [-pi/2, pi/2]; a comes
    from R[0, 1] = -sin a cos b and R[1, 1] = cos a cos b. At gimbal lock (cos b ~ 0) only
    a + c or a - c is defined: it all goes into a. Row 0 of Rz(a)^T R is (cos c, 0, sin c),
    which gives c after undoing a, so the angles recompose to R near the lock too.
    """
    cos_b = np.hypot(m[..., 0, 1], m[..., 1, 1])
    b = np.arctan2(m[..., 2, 1], cos_b)
    a = np.where(
        cos_b < _LOCKED,
        np.arctan2(m[..., 1, 0], m[..., 0, 0]),
        np.arctan2(-m[..., 0, 1], m[..., 1, 1]),
    )
    row0 = np.cos(a)[..., None] * m[..., 0, :] + np.sin(a)[..., None] * m[..., 1, :]
    c = np.arctan2(row0[..., 2], row0[..., 0])
    return np.stack([a, b, c], axis=-1)


def root_translation(skeleton: Rig, rotations: np.ndarray, root: np.ndarray) -> np.ndarray:
    """(N, 3) the root joint's translation in its parent's frame (see the module doc).

    rotations (N, J, 3, 3) local rotations; root (N, 3) the root joint's world position.
    """
    chain = []
    j = skeleton.parents[skeleton.root]
    while j >= 0:
        chain.append(j)
        j = skeleton.parents[j]
    if not chain:
        return root
    glob_rot = np.broadcast_to(np.eye(3), (len(root), 3, 3))  # (N, 3, 3)
    glob_pos = np.zeros_like(root)  # (N, 3)
    for j in reversed(chain):  # from the top down
        glob_pos = glob_pos + glob_rot @ skeleton.offsets[j]
        glob_rot = glob_rot @ rotations[:, j]
    return np.einsum("nki,nk->ni", glob_rot, root - glob_pos)  # G_p^T (root - P_p)


def depth_first(parents: Sequence[int]) -> list[int]:
    """The joints in BVH file order: depth first from the single top joint, children in order."""
    children: list[list[int]] = [[] for _ in parents]
    tops: list[int] = []
    for j, p in enumerate(parents):
        (children[p] if p >= 0 else tops).append(j)
    if len(tops) != 1:
        raise ValueError(f"a BVH file holds one hierarchy; this skeleton has {len(tops)} tops")
    order, stack = [], [tops[0]]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(children[j]))
    return order


def format_bvh(skeleton: Skeleton, frames: Sequence[Frame], precision: int = 6) -> str:
    """BVH text of `frames` (one line each, in the order given) posed on `skeleton`."""
    if not frames:
        raise ValueError("no frames to write")
    quats = np.stack([f.rotations for f in frames]).astype(np.float64)  # (N, J, 4)
    if quats.shape[1:] != (skeleton.num_joints, 4):
        raise ValueError(
            f"frames have {quats.shape[1]} joints, the skeleton has {skeleton.num_joints}"
        )
    root = np.stack([f.root for f in frames]).astype(np.float64)  # (N, 3)
    rotations = quat_to_matrix(quats)  # (N, J, 3, 3)
    angles = np.degrees(matrix_to_euler_zxy(rotations))  # (N, J, 3): Z, X, Y
    order = depth_first(skeleton.parents)
    n = len(frames)
    columns = []
    for j in order:
        if j == skeleton.root:
            columns.append(root_translation(skeleton, rotations, root))
        elif j == order[0]:
            columns.append(np.broadcast_to(skeleton.offsets[j], (n, 3)))
        columns.append(angles[:, j])
    motion = np.concatenate(columns, axis=1)  # (N, C)
    lines = _hierarchy(skeleton, order)
    lines += ["MOTION", f"Frames: {n}", f"Frame Time: {1.0 / skeleton.fps:.10g}"]
    row = " ".join([f"%.{precision}f"] * motion.shape[1]) + "\n"
    return "\n".join(lines) + "\n" + (row * n) % tuple(motion.ravel().tolist())


def write_bvh(
    path: str | os.PathLike[str], skeleton: Skeleton, frames: Sequence[Frame], precision: int = 6
) -> None:
    """Write `frames` as a BVH file (UTF-8, LF line endings)."""
    Path(path).write_text(format_bvh(skeleton, frames, precision), encoding="utf-8", newline="\n")


def _hierarchy(skeleton: Skeleton, order: list[int]) -> list[str]:
    """The HIERARCHY section, joints in `order` (depth first)."""
    has_child = {p for p in skeleton.parents if p >= 0}
    lines = ["HIERARCHY"]
    open_joints: list[int] = []

    def close(j: int) -> None:
        indent = "\t" * len(open_joints)
        if j not in has_child:
            end = _vector(0.5 * skeleton.offsets[j])
            lines.extend([f"{indent}\tEnd Site", f"{indent}\t{{", f"{indent}\t\tOFFSET {end}"])
            lines.append(f"{indent}\t}}")
        lines.append(f"{indent}}}")

    for j in order:
        name, parent = skeleton.names[j], skeleton.parents[j]
        if not name or " ".join(name.split()) != name or set("{}") & set(name):
            raise ValueError(f"joint name {name!r} cannot be written to a BVH file")
        while open_joints and open_joints[-1] != parent:
            close(open_joints.pop())
        indent = "\t" * len(open_joints)
        six = j == skeleton.root or parent < 0
        channels = (POSITION_CHANNELS if six else ()) + ROTATION_CHANNELS
        lines += [
            f"{indent}{'ROOT' if parent < 0 else 'JOINT'} {name}",
            f"{indent}{{",
            f"{indent}\tOFFSET {_vector(skeleton.offsets[j])}",
            f"{indent}\tCHANNELS {len(channels)} {' '.join(channels)}",
        ]
        open_joints.append(j)
    while open_joints:
        close(open_joints.pop())
    return lines


def _vector(v: np.ndarray) -> str:
    """Shortest round-trip text of three numbers, so offsets re-read exactly."""
    return " ".join(repr(float(x)) for x in v)
