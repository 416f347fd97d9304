"""Rotation representations and conversions, in torch.

Glossary (the conventions hold for every function in this module):

    R       rotation matrix, (..., 3, 3). Matrices act on COLUMN vectors, v' = R @ v, so the
            columns of R are the images of the basis axes (R[..., :, 0] = R @ e_x).
    q       quaternion, (..., 4), SCALAR-FIRST: (w, x, y, z) = (cos(t/2), sin(t/2) * axis).
            q and -q are the same rotation; functions that return q pick the one with w >= 0.
    r       rotation vector (axis-angle), (..., 3): r = t * axis with t = |r| in radians.
    d6      6D representation (Zhou et al., "On the Continuity of Rotation Representations
            in Neural Networks", CVPR 2019), (..., 6): the first two COLUMNS of R,
            [R[..., :, 0], R[..., :, 1]] concatenated.
    angles  Euler angles, (..., 3), in RADIANS; angles[..., n] is the angle about axis order[n].
    order   one of the six Tait-Bryan orders "XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"
            (case-insensitive), read as a BVH channel list is read:
            R = R_{order[0]}(a0) @ R_{order[1]}(a1) @ R_{order[2]}(a2), i.e. intrinsic
            rotations ("Zrotation Xrotation Yrotation" -> "ZXY" -> R = Rz @ Rx @ Ry).
    R_X, R_Y, R_Z   right-handed elementary rotations about the x, y, z axes; Y is vertical.

Every function is pure, broadcasts over any leading dims and keeps the input dtype and device.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = [
    "EULER_ORDERS",
    "axis_angle_to_matrix",
    "euler_to_matrix",
    "matrix_to_6d",
    "matrix_to_euler",
    "matrix_to_quat",
    "quat_conjugate",
    "quat_multiply",
    "quat_rotate",
    "quat_to_matrix",
    "rotation_about_y",
    "sixd_to_matrix",
]

EULER_ORDERS: tuple[str, ...] = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
_AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}


def _check_tail(t: Tensor, tail: tuple[int, ...], name: str) -> None:
    """Raise ValueError unless ``t.shape`` ends with ``tail``."""
    if t.dim() < len(tail) or tuple(t.shape[-len(tail) :]) != tail:
        raise ValueError(
            f"{name} must have shape (..., {', '.join(map(str, tail))}), got {tuple(t.shape)}"
        )


def _parse_order(order: str) -> tuple[int, int, int]:
    """Axis indices (i, j, k) of a Tait-Bryan order string; ValueError if it is not one."""
    upper = order.upper() if isinstance(order, str) else ""
    if upper not in EULER_ORDERS:
        raise ValueError(
            f"Euler order must be one of {', '.join(EULER_ORDERS)} (any case), got {order!r}"
        )
    i, j, k = (_AXIS_INDEX[axis] for axis in upper)
    return i, j, k


def _axis_rotation(axis: int, angle: Tensor) -> Tensor:
    """Elementary rotation about basis axis ``axis`` (0, 1, 2 = x, y, z): (...,) -> (..., 3, 3)."""
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(angle), torch.zeros_like(angle)
    entries = [zero] * 9
    j, k = (axis + 1) % 3, (axis + 2) % 3  # (axis, j, k) is a cyclic permutation of (0, 1, 2)
    entries[3 * axis + axis] = one
    entries[3 * j + j], entries[3 * k + k] = c, c
    entries[3 * k + j], entries[3 * j + k] = s, -s
    return torch.stack(entries, dim=-1).reshape(*angle.shape, 3, 3)


def rotation_about_y(angle: Tensor) -> Tensor:
    """Rotation about the vertical (Y) axis, used for heading augmentation.

    angle: (...,) radians -> R_Y(angle): (..., 3, 3).
    """
    return _axis_rotation(1, angle)


def euler_to_matrix(angles: Tensor, order: str) -> Tensor:
    """Tait-Bryan angles to matrix, R = R_{order[0]}(a0) @ R_{order[1]}(a1) @ R_{order[2]}(a2).

    angles: (..., 3) radians; order: see the glossary. Returns R: (..., 3, 3).
    """
    axes = _parse_order(order)
    _check_tail(angles, (3,), "angles")
    r0, r1, r2 = (_axis_rotation(axis, angles[..., n]) for n, axis in enumerate(axes))
    return r0 @ r1 @ r2


def matrix_to_euler(m: Tensor, order: str) -> Tensor:
    """Inverse of ``euler_to_matrix``: R: (..., 3, 3) -> angles: (..., 3) radians.

    With R = R_i(a0) R_j(a1) R_k(a2) and s = +1 for cyclic orders (XYZ, YZX, ZXY), -1 otherwise:
    R[i, k] = s sin(a1) and hypot(R[i, i], R[i, j]) = cos(a1), so a1 = atan2 of the two, which
    lies in [-pi/2, pi/2] and, unlike a clamped asin, stays accurate near +-pi/2; the outer
    angles lie in [-pi, pi]. At gimbal lock (cos(a1) ~ 0) only a0 +- a2 is defined: it all goes
    into a0 and a2 = 0, as scipy does. a2 is always solved from R after undoing a0, so the
    angles re-compose to R near the lock too. atan2 and hypot are NaN-free for finite input.
    """
    i, j, k = _parse_order(order)
    _check_tail(m, (3, 3), "m")
    s = 1.0 if (j - i) % 3 == 1 else -1.0
    cos_a1 = torch.hypot(m[..., i, i], m[..., i, j])
    a1 = torch.atan2(s * m[..., i, k], cos_a1)
    # Generic: column k of R is cos(a1) R_i(a0) e_k + (a multiple of e_i). Locked: column j of
    # R_i(a0) R_j(+-pi/2) is R_i(a0) e_j.
    locked = cos_a1 < 16 * torch.finfo(m.dtype).eps
    a0_generic = torch.atan2(-s * m[..., j, k], m[..., k, k])
    a0 = torch.where(locked, torch.atan2(s * m[..., k, j], m[..., j, j]), a0_generic)
    # Row j of R_i(a0)^T @ R = R_j(a1) @ R_k(a2) equals row j of R_k(a2).
    c0, s0 = torch.cos(a0), s * torch.sin(a0)
    row_j = c0[..., None] * m[..., j, :] + s0[..., None] * m[..., k, :]
    a2 = torch.atan2(s * row_j[..., i], row_j[..., j])
    return torch.stack([a0, a1, a2], dim=-1)


def matrix_to_6d(m: Tensor) -> Tensor:
    """R: (..., 3, 3) -> d6: (..., 6), the first two columns of R concatenated."""
    _check_tail(m, (3, 3), "m")
    return torch.cat([m[..., :, 0], m[..., :, 1]], dim=-1)


def _scale_to_unit_max(v: Tensor) -> Tensor:
    """Divide each vector (last dim) by its largest |component|, so squares cannot overflow.

    The scale is detached: every caller feeds a scale-invariant map, whose gradient along v is
    zero (Euler's theorem), so detaching changes neither the value nor the gradient.
    """
    tiny = torch.finfo(v.dtype).tiny
    scale = v.detach().abs().amax(dim=-1, keepdim=True).clamp_min(tiny)
    return v / scale


def _safe_norm(v: Tensor, floor: float) -> Tensor:
    """|v| along the last dim, (..., 1), clamped below at ``floor`` (finite gradient at 0)."""
    return torch.sqrt((v * v).sum(dim=-1, keepdim=True).clamp_min(floor * floor))


def _any_perpendicular(b1: Tensor) -> Tensor:
    """A unit vector perpendicular to unit b1, (..., 3); e_y for b1 = e_x."""
    use_y = b1[..., 1:2].abs() < 0.7  # otherwise |b1_z| < 0.72, so e_z is well separated
    e_y, e_z = b1.new_tensor([0.0, 1.0, 0.0]), b1.new_tensor([0.0, 0.0, 1.0])
    h = torch.where(use_y, e_y, e_z)
    u = h - (b1 * h).sum(dim=-1, keepdim=True) * b1
    return u / _safe_norm(u, 0.5)


def sixd_to_matrix(d6: Tensor) -> Tensor:
    """d6: (..., 6) -> R: (..., 3, 3) by Gram-Schmidt (Zhou et al. 2019, Sec. B).

    b1 = a1 / |a1|, b2 = normalise(a2 - (b1 . a2) b1), b3 = b1 x b2, stacked as the columns of R.
    Safe for any finite input, value and gradient: each vector is pre-scaled by its largest
    component, a zero a1 falls back to b1 = e_x, and an a2 parallel to b1 (or zero) falls back to
    a fixed perpendicular, so all zeros give the identity. Both branches of every ``where`` have
    finite derivatives, so backprop through a degenerate input is NaN-free.
    """
    _check_tail(d6, (6,), "d6")
    eps = torch.finfo(d6.dtype).eps
    a1, a2 = _scale_to_unit_max(d6[..., :3]), _scale_to_unit_max(d6[..., 3:])
    # Scaled, a non-zero vector has norm in [1, sqrt(3)]; only zero or subnormal ones fall below.
    n1 = _safe_norm(a1, 0.5)
    e_x = a1.new_tensor([1.0, 0.0, 0.0])
    b1 = torch.where(n1 > 0.5, a1 / n1, e_x)
    u = a2 - (b1 * a2).sum(dim=-1, keepdim=True) * b1
    u = u - (b1 * u).sum(dim=-1, keepdim=True) * b1  # second pass: orthogonal to working precision
    floor = 64 * eps
    n2 = _safe_norm(u, floor)
    b2 = torch.where(n2 > floor, u / n2, _any_perpendicular(b1))
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def _unit_quat(q: Tensor) -> Tensor:
    """Normalise q: (..., 4); the zero quaternion maps to the identity (1, 0, 0, 0)."""
    q = _scale_to_unit_max(q)
    n = _safe_norm(q, 0.5)  # a non-zero scaled q has norm in [1, 2]
    identity = q.new_tensor([1.0, 0.0, 0.0, 0.0])
    return torch.where(n > 0.5, q / n, identity)


def quat_to_matrix(q: Tensor) -> Tensor:
    """q: (..., 4) (w, x, y, z), normalised first (zero -> identity) -> R: (..., 3, 3)."""
    _check_tail(q, (4,), "q")
    w, x, y, z = _unit_quat(q).unbind(dim=-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(*q.shape[:-1], 3, 3)


def matrix_to_quat(m: Tensor) -> Tensor:
    """R: (..., 3, 3) -> unit q: (..., 4) (w, x, y, z) with w >= 0.

    Shepperd (1978): 4w^2 = 1 + tr R and 4x^2 = 1 + R00 - R11 - R22 (likewise y, z); the largest
    of the four is >= 1, so dividing the off-diagonal sums and differences by it is always well
    conditioned, including near 180 degrees where w -> 0.
    """
    _check_tail(m, (3, 3), "m")
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    sq = torch.stack(
        [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22],
        dim=-1,
    )  # (..., 4): 4w^2, 4x^2, 4y^2, 4z^2
    wx, wy, wz = m21 - m12, m02 - m20, m10 - m01  # 4wx, 4wy, 4wz
    xy, xz, yz = m10 + m01, m02 + m20, m12 + m21  # 4xy, 4xz, 4yz
    candidates = torch.stack(
        [
            torch.stack([sq[..., 0], wx, wy, wz], dim=-1),
            torch.stack([wx, sq[..., 1], xy, xz], dim=-1),
            torch.stack([wy, xy, sq[..., 2], yz], dim=-1),
            torch.stack([wz, xz, yz, sq[..., 3]], dim=-1),
        ],
        dim=-2,
    )  # (..., 4, 4): row n is 4 * q_n * q
    best = sq.argmax(dim=-1, keepdim=True)  # (..., 1)
    q = torch.take_along_dim(candidates, best[..., None], dim=-2).squeeze(-2)  # (..., 4)
    q = q / _safe_norm(q, 0.5)  # component `best` alone is >= 1, so the norm is too
    return torch.where(q[..., :1] < 0, -q, q)


def quat_multiply(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product a * b: (..., 4), (..., 4) -> (..., 4); R(a * b) = R(a) @ R(b)."""
    _check_tail(a, (4,), "a")
    _check_tail(b, (4,), "b")
    a, b = torch.broadcast_tensors(a, b)
    wa, va = a[..., :1], a[..., 1:]
    wb, vb = b[..., :1], b[..., 1:]
    w = wa * wb - (va * vb).sum(dim=-1, keepdim=True)
    v = wa * vb + wb * va + torch.cross(va, vb, dim=-1)
    return torch.cat([w, v], dim=-1)


def quat_conjugate(q: Tensor) -> Tensor:
    """(w, x, y, z) -> (w, -x, -y, -z): (..., 4); the inverse rotation for a unit q."""
    _check_tail(q, (4,), "q")
    return torch.cat([q[..., :1], -q[..., 1:]], dim=-1)


def quat_rotate(q: Tensor, v: Tensor) -> Tensor:
    """Rotate vectors: q (..., 4), v (..., 3) -> R(q) @ v: (..., 3), leading dims broadcast.

    q is normalised first (zero -> identity), matching ``quat_to_matrix``. Uses
    t = 2 u x v, v' = v + w t + u x t with q = (w, u).
    """
    _check_tail(q, (4,), "q")
    _check_tail(v, (3,), "v")
    lead = torch.broadcast_shapes(q.shape[:-1], v.shape[:-1])
    q, v = _unit_quat(q).expand(*lead, 4), v.expand(*lead, 3)
    w, u = q[..., :1], q[..., 1:]
    t = 2 * torch.cross(u, v, dim=-1)
    return v + w * t + torch.cross(u, t, dim=-1)


def _skew(r: Tensor) -> Tensor:
    """Cross-product matrix [r]_x with [r]_x @ v = r x v: (..., 3) -> (..., 3, 3)."""
    x, y, z = r.unbind(dim=-1)
    zero = torch.zeros_like(x)
    rows = [zero, -z, y, z, zero, -x, -y, x, zero]
    return torch.stack(rows, dim=-1).reshape(*r.shape[:-1], 3, 3)


def axis_angle_to_matrix(axis_angle: Tensor) -> Tensor:
    """Rotation vector r: (..., 3) -> R: (..., 3, 3) by Rodrigues' formula.

    R = I + A K + B K^2 with K = [r]_x, t = |r|, A = sin(t) / t, B = (1 - cos t) / t^2
    = 2 sin^2(t / 2) / t^2 (the latter form has no cancellation). Below t^2 = eps the Taylor
    terms A = 1 - t^2/6, B = 1/2 - t^2/24 are exact to working precision, and the
    large-angle branch never sees t = 0, so value and gradient are finite at r = 0.
    """
    _check_tail(axis_angle, (3,), "axis_angle")
    t2 = (axis_angle * axis_angle).sum(dim=-1)[..., None, None]  # (..., 1, 1)
    small = t2 < torch.finfo(axis_angle.dtype).eps
    t = torch.sqrt(torch.where(small, torch.ones_like(t2), t2))
    a = torch.where(small, 1 - t2 / 6, torch.sin(t) / t)
    b = torch.where(small, 0.5 - t2 / 24, 2 * torch.sin(t / 2) ** 2 / (t * t))
    k = _skew(axis_angle)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device)
    return eye + a * k + b * (k @ k)
