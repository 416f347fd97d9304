from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from tedi_core.data.augment import Mirror, turn, turn_origin
from tedi_core.data.bvh import read_bvh
from tedi_core.data.contacts import foot_contacts
from tedi_core.data.features import FeatureLayout, encode, joint_positions, origin_of
from tedi_core.data.motion import Motion
from tedi_core.data.rotations import rotation_about_y
from tedi_core.data.skeleton import Skeleton

WORLD_MIRROR = torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)


def clip(path: Path) -> tuple[Motion, torch.Tensor, torch.Tensor]:
    motion = Motion.from_bvh(read_bvh(path))
    feats = encode(motion, foot_contacts(motion.global_positions(), motion.skeleton, motion.fps))
    return motion, feats, origin_of(motion, feats)


def asymmetry(skel: Skeleton) -> float:
    """How far the skeleton's bone lengths are from left/right symmetric (the exactness bound)."""
    sigma = skel.mirror_map()
    lengths = np.linalg.norm(skel.offsets, axis=1)
    return float(np.abs(lengths - lengths[sigma]).sum())


def test_mirrored_features_decode_to_the_mirrored_motion(
    bandai_files: list[Path], cmu_files: list[Path]
) -> None:
    for path in [bandai_files[0], bandai_files[300], *cmu_files]:
        motion, feats, origin = clip(path)
        mirror = Mirror.for_skeleton(motion.skeleton, motion.rotations)
        pos = joint_positions(feats, motion.skeleton, origin)
        mirrored = joint_positions(mirror(feats), motion.skeleton, mirror.origin(origin))
        expected = pos[:, mirror.sigma] * WORLD_MIRROR
        err = float((mirrored - expected).norm(dim=-1).max())
        assert err < 0.1 + 2 * asymmetry(motion.skeleton), f"{path.name}: {err:.4f}"


def test_mirroring_twice_is_the_identity(bandai_files: list[Path], cmu_files: list[Path]) -> None:
    for path in [bandai_files[0], *cmu_files]:
        motion, feats, _ = clip(path)
        mirror = Mirror.for_skeleton(motion.skeleton, motion.rotations)
        torch.testing.assert_close(mirror(mirror(feats)), feats, atol=1e-9, rtol=0)


def test_mirrored_contacts_swap_sides(bandai_files: list[Path]) -> None:
    motion, feats, _ = clip(bandai_files[0])
    layout = FeatureLayout.for_skeleton(motion.skeleton)
    out = Mirror.for_skeleton(motion.skeleton)(feats)[:, layout.contacts]
    c = feats[:, layout.contacts]
    torch.testing.assert_close(out, torch.cat([c[:, 2:4], c[:, 0:2]], dim=1))


def test_mirror_maps_a_symmetric_skeleton_exactly() -> None:
    names = ("Hips", "Leg_L", "Foot_L", "Toe_L", "Leg_R", "Foot_R", "Toe_R")
    offsets = np.array(
        [[0, 0, 0], [10, -5, 1], [0, -40, 2], [3, -5, 8], [-10, -5, 1], [0, -40, 2], [-3, -5, 8]],
        dtype=np.float64,
    )
    skel = Skeleton(names, (-1, 0, 1, 2, 0, 4, 5), offsets, (None,) * 7, 0)
    gen = torch.Generator().manual_seed(0)
    rot = torch.linalg.qr(torch.randn(20, 7, 3, 3, generator=gen, dtype=torch.float64))[0]
    rot = rot * torch.linalg.det(rot)[..., None, None]  # proper rotations
    motion = Motion(
        skel, rot, torch.randn(20, 3, generator=gen, dtype=torch.float64) * 10 + 90, 30.0
    )
    feats = encode(motion, torch.zeros(20, 4, dtype=torch.float64))
    origin = origin_of(motion, feats)
    mirror = Mirror.for_skeleton(skel)
    mirrored = joint_positions(mirror(feats), skel, mirror.origin(origin))
    expected = motion.global_positions()[:, mirror.sigma] * WORLD_MIRROR
    torch.testing.assert_close(mirrored, expected, atol=1e-9, rtol=0)


def test_turned_features_decode_to_the_turned_motion(
    bandai_files: list[Path], cmu_files: list[Path]
) -> None:
    for path in [bandai_files[0], cmu_files[0]]:
        motion, feats, origin = clip(path)
        tops = [j for j, p in enumerate(motion.skeleton.parents) if p < 0]
        angle = torch.tensor(1.234, dtype=torch.float64)
        turned = joint_positions(
            turn(feats, angle, tops), motion.skeleton, turn_origin(origin, angle)
        )
        expected = joint_positions(feats, motion.skeleton, origin) @ rotation_about_y(angle).T
        torch.testing.assert_close(turned, expected, atol=1e-6, rtol=0)
