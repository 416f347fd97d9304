"""Recordings re-read with the project's reader: the frames received, on the model's skeleton."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from tedi_client import Client, Frame, write_bvh
from tedi_core.data.bvh import read_bvh
from tedi_core.data.motion import Motion
from tedi_core.data.rotations import quat_to_matrix
from tests.helpers.models import CARRIER_OFFSET
from tests.helpers.server import LiveServer


def assert_motion_is_the_frames(motion: Motion, frames: list[Frame], root: int) -> None:
    """The re-read motion has the frames' root position and every joint's rotation."""
    np.testing.assert_allclose(
        motion.root_positions.numpy(), np.stack([f.root for f in frames]), atol=1e-3
    )
    quats = torch.from_numpy(np.stack([f.rotations for f in frames]).astype(np.float64))
    want = quat_to_matrix(quats / quats.norm(dim=-1, keepdim=True))
    torch.testing.assert_close(motion.rotations, want, atol=1e-5, rtol=0)
    assert motion.skeleton.root == root


def test_ten_seconds_record_to_300_frames_of_the_models_skeleton(
    live: LiveServer, tmp_path: Path
) -> None:
    path = tmp_path / "walk.bvh"
    with Client(live.url) as client:
        skeleton = client.skeleton()
        session = client.create_session(seed=21)
        frames = list(session.record(path, count=round(10 * skeleton.fps), pace="fast"))
    assert [f.seq for f in frames] == list(range(300))
    bvh = read_bvh(path)
    assert bvh.num_frames == 300 and bvh.fps == pytest.approx(30.0)
    assert tuple(bvh.names) == skeleton.names and tuple(bvh.parents) == skeleton.parents
    np.testing.assert_allclose(bvh.offsets[1:], skeleton.offsets[1:])
    assert_motion_is_the_frames(Motion.from_bvh(bvh), frames, skeleton.root)


def test_on_a_carrier_skeleton_the_bvh_poses_every_joint_where_the_server_does(
    carrier: LiveServer, tmp_path: Path
) -> None:
    """joint_Root carries Hips: its offset and its (untrained, so arbitrary) rotation must be
    folded into Hips' BVH translation, so that FK of the file gives the server's positions."""
    path = tmp_path / "carrier.bvh"
    with Client(carrier.url) as client:
        skeleton = client.skeleton()
        assert skeleton.names[:2] == ("joint_Root", "Hips") and skeleton.root == 1
        session = client.create_session(seed=4)
        frames = list(session.frames(pace="fast", positions=True, count=60))
    write_bvh(path, skeleton, frames)
    bvh = read_bvh(path)
    assert [len(j.channels) for j in bvh.joints] == [6, 6] + [3] * 6
    carrier_rotation = quat_to_matrix(torch.tensor(frames[0].rotations[0], dtype=torch.float64))
    assert not torch.allclose(carrier_rotation, torch.eye(3, dtype=torch.float64), atol=0.1)
    motion = Motion.from_bvh(bvh)
    assert_motion_is_the_frames(motion, frames, root=1)
    positions = motion.global_positions().numpy()
    server = np.stack([f.positions for f in frames if f.positions is not None])
    np.testing.assert_allclose(positions, server, atol=1e-3)
    np.testing.assert_allclose(positions[:, 0], np.broadcast_to(CARRIER_OFFSET, (60, 3)))
