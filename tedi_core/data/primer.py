"""Primers: a clip of the model's skeleton turned into the features a stream continues from."""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from tedi_core.data.bvh import Bvh
from tedi_core.data.contacts import foot_contacts
from tedi_core.data.features import encode
from tedi_core.data.motion import Motion
from tedi_core.data.skeleton import Skeleton


@dataclass(frozen=True)
class Primer:
    features: Tensor  # (L, C) raw features at the model's fps
    end_xz: Tensor  # (2,) root ground position of the primer's last frame (the stream's origin)


def primer_from_bvh(bvh: Bvh, skeleton: Skeleton, fps: float) -> Primer:
    """Features of a BVH clip of `skeleton` (same joint names and hierarchy), resampled to fps."""
    if tuple(bvh.names) != skeleton.names:
        missing = sorted(set(skeleton.names) - set(bvh.names))
        extra = sorted(set(bvh.names) - set(skeleton.names))
        raise ValueError(
            "the clip's skeleton is not the model's: "
            f"missing joints {missing[:5]}, unknown joints {extra[:5]}"
            if missing or extra
            else "the clip's joints are in another order than the model's"
        )
    if tuple(int(p) for p in bvh.parents) != skeleton.parents:
        raise ValueError("the clip's hierarchy differs from the model's skeleton")
    motion = Motion.from_bvh(bvh, skeleton.root).resample(fps)
    return primer_from_motion(Motion(skeleton, motion.rotations, motion.root_positions, fps))


def primer_from_motion(motion: Motion) -> Primer:
    contacts = foot_contacts(motion.global_positions(), motion.skeleton, motion.fps)
    feats = encode(motion, contacts).float()
    return Primer(feats, motion.root_positions[-1, [0, 2]].float())
