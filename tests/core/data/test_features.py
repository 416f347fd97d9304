from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from tedi_core.data.bvh import Bvh, read_bvh
from tedi_core.data.contacts import foot_contacts
from tedi_core.data.features import FeatureLayout, decode, encode, joint_positions, origin_of
from tedi_core.data.motion import Motion
from tedi_core.data.skeleton import Skeleton
from tests.helpers.oracles import bvh_positions_oracle


def encoded(path: Path, fps: float | None = None) -> tuple[Motion, torch.Tensor]:
    return encoded_bvh(read_bvh(path), fps)


def encoded_bvh(bvh: Bvh, fps: float | None = None) -> tuple[Motion, torch.Tensor]:
    motion = Motion.from_bvh(bvh)
    if fps is not None:
        motion = motion.resample(fps)
    contacts = foot_contacts(motion.global_positions(), motion.skeleton, motion.fps)
    return motion, encode(motion, contacts)


def test_layout_slices_tile_the_channels_in_order() -> None:
    layout = FeatureLayout(22)
    parts = [layout.root_xz, layout.root_height, layout.rotations, layout.contacts]
    assert [p.start for p in parts[1:]] == [p.stop for p in parts[:-1]]
    assert parts[0].start == 0 and parts[-1].stop == layout.channels == 3 + 22 * 6 + 4
    assert layout.joint(0) == slice(3, 9) and layout.joint(21).stop == layout.contacts.start
    assert layout.root == slice(0, 3)
    with pytest.raises(IndexError):
        layout.joint(22)


def test_channel_names_cover_every_channel(bandai_files: list[Path]) -> None:
    skel = Skeleton.from_bvh(read_bvh(bandai_files[0]))
    layout = FeatureLayout.for_skeleton(skel)
    names = layout.channel_names(skel)
    assert len(names) == len(set(names)) == layout.channels


def _assert_round_trip(path: Path, fps: float | None = None) -> None:
    bvh = read_bvh(path)  # parsed once for the encoding and the oracle
    motion, feats = encoded_bvh(bvh, fps)
    if fps is None:
        reference = torch.from_numpy(bvh_positions_oracle(bvh))
    else:
        reference = motion.global_positions()
    positions = joint_positions(feats, motion.skeleton, origin_of(motion, feats))
    body = motion.skeleton.body_joints()  # a carrier joint above the hips is not a body part
    err = (positions - reference)[:, body].norm(dim=-1)  # (N, J)
    assert float(err.max()) < 0.1, f"{path.name}: {float(err.max()):.4f} cm at worst"


@pytest.mark.slow
def test_encode_decode_reproduces_every_joint_on_every_bandai_frame(
    bandai_files: list[Path],
) -> None:
    assert len(bandai_files) == 594
    for path in bandai_files:
        _assert_round_trip(path)


def test_cmu_clips_round_trip_after_resampling_to_30_fps(cmu_files: list[Path]) -> None:
    for path in cmu_files:
        _assert_round_trip(path)
        _assert_round_trip(path, fps=30.0)


def test_root_path_does_not_drift_over_a_long_clip(bandai_files: list[Path]) -> None:
    longest = max(bandai_files, key=lambda p: p.stat().st_size)
    motion, feats = encoded(longest)
    _, root = decode(feats, motion.skeleton, origin_of(motion, feats))
    torch.testing.assert_close(root[-1], motion.root_positions[-1], atol=1e-6, rtol=0)


def test_decode_is_batched_and_differentiable(bandai_files: list[Path]) -> None:
    motion, feats = encoded(bandai_files[0])
    batch = feats[:32].float().repeat(3, 1, 1).requires_grad_()  # (3, 32, C)
    pos = joint_positions(batch, motion.skeleton, root_centred=True)
    assert pos.shape == (3, 32, motion.skeleton.num_joints, 3)
    assert torch.all(pos[..., motion.skeleton.root, 0] == 0)
    pos.sum().backward()
    assert batch.grad is not None and torch.isfinite(batch.grad).all()


def test_wrong_channel_count_is_refused(bandai_files: list[Path]) -> None:
    motion, feats = encoded(bandai_files[0])
    with pytest.raises(ValueError, match="channels"):
        decode(feats[:, :-1], motion.skeleton)


def test_contacts_are_part_of_the_features(bandai_files: list[Path]) -> None:
    motion, feats = encoded(bandai_files[0])
    values = feats[:, FeatureLayout.for_skeleton(motion.skeleton).contacts]
    assert set(np.unique(values.numpy())) <= {0.0, 1.0}
