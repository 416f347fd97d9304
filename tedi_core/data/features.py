"""The paper's per-frame motion features, as a named layout, with encoding and decoding.

One frame is `[root xz displacement (2), root height (1), J x 6D local rotation, 4 contacts]`
(TEDi Sec. 3.1). The displacement of frame n is root_xz[n] - root_xz[n-1] in world axes; frame
0 carries the displacement of frame 1 (the clip's first velocity) so every window cut from a
clip has a real first displacement. Decoding integrates the displacements from an `origin`: the
root's ground position one frame *before* the first frame.

Shapes: N frames, J joints, C = 3 + 6 J + 4 channels.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from tedi_core.data.motion import Motion
from tedi_core.data.rotations import matrix_to_6d, sixd_to_matrix
from tedi_core.data.skeleton import CONTACT_NAMES, Skeleton, forward_kinematics

NUM_CONTACTS = len(CONTACT_NAMES)


@dataclass(frozen=True)
class FeatureLayout:
    """Where each quantity lives in a feature vector; slices by name, never magic indices."""

    num_joints: int

    @property
    def root_xz(self) -> slice:
        return slice(0, 2)

    @property
    def root_height(self) -> slice:
        return slice(2, 3)

    @property
    def root(self) -> slice:
        """All root channels (xz displacement and height): what trajectory control overrides."""
        return slice(0, 3)

    @property
    def rotations(self) -> slice:
        return slice(3, 3 + 6 * self.num_joints)

    @property
    def contacts(self) -> slice:
        start = 3 + 6 * self.num_joints
        return slice(start, start + NUM_CONTACTS)

    @property
    def channels(self) -> int:
        return 3 + 6 * self.num_joints + NUM_CONTACTS

    def joint(self, j: int) -> slice:
        """The 6D rotation of joint j."""
        if not 0 <= j < self.num_joints:
            raise IndexError(f"joint {j} out of range for {self.num_joints} joints")
        return slice(3 + 6 * j, 9 + 6 * j)

    def channel_names(self, skeleton: Skeleton) -> list[str]:
        names = ["root_dx", "root_dz", "root_y"]
        names += [f"{n}.r6d{i}" for n in skeleton.names for i in range(6)]
        return names + [f"contact.{c}" for c in CONTACT_NAMES]

    @classmethod
    def for_skeleton(cls, skeleton: Skeleton) -> FeatureLayout:
        return cls(skeleton.num_joints)


def encode(motion: Motion, contacts: Tensor) -> Tensor:
    """(N, C) features of a motion; `contacts` (N, 4) are its foot-contact labels in [0, 1]."""
    n = motion.num_frames
    if contacts.shape != (n, NUM_CONTACTS):
        raise ValueError(f"contacts must be ({n}, {NUM_CONTACTS}), got {tuple(contacts.shape)}")
    root = motion.root_positions
    xz = root[:, [0, 2]]
    disp = torch.zeros_like(xz)
    disp[1:] = xz[1:] - xz[:-1]
    if n > 1:
        disp[0] = disp[1]
    rot6 = matrix_to_6d(motion.rotations).reshape(n, -1)  # (N, 6J)
    return torch.cat([disp, root[:, 1:2], rot6, contacts.to(root.dtype)], dim=-1)


def origin_of(motion: Motion, features: Tensor) -> Tensor:
    """(2,) the decoding origin that reproduces `motion`'s root path from its `features`."""
    layout = FeatureLayout(motion.skeleton.num_joints)
    return motion.root_positions[0, [0, 2]] - features[0, layout.root_xz]


def decode(
    features: Tensor, skeleton: Skeleton, origin: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """Local rotations (..., N, J, 3, 3) and root world positions (..., N, 3) from features.

    features: (..., N, C). origin: (..., 2) root ground position before the first frame
    (default the world origin). Differentiable, batched over leading dims.
    """
    layout = FeatureLayout(skeleton.num_joints)
    if features.shape[-1] != layout.channels:
        raise ValueError(
            f"expected {layout.channels} channels for {skeleton.num_joints} joints, "
            f"got {features.shape[-1]}"
        )
    xz = torch.cumsum(features[..., layout.root_xz], dim=-2)  # (..., N, 2)
    if origin is not None:
        xz = xz + origin.unsqueeze(-2)
    height = features[..., layout.root_height]
    root = torch.stack([xz[..., 0], height[..., 0], xz[..., 1]], dim=-1)  # (..., N, 3)
    rot6 = features[..., layout.rotations].unflatten(-1, (skeleton.num_joints, 6))
    return sixd_to_matrix(rot6), root


def mean_pose(mean: Tensor, skeleton: Skeleton) -> Tensor:
    """(J, 3, 3) a natural standing pose: each joint's mean local rotation over the data.

    `mean` is the normaliser's (C,) mean. The top joints (no parent) turn to identity: the data
    turns them every way (the heading), so their mean is no rotation. Retargeting takes each
    bone's twist from this pose (tedi_client.retarget.matching_rest).
    """
    rotations, _ = decode(mean[None], skeleton)
    pose = rotations[0].clone()
    for j, p in enumerate(skeleton.parents):
        if p < 0:
            pose[j] = torch.eye(3, dtype=pose.dtype)
    return pose


def decode_motion(
    features: Tensor, skeleton: Skeleton, fps: float, origin: Tensor | None = None
) -> Motion:
    """A Motion from (N, C) features."""
    rotations, root = decode(features, skeleton, origin)
    return Motion(skeleton, rotations, root, fps)


def joint_transforms(
    features: Tensor, skeleton: Skeleton, origin: Tensor | None = None, root_centred: bool = False
) -> tuple[Tensor, Tensor]:
    """(..., N, J, 3, 3) global joint rotations and (..., N, J, 3) positions from features
    (differentiable).

    With `root_centred`, the root's ground position is put at the origin on every frame (its
    height kept): the positions the FK loss compares.
    """
    rotations, root = decode(features, skeleton, origin)
    if root_centred:
        root = torch.cat(
            [torch.zeros_like(root[..., :1]), root[..., 1:2], torch.zeros_like(root[..., :1])], -1
        )
    return forward_kinematics(skeleton, rotations, root)


def joint_positions(
    features: Tensor, skeleton: Skeleton, origin: Tensor | None = None, root_centred: bool = False
) -> Tensor:
    """(..., N, J, 3) global joint positions from features (see `joint_transforms`)."""
    return joint_transforms(features, skeleton, origin, root_centred)[1]
