"""Exact data augmentation on feature tensors: left/right mirroring and turning about Y.

Both act on features directly (no decode/re-encode) and are exact: mirrored features decode to
the mirrored motion, turned features to the turned motion, when decoded from the mirrored or
turned origin. Mirroring follows skeleton.py's glossary: a joint's global rotation G_j becomes
M G_sigma(j) L_j, so its local rotation becomes L_parent R_sigma(j) L_j (M for a top joint).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from tedi_core.data.features import FeatureLayout
from tedi_core.data.rotations import matrix_to_6d, rotation_about_y, sixd_to_matrix
from tedi_core.data.skeleton import WORLD_MIRROR, Skeleton

# (left heel, left toe, right heel, right toe) -> the same order after swapping sides
_CONTACT_SWAP = [2, 3, 0, 1]


@dataclass(frozen=True, eq=False)
class Mirror:
    sigma: Tensor  # (J,) long: the joint each joint becomes
    left: Tensor  # (J, 3, 3) the reflection applied on the left of R_sigma(j)
    right: Tensor  # (J, 3, 3) the reflection applied on the right (L_j)

    @classmethod
    def for_skeleton(cls, skeleton: Skeleton, rotations: Tensor | None = None) -> Mirror:
        """`rotations` (N, J, 3, 3), sample local rotations, settle ambiguous joint frames."""
        sigma = skeleton.mirror_map()
        if sorted(sigma) != list(range(skeleton.num_joints)):
            raise ValueError("the mirror map is not a permutation")
        refl = skeleton.mirror_reflections(rotations)
        left = np.stack([WORLD_MIRROR if p < 0 else refl[p] for p in skeleton.parents])
        return cls(torch.tensor(sigma), torch.from_numpy(left), torch.from_numpy(refl))

    def __call__(self, features: Tensor) -> Tensor:
        """(..., N, C) -> (..., N, C) the mirrored motion's features."""
        j = self.sigma.numel()
        layout = FeatureLayout(j)
        out = features.clone()
        out[..., 0] = -features[..., 0]  # root dx: M flips world x
        rot = sixd_to_matrix(features[..., layout.rotations].unflatten(-1, (j, 6)))
        left, right = self.left.to(rot), self.right.to(rot)
        mirrored = left @ rot[..., self.sigma, :, :] @ right  # (..., N, J, 3, 3)
        out[..., layout.rotations] = matrix_to_6d(mirrored).flatten(-2)
        out[..., layout.contacts] = features[..., layout.contacts][..., _CONTACT_SWAP]
        return out

    def origin(self, origin: Tensor) -> Tensor:
        """(..., 2) the mirrored decoding origin."""
        return origin * torch.tensor([-1.0, 1.0], dtype=origin.dtype, device=origin.device)


def augment_batch(
    features: Tensor,
    mirror: Mirror | None,
    top_joints: list[int],
    turn_angles: bool,
    generator: torch.Generator | None = None,
    flip: Tensor | None = None,
) -> Tensor:
    """(B, K, C) -> (B, K, C): each sample mirrored with probability 1/2 and turned at random.

    `flip` (B,) bool, optional: which samples to mirror, instead of drawing them (so that a
    caller can mirror their labels too)."""
    out = features
    b = features.shape[0]
    if mirror is not None:
        if flip is None:
            flip = torch.rand(b, generator=generator) < 0.5
        out = torch.where(flip.to(features.device)[:, None, None], mirror(features), features)
    if turn_angles:
        angles = torch.rand(b, generator=generator, dtype=torch.float64) * 2 * torch.pi
        out = turn(out, angles.to(features.device), top_joints)
    return out


def turn(features: Tensor, angle: Tensor, top_joints: list[int]) -> Tensor:
    """(..., N, C) features of the motion turned by `angle` (...,) radians about the vertical axis.

    `top_joints` are the joints without a parent: their local rotation is their world rotation.
    """
    j = (features.shape[-1] - 7) // 6
    layout = FeatureLayout(j)
    ry = rotation_about_y(angle.to(features)).unsqueeze(-3)  # (..., 1, 3, 3)
    out = features.clone()
    dx, dz = features[..., 0], features[..., 1]
    out[..., 0] = ry[..., 0, 0] * dx + ry[..., 0, 2] * dz
    out[..., 1] = ry[..., 2, 0] * dx + ry[..., 2, 2] * dz
    for k in top_joints:
        rot = sixd_to_matrix(features[..., layout.joint(k)])
        out[..., layout.joint(k)] = matrix_to_6d(ry @ rot)
    return out


def turn_origin(origin: Tensor, angle: Tensor) -> Tensor:
    """(..., 2) the decoding origin turned by `angle` (...,)."""
    ry = rotation_about_y(angle.to(origin))
    x, z = origin[..., 0], origin[..., 1]
    return torch.stack(
        [ry[..., 0, 0] * x + ry[..., 0, 2] * z, ry[..., 2, 0] * x + ry[..., 2, 2] * z], -1
    )
