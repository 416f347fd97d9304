"""The motion data model: a skeleton, local joint rotations and the root's world path.

Shapes: N frames, J joints. Rotations are matrices acting on column vectors (see rotations.py).
World axes follow BVH: Y is up, the ground is the XZ plane.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from tedi_core.data.bvh import Bvh, BvhJoint
from tedi_core.data.rotations import (
    euler_to_matrix,
    matrix_to_euler,
    matrix_to_quat,
    quat_to_matrix,
)
from tedi_core.data.skeleton import Skeleton, forward_kinematics

POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
DEFAULT_ROTATION_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")


@dataclass(frozen=True, eq=False)
class Motion:
    skeleton: Skeleton
    rotations: Tensor  # (N, J, 3, 3) local rotations
    root_positions: Tensor  # (N, 3) world position of skeleton.root
    fps: float

    def __post_init__(self) -> None:
        n, j = self.rotations.shape[:2]
        if self.rotations.shape != (n, j, 3, 3) or j != self.skeleton.num_joints:
            raise ValueError(f"rotations must be (N, {self.skeleton.num_joints}, 3, 3)")
        if self.root_positions.shape != (n, 3):
            raise ValueError(
                f"root_positions must be ({n}, 3), got {tuple(self.root_positions.shape)}"
            )
        if not self.fps > 0:
            raise ValueError(f"fps must be positive, got {self.fps}")

    @property
    def num_frames(self) -> int:
        return int(self.rotations.shape[0])

    @classmethod
    def from_bvh(cls, bvh: Bvh, root: int | None = None) -> Motion:
        """Rotations and root path of a BVH clip, with `root` found from the data by default."""
        skeleton = Skeleton.from_bvh(bvh, root)
        n, j = bvh.num_frames, len(bvh.joints)
        rotations = torch.eye(3, dtype=torch.float64).repeat(n, j, 1, 1)
        for k in range(j):
            order = bvh.rotation_order(k)
            if order:
                angles = torch.from_numpy(np.radians(_rotation_values(bvh, k)))
                rotations[:, k] = euler_to_matrix(angles, order)
        # The root's world position: its own translation carried through the joints above it
        # with their per-frame channels (a carrier joint above the hips may slide along).
        world = _translation(bvh, skeleton, skeleton.root)
        j = skeleton.parents[skeleton.root]
        while j >= 0:
            world = _translation(bvh, skeleton, j) + (
                rotations[:, j] @ world.unsqueeze(-1)
            ).squeeze(-1)
            j = skeleton.parents[j]
        return cls(skeleton, rotations, world, snap_fps(bvh.fps))

    def global_positions(self) -> Tensor:
        """(N, J, 3) world joint positions."""
        return forward_kinematics(self.skeleton, self.rotations, self.root_positions)[1]

    def to_bvh(self, channels: Sequence[tuple[str, ...]] | None = None) -> Bvh:
        """A BVH clip of this motion with per-joint `channels` (default: 6 on the root, else 3)."""
        skel = self.skeleton
        layout = list(channels) if channels is not None else _default_channels(skel)
        if len(layout) != skel.num_joints:
            raise ValueError(f"channels must list {skel.num_joints} joints, got {len(layout)}")
        root_local = self._root_local_translation()
        columns: list[np.ndarray] = []
        joints: list[BvhJoint] = []
        for j, names in enumerate(layout):
            translation = (
                root_local
                if j == skel.root
                else np.broadcast_to(skel.offsets[j], (self.num_frames, 3))
            )
            columns.append(_joint_columns(names, translation, self.rotations[:, j]))
            offset = tuple(float(v) for v in skel.offsets[j])
            joints.append(
                BvhJoint(
                    skel.names[j],
                    skel.parents[j],
                    (offset[0], offset[1], offset[2]),
                    tuple(names),
                    skel.end_sites[j],
                )
            )
        motion = np.concatenate(columns, axis=1) if columns else np.zeros((self.num_frames, 0))
        return Bvh(tuple(joints), 1.0 / self.fps, motion)

    def _root_local_translation(self) -> np.ndarray:
        """(N, 3) the root's translation in its parent's frame (its BVH position channels)."""
        skel = self.skeleton
        parent = skel.parents[skel.root]
        world = self.root_positions.double()
        if parent < 0:
            return world.numpy()
        glob_rot, glob_pos = forward_kinematics(skel, self.rotations.double(), world)
        local = glob_rot[:, parent].transpose(-1, -2) @ (world - glob_pos[:, parent]).unsqueeze(-1)
        return local.squeeze(-1).numpy()

    def resample(self, fps: float) -> Motion:
        """The same motion at another frame rate: root path lerped, rotations slerped."""
        if math.isclose(fps, self.fps, rel_tol=1e-6):
            return self
        n = self.num_frames
        m = math.floor((n - 1) * fps / self.fps + 1e-6) + 1
        u = torch.arange(m, dtype=torch.float64) * (self.fps / fps)  # position in source frames
        i0 = u.floor().long().clamp(max=n - 1)
        i1 = (i0 + 1).clamp(max=n - 1)
        w = (u - i0).unsqueeze(-1)  # (M, 1)
        root = self.root_positions[i0] * (1 - w) + self.root_positions[i1] * w
        q = matrix_to_quat(self.rotations)  # (N, J, 4)
        rot = quat_to_matrix(_slerp(q[i0], q[i1], w.unsqueeze(-1)))
        return Motion(self.skeleton, rot, root, fps)

    def slice(self, start: int, stop: int) -> Motion:
        return Motion(
            self.skeleton, self.rotations[start:stop], self.root_positions[start:stop], self.fps
        )


def root_relative_speed(motion: Motion) -> Tensor:
    """(N-1,) mean speed of the body joints relative to the root, sizes per second.

    Zero for a character that only glides or stands still: the paper's collapse shows here.
    """
    skel = motion.skeleton
    pos = motion.global_positions()[:, skel.body_joints()]  # (N, J', 3)
    rel = pos - motion.root_positions[:, None, :]
    return (rel[1:] - rel[:-1]).norm(dim=-1).mean(dim=-1) * motion.fps / skel.size()


def snap_fps(fps: float) -> float:
    """The frame rate a printed frame time stands for: 1/0.008333 is 120 fps, not 120.0048."""
    nearest = round(fps)
    return float(nearest) if nearest > 0 and abs(fps - nearest) < 1e-3 * fps else fps


def _translation(bvh: Bvh, skeleton: Skeleton, j: int) -> Tensor:
    """(N, 3) joint j's translation in its parent's frame on every frame."""
    cols = bvh.position_columns(j)
    if cols is None:
        return torch.from_numpy(skeleton.offsets[j]).expand(bvh.num_frames, 3)
    return torch.from_numpy(bvh.motion[:, cols].astype(np.float64))


def _rotation_values(bvh: Bvh, j: int) -> np.ndarray:
    """(N, 3) the rotation channels of joint j in degrees, in the joint's Euler order."""
    channels = bvh.joints[j].channels
    cols = [i for i, c in enumerate(channels) if c.lower().endswith("rotation")]
    return bvh.joint_channels(j)[:, cols].astype(np.float64)


def _default_channels(skel: Skeleton) -> list[tuple[str, ...]]:
    return [
        POSITION_CHANNELS + DEFAULT_ROTATION_CHANNELS
        if j == skel.root or skel.parents[j] < 0
        else DEFAULT_ROTATION_CHANNELS
        for j in range(skel.num_joints)
    ]


def _joint_columns(names: Sequence[str], translation: np.ndarray, rotation: Tensor) -> np.ndarray:
    """(N, len(names)) the BVH channel values of one joint (degrees for rotations)."""
    rot_names = [c for c in names if c.lower().endswith("rotation")]
    order = "".join(c[0].upper() for c in rot_names)
    angles = (
        np.degrees(matrix_to_euler(rotation.double(), order).numpy()) if len(order) == 3 else None
    )
    if rot_names and angles is None:
        raise ValueError(f"a joint needs all three rotation channels, got {list(names)}")
    out = np.empty((rotation.shape[0], len(names)))
    rot_i = 0
    for i, name in enumerate(names):
        if name in POSITION_CHANNELS:
            out[:, i] = translation[:, POSITION_CHANNELS.index(name)]
        else:
            assert angles is not None
            out[:, i] = angles[:, rot_i]
            rot_i += 1
    return out


def _slerp(q0: Tensor, q1: Tensor, w: Tensor) -> Tensor:
    """Spherical interpolation of unit quaternions (..., 4) by weights w (..., 1)."""
    dot = (q0 * q1).sum(-1, keepdim=True)
    q1 = torch.where(dot < 0, -q1, q1)  # the short way round
    dot = dot.abs().clamp(max=1.0)
    theta = torch.acos(dot)
    sin = torch.sin(theta)
    small = sin < 1e-6
    a = torch.where(small, 1 - w, torch.sin((1 - w) * theta) / torch.where(small, 1.0, sin))
    b = torch.where(small, w, torch.sin(w * theta) / torch.where(small, 1.0, sin))
    q = a * q0 + b * q1
    return q / q.norm(dim=-1, keepdim=True)
