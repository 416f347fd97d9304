"""Emitted features -> what an engine poses, in numpy (no torch, nothing of tedi_core).

The numpy mirror of tedi_core/data/features.py `decode` followed by rotations.py
`matrix_to_quat`, as the server sends frames (server/frames.py), for a port to copy with the
reference sampler (sampler.py, docs/in-engine.md).

Conventions (those of tedi_core/data/rotations.py)
    R         (..., 3, 3) rotation matrix acting on COLUMN vectors, v' = R v
    d6        (..., 6) the first two columns of R, [R[:, 0], R[:, 1]] (Zhou et al. 2019)
    q         (..., 4) unit quaternion, SCALAR-FIRST (w, x, y, z), w >= 0
    rotations each joint's LOCAL rotation, relative to its parent (the root's: to the world)
    root      world position (x, y, z) of the skeleton's root joint, in the skeleton's units
              (centimetres for the bundled model), Y up, the ground the xz plane: the
              per-frame displacement integrated on the ground from `origin`, and the height

A frame's features are [root xz displacement (2), root height (1), J x d6, 4 contacts]; the
channel slices come from the sidecar's "layout" (denoiser.json).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Pose:
    rotations: np.ndarray  # (N, J, 4) local rotations, unit quaternions (w, x, y, z), w >= 0
    root: np.ndarray  # (N, 3) root joint world positions (x, y, z)
    contacts: np.ndarray  # (N, 4) foot contacts in [0, 1]: left heel, left toe, right heel, toe

    @property
    def origin(self) -> np.ndarray:
        """(2,) the last frame's ground position (x, z): the origin of the next frames."""
        return self.root[-1, [0, 2]].copy()


def decode(
    features: np.ndarray, layout: Mapping[str, Any], origin: np.ndarray | None = None
) -> Pose:
    """(N, C) raw features (ReferenceSampler frames) -> their Pose, in float64.

    `layout` is the sidecar's "layout"; `origin` (2,) the root's ground position (x, z) one
    frame before the first (default the world origin; then Pose.origin of the last call).
    """
    f = np.asarray(features, np.float64)
    j = int(layout["num_joints"])
    xz0, xz1 = layout["root_xz"]
    h0 = layout["root_height"][0]
    r0, r1 = layout["rotations"]
    c0, c1 = layout["contacts"]
    if f.ndim != 2 or f.shape[1] != c1 or r1 - r0 != 6 * j:
        raise ValueError(f"features must be (N, {c1}) for {j} joints, got {f.shape}")
    xz = np.cumsum(f[:, xz0:xz1], axis=0)  # (N, 2) the ground path
    if origin is not None:
        xz = xz + np.asarray(origin, np.float64)
    root = np.stack([xz[:, 0], f[:, h0], xz[:, 1]], axis=-1)  # (N, 3)
    matrices = sixd_to_matrix(f[:, r0:r1].reshape(len(f), j, 6))  # (N, J, 3, 3)
    contacts = np.clip(f[:, c0:c1], 0.0, 1.0)
    return Pose(matrix_to_quat(matrices), root, contacts)


def sixd_to_matrix(d6: np.ndarray) -> np.ndarray:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt: b1 = a1 / |a1|, b2 = a2 without its b1 part,
    normalised, b3 = b1 x b2, the columns of R. As rotations.sixd_to_matrix, degenerate input
    falls back: a zero a1 to e_x, an a2 along b1 to a fixed perpendicular (zeros: identity)."""
    eps = float(np.finfo(d6.dtype).eps)
    a1, a2 = _unit_max(d6[..., :3]), _unit_max(d6[..., 3:])
    n1 = _norm(a1, 0.5)
    b1 = np.where(n1 > 0.5, a1 / n1, np.array([1.0, 0.0, 0.0]))
    u = a2 - (b1 * a2).sum(-1, keepdims=True) * b1
    u = u - (b1 * u).sum(-1, keepdims=True) * b1  # a second pass: orthogonal to rounding
    floor = 64 * eps
    n2 = _norm(u, floor)
    b2 = np.where(n2 > floor, u / n2, _perpendicular(b1))
    return np.stack([b1, b2, np.cross(b1, b2)], axis=-1)


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 4) unit (w, x, y, z), w >= 0 (Shepperd 1978: divide by the
    largest of 4w^2, 4x^2, 4y^2, 4z^2, well conditioned at any angle)."""
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    sq = np.stack(
        [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1
    )  # (..., 4): 4w^2, 4x^2, 4y^2, 4z^2
    wx, wy, wz = m21 - m12, m02 - m20, m10 - m01
    xy, xz, yz = m10 + m01, m02 + m20, m12 + m21
    candidates = np.stack(
        [
            np.stack([sq[..., 0], wx, wy, wz], -1),
            np.stack([wx, sq[..., 1], xy, xz], -1),
            np.stack([wy, xy, sq[..., 2], yz], -1),
            np.stack([wz, xz, yz, sq[..., 3]], -1),
        ],
        axis=-2,
    )  # (..., 4, 4): row n is 4 q_n q
    best = sq.argmax(-1)[..., None, None]
    q = np.take_along_axis(candidates, best, axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def _unit_max(v: np.ndarray) -> np.ndarray:
    """v divided by its largest |component|, so that squaring cannot overflow."""
    tiny = float(np.finfo(v.dtype).tiny)
    return v / np.maximum(np.abs(v).max(-1, keepdims=True), tiny)


def _norm(v: np.ndarray, floor: float) -> np.ndarray:
    return np.sqrt(np.maximum((v * v).sum(-1, keepdims=True), floor * floor))


def _perpendicular(b1: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to unit b1: e_y made orthogonal, or e_z near the y axis."""
    use_y = np.abs(b1[..., 1:2]) < 0.7
    h = np.where(use_y, np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]))
    u = h - (b1 * h).sum(-1, keepdims=True) * b1
    return u / _norm(u, 0.5)
