"""The numpy decode is tedi_core's decode (features.decode, then rotations.matrix_to_quat, as the
server sends frames): the same quaternions and root path, from any features."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from tedi_core.data import rotations as torch_rotations
from tedi_core.data.features import decode as torch_decode
from tedi_core.model.checkpoint import TediModel
from tedi_core.portable.export import SIDECAR
from tedi_core.portable.pose import decode, sixd_to_matrix
from tedi_core.portable.sampler import ReferenceSampler

Exported = tuple[TediModel, Path]
# Both decodes run in float64 and differ only in the order of a few operations: measured
# 6.7e-16 on the quaternions (4000 random frames), a few float64 ulps; the root path is the
# same cumulative sum, equal.
FLOAT64 = {"atol": 1e-12, "rtol": 1e-12}


def layout_of(folder: Path) -> dict:
    return json.loads((folder / SIDECAR).read_text())["layout"]


def random_features(model: TediModel, n: int, seed: int) -> np.ndarray:
    """(n, C) raw features: rotations far from identity, their 6D off orthonormal (as a
    network's output is), a root wandering on the ground, contacts beyond [0, 1]."""
    gen = torch.Generator().manual_seed(seed)
    layout, j = model.layout, model.layout.num_joints
    angles = (torch.rand(n, j, 3, generator=gen, dtype=torch.float64) - 0.5) * 6
    d6 = torch_rotations.matrix_to_6d(torch_rotations.euler_to_matrix(angles, "ZXY"))
    d6 = d6 * (0.2 + torch.rand(n, j, 1, generator=gen, dtype=torch.float64))
    d6 = d6 + 0.3 * torch.randn(n, j, 6, generator=gen, dtype=torch.float64)
    f = torch.zeros(n, layout.channels, dtype=torch.float64)
    f[:, layout.root_xz] = 5 * torch.randn(n, 2, generator=gen, dtype=torch.float64)
    f[:, layout.root_height] = 90 + torch.randn(n, 1, generator=gen, dtype=torch.float64)
    f[:, layout.rotations] = d6.flatten(1)
    f[:, layout.contacts] = torch.rand(n, 4, generator=gen, dtype=torch.float64) * 2 - 0.5
    return f.numpy()


def assert_decodes_alike(model: TediModel, folder: Path, features: np.ndarray) -> None:
    origin = np.array([30.0, -12.0])
    pose = decode(features, layout_of(folder), origin)
    f = torch.from_numpy(features.astype(np.float64))
    rotations, root = torch_decode(f, model.skeleton, torch.from_numpy(origin))
    n, j = features.shape[0], model.layout.num_joints
    assert pose.rotations.shape == (n, j, 4) and pose.root.shape == (n, 3)
    quaternions = torch_rotations.matrix_to_quat(rotations).numpy()
    np.testing.assert_allclose(pose.rotations, quaternions, **FLOAT64)
    np.testing.assert_allclose(pose.root, root.numpy(), **FLOAT64)
    contacts = f[:, model.layout.contacts].clamp(0, 1).numpy()
    np.testing.assert_allclose(pose.contacts, contacts, **FLOAT64)


def test_decode_is_tedi_cores_on_a_stream(plain: Exported) -> None:
    model, folder = plain
    reference = ReferenceSampler(folder, 1)
    assert_decodes_alike(model, folder, reference.frames(reference.start(seed=2), 50))


def test_decode_is_tedi_cores_on_rotations_far_from_identity(plain: Exported) -> None:
    model, folder = plain
    assert_decodes_alike(model, folder, random_features(model, 200, seed=0))


def test_decoding_in_pieces_continues_from_the_last_origin(plain: Exported) -> None:
    model, folder = plain
    layout = layout_of(folder)
    features = random_features(model, 30, seed=1)
    whole = decode(features, layout)
    first = decode(features[:12], layout)
    rest = decode(features[12:], layout, first.origin)
    np.testing.assert_allclose(np.concatenate([first.root, rest.root]), whole.root, **FLOAT64)


def test_degenerate_6d_falls_back_as_tedi_core_does() -> None:
    d6 = np.zeros((3, 6))
    d6[1, :3] = [0.0, 2.0, 0.0]  # a2 zero: any perpendicular
    d6[2] = [1.0, 0.0, 0.0, 3.0, 0.0, 0.0]  # a2 along a1
    want = torch_rotations.sixd_to_matrix(torch.from_numpy(d6)).numpy()
    np.testing.assert_allclose(sixd_to_matrix(d6), want, **FLOAT64)
    np.testing.assert_array_equal(sixd_to_matrix(d6)[0], np.eye(3))  # all zeros: identity
