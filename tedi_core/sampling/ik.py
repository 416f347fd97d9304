"""Leg chains and an analytic two-bone IK, for re-posing a leg so its ankle reaches a goal.

Glossary
    H, K, A   world positions (..., 3) of the hip (upper leg), knee (lower leg), ankle (foot)
    l1, l2    bone lengths |K - H| and |A - K|; d = |goal - H| clamped into the leg's reach
    D_h, D_k  world-frame rotations (..., 3, 3) applied to the upper and lower leg
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from tedi_core.data.rotations import axis_angle_to_matrix
from tedi_core.data.skeleton import Skeleton, SkeletonError


@dataclass(frozen=True)
class LegChain:
    hip: int  # the upper leg joint: its rotation swings the thigh
    knee: int  # the lower leg joint
    ankle: int  # the foot joint (the heel contact point)
    toe: int  # the toe joint, a child of the ankle (the toe contact point)


def leg_chains(skeleton: Skeleton) -> tuple[LegChain, LegChain]:
    """(left, right) hip-knee-ankle-toe chains from the contact joints; SkeletonError if none."""
    heel_l, toe_l, heel_r, toe_r = skeleton.foot_joints()
    body = set(skeleton.body_joints()) - {skeleton.root}
    legs = []
    for ankle, toe in ((heel_l, toe_l), (heel_r, toe_r)):
        knee = skeleton.parents[ankle]
        hip = skeleton.parents[knee] if knee >= 0 else -1
        if skeleton.parents[toe] != ankle or not {hip, knee} <= body:
            raise SkeletonError(
                f"no hip-knee-ankle-toe chain below the root ends at {skeleton.names[toe]!r}"
            )
        legs.append(LegChain(hip, knee, ankle, toe))
    return legs[0], legs[1]


def unit(v: Tensor) -> Tensor:
    return v / v.norm(dim=-1, keepdim=True).clamp(min=1e-12)


def angle(u: Tensor, v: Tensor) -> Tensor:
    return torch.acos((unit(u) * unit(v)).sum(-1).clamp(-1.0, 1.0))


def rotation_between(u: Tensor, v: Tensor, fraction: Tensor | float = 1.0) -> Tensor:
    """(..., 3, 3) `fraction` of the shortest rotation taking direction u to direction v."""
    axis = unit(torch.linalg.cross(u, v))  # zero where u and v are parallel: the identity
    return axis_angle_to_matrix(axis * (angle(u, v) * fraction)[..., None])


def two_bone_ik(
    hip: Tensor, knee: Tensor, ankle: Tensor, goal: Tensor, pole: Tensor, soft: float = 1.0
) -> tuple[Tensor, Tensor]:
    """World rotations (D_h, D_k), (..., 3, 3), that put the ankle at `goal` (law of cosines).

    hip, knee, ankle, goal, pole: (..., 3). D_h turns the upper leg about H, D_k the lower leg
    (the new ankle is H + D_h (K - H) + D_k (A - K)). The knee bends in the plane of H, K, A
    (`pole`, a direction the knee points to, only where the leg is straight). The distance
    d = |goal - H| is clamped into [|l1 - l2|, l1 + l2); beyond `soft` (l1 + l2) it is eased
    towards full extension, so the knee never snaps straight. Never NaN, even for goal = H.
    """
    ha, hk, ka = ankle - hip, knee - hip, ankle - knee
    l1, l2 = hk.norm(dim=-1), ka.norm(dim=-1)
    reach = l1 + l2
    ratio = (goal - hip).norm(dim=-1) / reach
    if soft < 1:
        eased = soft + (1 - soft) * (1 - torch.exp(-(ratio - soft) / (1 - soft)))
        ratio = torch.where(ratio > soft, eased, ratio)
    d = (ratio * reach).clamp(min=(l1 - l2).abs() + 1e-9 * reach, max=reach * (1 - 1e-9))
    bend = torch.linalg.cross(ha, hk)
    straight = bend.norm(dim=-1, keepdim=True) < 1e-6 * (l1 * l2)[..., None]
    axis = unit(torch.where(straight, torch.linalg.cross(ha, pole), bend))  # (..., 3)
    hip_now, knee_now = angle(ha, hk), angle(-hk, ka)
    hip_want = torch.acos(((l1**2 + d**2 - l2**2) / (2 * l1 * d)).clamp(-1.0, 1.0))
    knee_want = torch.acos(((l1**2 + l2**2 - d**2) / (2 * l1 * l2)).clamp(-1.0, 1.0))
    r0 = axis_angle_to_matrix(axis * (hip_want - hip_now)[..., None])
    r1 = axis_angle_to_matrix(axis * (knee_want - knee_now)[..., None])
    bent = r0 @ (hk + (r1 @ ka[..., None]).squeeze(-1))[..., None]  # (..., 3, 1) new H -> A
    swing = rotation_between(bent.squeeze(-1), goal - hip)
    return swing @ r0, swing @ r0 @ r1
