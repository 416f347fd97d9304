from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from tedi_core.data.bvh import format_bvh, parse_bvh, read_bvh
from tedi_core.data.motion import Motion
from tests.helpers.oracles import bvh_positions_oracle


def test_global_positions_match_an_independent_bvh_fk(
    bandai_files: list[Path], cmu_files: list[Path]
) -> None:
    for path in [*bandai_files[:5], *cmu_files]:
        bvh = read_bvh(path)
        motion = Motion.from_bvh(bvh)
        body = motion.skeleton.body_joints()
        ours = motion.global_positions().numpy()[:, body]
        np.testing.assert_allclose(
            ours, bvh_positions_oracle(bvh)[:, body], atol=1e-3, err_msg=str(path)
        )


def test_to_bvh_round_trip_keeps_every_joint_position(
    bandai_files: list[Path], cmu_files: list[Path]
) -> None:
    for path in [bandai_files[0], *cmu_files]:
        bvh = read_bvh(path)
        motion = Motion.from_bvh(bvh)
        again = parse_bvh(format_bvh(motion.to_bvh([j.channels for j in bvh.joints])))
        assert again.names == bvh.names
        np.testing.assert_allclose(
            bvh_positions_oracle(again), bvh_positions_oracle(bvh), atol=1e-3
        )


def test_resample_120_to_30_fps_keeps_every_fourth_frame(cmu_files: list[Path]) -> None:
    motion = Motion.from_bvh(read_bvh(cmu_files[0]))
    low = motion.resample(30.0)
    assert low.fps == 30.0
    assert low.num_frames == (motion.num_frames - 1) // 4 + 1
    torch.testing.assert_close(
        low.global_positions(), motion.global_positions()[::4], atol=1e-6, rtol=0
    )


def test_resample_interpolates_between_frames(cmu_files: list[Path]) -> None:
    motion = Motion.from_bvh(read_bvh(cmu_files[0])).slice(0, 9)
    double = motion.resample(motion.fps * 2)
    assert double.num_frames == 17
    torch.testing.assert_close(double.root_positions[1], motion.root_positions[:2].mean(0))
    # slerp half way: the rotation halfway rotates back onto the start by the same angle
    r0, r1, rh = motion.rotations[0, 1], motion.rotations[1, 1], double.rotations[1, 1]
    a = torch.arccos(((r0.T @ rh).trace() - 1) / 2)
    b = torch.arccos(((rh.T @ r1).trace() - 1) / 2)
    torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-4)
