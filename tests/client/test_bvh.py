"""Recording to BVH with numpy alone, checked with the project's own reader (tedi_core)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from tedi_client.bvh import format_bvh, matrix_to_euler_zxy, quat_to_matrix, write_bvh
from tedi_client.records import Skeleton
from tedi_core.data.bvh import parse_bvh, read_bvh
from tedi_core.data.motion import Motion
from tedi_core.data.rotations import euler_to_matrix
from tedi_core.data.rotations import quat_to_matrix as core_quat_to_matrix
from tests.helpers.rigs import random_frames

# joint_Root (a carrier) > Hips (the root) > Spine > Head, and Hips > Leg
CARRIER = Skeleton(
    names=("joint_Root", "Hips", "Spine", "Head", "Leg"),
    parents=(-1, 0, 1, 2, 1),
    offsets=np.array([[3, 0, -7], [1, 90, -4], [0, 10, 0], [0, 20, 1], [8, -5, 0]], float),
    root=1,
    fps=30.0,
    frames_per_step=(1,),
    contacts=(),
)


def test_quaternions_and_euler_angles_match_the_core_conventions() -> None:
    rng = np.random.default_rng(0)
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    m = quat_to_matrix(q)
    np.testing.assert_allclose(m, core_quat_to_matrix(torch.from_numpy(q)).numpy(), atol=1e-12)
    # near and at gimbal lock (x rotation of +-90 degrees) too
    locked = euler_to_matrix(torch.tensor([[0.3, np.pi / 2, -0.4], [1.0, -np.pi / 2, 0.2]]), "ZXY")
    m = np.concatenate([m, locked.numpy()])
    angles = matrix_to_euler_zxy(m)
    again = euler_to_matrix(torch.from_numpy(angles), "ZXY").numpy()
    np.testing.assert_allclose(again, m, atol=1e-9)
    assert np.all(np.abs(angles[:, 1]) <= np.pi / 2 + 1e-12)


def test_a_recording_puts_the_root_joint_at_the_frames_root_under_a_rotating_carrier(
    tmp_path: Path,
) -> None:
    frames = random_frames(CARRIER, 40, seed=1)
    path = tmp_path / "rec.bvh"
    write_bvh(path, CARRIER, frames)
    bvh = read_bvh(path)
    assert bvh.names == list(CARRIER.names) and tuple(bvh.parents) == CARRIER.parents
    assert bvh.num_frames == 40 and bvh.fps == pytest.approx(30.0)
    assert [len(j.channels) for j in bvh.joints] == [6, 6, 3, 3, 3]
    assert bvh.joints[0].channels[3:] == ("Zrotation", "Xrotation", "Yrotation")
    np.testing.assert_allclose(bvh.offsets, CARRIER.offsets)
    assert [j.end_site is not None for j in bvh.joints] == [False, False, False, True, True]

    motion = Motion.from_bvh(bvh)  # the reader finds the root by itself: the moving joint
    assert motion.skeleton.root == CARRIER.root
    roots = np.stack([f.root for f in frames])
    np.testing.assert_allclose(motion.root_positions.numpy(), roots, atol=1e-4)
    positions = motion.global_positions().numpy()
    np.testing.assert_allclose(positions[:, 1], roots, atol=1e-4)  # FK agrees
    np.testing.assert_allclose(positions[:, 0], np.broadcast_to(CARRIER.offsets[0], (40, 3)))
    quats = torch.from_numpy(np.stack([f.rotations for f in frames]).astype(np.float64))
    want = core_quat_to_matrix(quats / quats.norm(dim=-1, keepdim=True))
    torch.testing.assert_close(motion.rotations, want, atol=1e-6, rtol=0)


def test_a_skeleton_not_in_depth_first_order_is_written_in_file_order() -> None:
    skeleton = Skeleton(("A", "B", "C", "D"), (-1, 0, 0, 1), np.eye(4, 3) + 1, 0, 30.0, (1,), ())
    frames = random_frames(skeleton, 5, seed=2)
    bvh = parse_bvh(format_bvh(skeleton, frames))
    assert bvh.names == ["A", "B", "D", "C"] and list(bvh.parents) == [-1, 0, 1, 0]
    motion = Motion.from_bvh(bvh, root=0)
    quats = torch.from_numpy(np.stack([f.rotations for f in frames]).astype(np.float64))
    want = core_quat_to_matrix(quats / quats.norm(dim=-1, keepdim=True))[:, [0, 1, 3, 2]]
    torch.testing.assert_close(motion.rotations, want, atol=1e-6, rtol=0)


def test_frames_that_do_not_fit_the_skeleton_are_refused() -> None:
    with pytest.raises(ValueError, match="no frames"):
        format_bvh(CARRIER, [])
    with pytest.raises(ValueError, match="7 joints"):
        format_bvh(
            CARRIER,
            random_frames(
                Skeleton(
                    tuple("ABCDEFG"), (-1, 0, 1, 2, 3, 4, 5), np.ones((7, 3)), 0, 30.0, (1,), ()
                ),
                2,
                seed=3,
            ),
        )
    two_tops = Skeleton(("A", "B"), (-1, -1), np.ones((2, 3)), 0, 30.0, (1,), ())
    with pytest.raises(ValueError, match="one hierarchy"):
        format_bvh(two_tops, random_frames(two_tops, 2, seed=4))
