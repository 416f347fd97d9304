"""Body parts of any humanoid skeleton, found by joint name and hierarchy.

The metrics ask for "the hands", "the knees", ... of whatever skeleton the motion has. Feet
come from Skeleton.foot_joints() (names such as Foot_L / LeftFoot and Toes_L / LeftToeBase);
the knee and hip are the ankle's parent and grandparent. Hands are the side-marked joints named
like a hand or wrist outside the legs; the elbow and shoulder are the hand's parent and
grandparent. The head is the side-less joint named like a head, else the deepest side-less leaf.
No index is hard-coded, so the Bandai Namco and CMU skeletons both work.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from tedi_core.data.skeleton import Skeleton, SkeletonError, side_of

_HAND_WORDS = ("hand", "wrist")
_HEAD_WORDS = ("head",)


@dataclass(frozen=True)
class BodyParts:
    """Joint indices; pairs are (left, right)."""

    root: int
    head: int
    hands: tuple[int, int]
    elbows: tuple[int, int]
    shoulders: tuple[int, int]  # the upper-arm joints
    hips: tuple[int, int]  # the upper-leg joints
    knees: tuple[int, int]
    ankles: tuple[int, int]
    toes: tuple[int, int]

    @classmethod
    def of(cls, skeleton: Skeleton) -> BodyParts:
        heel_l, toe_l, heel_r, toe_r = skeleton.foot_joints()
        parents = skeleton.parents
        knees = (parents[heel_l], parents[heel_r])
        hips = (parents[knees[0]], parents[knees[1]])
        if min(*knees, *hips) < 0:
            raise SkeletonError("the feet need a knee and a hip joint above them")
        legs = set(_chain(skeleton, heel_l)) | set(_chain(skeleton, heel_r))
        hands = tuple(_hand(skeleton, side, legs) for side in ("left", "right"))
        elbows = (parents[hands[0]], parents[hands[1]])
        shoulders = (parents[elbows[0]], parents[elbows[1]])
        if min(*elbows, *shoulders) < 0:
            raise SkeletonError("the hands need an elbow and a shoulder joint above them")
        return cls(
            root=skeleton.root,
            head=_head(skeleton, legs),
            hands=(hands[0], hands[1]),
            elbows=elbows,
            shoulders=shoulders,
            hips=hips,
            knees=knees,
            ankles=(heel_l, heel_r),
            toes=(toe_l, toe_r),
        )


def facing(positions: Tensor, parts: BodyParts) -> Tensor:
    """(N, 3) unit horizontal facing direction per frame, from the hip joints.

    positions: (N, J, 3) world joint positions, Y up. Forward is across x up, with "across"
    from the right hip to the left one.
    """
    across = positions[:, parts.hips[0]] - positions[:, parts.hips[1]]  # (N, 3)
    up = torch.zeros_like(across)
    up[:, 1] = 1.0
    forward = torch.linalg.cross(across, up)
    forward[:, 1] = 0.0
    return forward / forward.norm(dim=-1, keepdim=True).clamp_min(1e-9)


def _chain(skeleton: Skeleton, j: int) -> list[int]:
    """j and its ancestors up to the root."""
    out = []
    while j >= 0 and j != skeleton.root:
        out.append(j)
        j = skeleton.parents[j]
    return out


def _hand(skeleton: Skeleton, side: str, legs: set[int]) -> int:
    names = [n.lower() for n in skeleton.names]
    for word in _HAND_WORDS:
        for j, name in enumerate(names):
            if j not in legs and word in name and side_of(skeleton.names[j]) == side:
                return j
    raise SkeletonError(
        f"no {side} hand found among {list(skeleton.names)}: the metrics need joints named "
        "like Hand_L / LeftHand"
    )


def _head(skeleton: Skeleton, legs: set[int]) -> int:
    sideless = [
        j
        for j in skeleton.body_joints()
        if j not in legs and side_of(skeleton.names[j]) is None and j != skeleton.root
    ]
    for word in _HEAD_WORDS:
        for j in sideless:
            if word in skeleton.names[j].lower():
                return j
    leaves = [j for j in sideless if j not in skeleton.parents]
    if not leaves:
        raise SkeletonError(f"no head joint found among {list(skeleton.names)}")
    return max(leaves, key=lambda j: len(_chain(skeleton, j)))
