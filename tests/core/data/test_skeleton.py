from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from tedi_core.data.bvh import read_bvh
from tedi_core.data.skeleton import Skeleton, SkeletonError, find_root_joint, forward_kinematics


def chain(names: tuple[str, ...], offsets: list[list[float]], root: int = 0) -> Skeleton:
    parents = tuple(range(-1, len(names) - 1))
    return Skeleton(names, parents, np.array(offsets, dtype=np.float64), (None,) * len(names), root)


def test_fk_of_identity_rotations_sums_the_offsets() -> None:
    skel = chain(("a", "b", "c"), [[0, 0, 0], [1, 2, 3], [0.5, -1, 0]])
    rot = torch.eye(3, dtype=torch.float64).repeat(4, 3, 1, 1)
    root = torch.tensor([10.0, 0.0, -2.0], dtype=torch.float64).repeat(4, 1)
    _, pos = forward_kinematics(skel, rot, root)
    expected = torch.tensor([[10, 0, -2], [11, 2, 1], [11.5, 1, 1]], dtype=torch.float64)
    torch.testing.assert_close(pos, expected.expand(4, 3, 3))


def test_fk_rotates_children_by_the_parent() -> None:
    skel = chain(("a", "b"), [[0, 0, 0], [1, 0, 0]])
    quarter_turn_z = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    rot = torch.stack([quarter_turn_z, torch.eye(3)]).unsqueeze(0)  # (1, 2, 3, 3)
    _, pos = forward_kinematics(skel, rot, torch.zeros(1, 3))
    torch.testing.assert_close(pos[0, 1], torch.tensor([0.0, 1.0, 0.0]))


def test_joints_above_the_root_are_static_and_the_root_follows_root_positions() -> None:
    skel = chain(("static", "hips", "spine"), [[0, 0, 0], [0, 90, 0], [0, 10, 0]], root=1)
    rot = torch.eye(3).repeat(2, 3, 1, 1)
    root = torch.tensor([[1.0, 80.0, 2.0], [3.0, 85.0, 4.0]])
    _, pos = forward_kinematics(skel, rot, root)
    torch.testing.assert_close(pos[:, 0], torch.zeros(2, 3))
    torch.testing.assert_close(pos[:, 1], root)
    torch.testing.assert_close(pos[:, 2], root + torch.tensor([0.0, 10.0, 0.0]))


def test_mirror_map_from_suffixes_prefixes_and_words() -> None:
    names = ("Hips", "Foot_L", "Foot_R", "LeftArm", "RightArm", "LHipJoint", "RHipJoint", "Head")
    skel = Skeleton(names, (-1, 0, 0, 0, 0, 0, 0, 0), np.zeros((8, 3)), (None,) * 8, 0)
    assert skel.mirror_map() == [0, 2, 1, 4, 3, 6, 5, 7]


def test_foot_joints_found_on_both_shared_skeletons(
    bandai_files: list[Path], cmu_files: list[Path]
) -> None:
    bandai = Skeleton.from_bvh(read_bvh(bandai_files[0]))
    assert [bandai.names[j] for j in bandai.foot_joints()] == [
        "Foot_L",
        "Toes_L",
        "Foot_R",
        "Toes_R",
    ]
    cmu = Skeleton.from_bvh(read_bvh(cmu_files[0]))
    found = [cmu.names[j] for j in cmu.foot_joints()]
    assert found == ["LeftFoot", "LeftToeBase", "RightFoot", "RightToeBase"]


def test_skeleton_without_feet_raises_a_clear_error() -> None:
    skel = chain(("root", "spine", "head"), [[0, 0, 0], [0, 1, 0], [0, 1, 0]])
    with pytest.raises(SkeletonError, match="heel/ankle and toe"):
        skel.foot_joints()


def test_root_motion_joint_is_found_from_the_data(
    bandai_files: list[Path], cmu_files: list[Path]
) -> None:
    bvh = read_bvh(bandai_files[0])
    assert bvh.names[find_root_joint(bvh)] == "Hips"  # joint_Root above it never moves
    cmu = read_bvh(cmu_files[0])
    assert cmu.names[find_root_joint(cmu)] == "Hips"


def test_skeleton_dict_round_trip(bandai_files: list[Path]) -> None:
    skel = Skeleton.from_bvh(read_bvh(bandai_files[0]))
    back = Skeleton.from_dict(skel.to_dict())
    assert back.names == skel.names and back.parents == skel.parents and back.root == skel.root
    np.testing.assert_array_equal(back.offsets, skel.offsets)
    assert back.end_sites == skel.end_sites


def test_parent_after_child_is_rejected() -> None:
    with pytest.raises(SkeletonError, match="not an earlier joint"):
        Skeleton(("a", "b"), (1, -1), np.zeros((2, 3)), (None, None), 0)
