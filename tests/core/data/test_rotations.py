"""Tests for tedi_core.data.rotations, with scipy.spatial.transform.Rotation as the independent
oracle.

scipy quaternions are scalar-LAST (x, y, z, w); ours are scalar-first (w, x, y, z). Upper-case
scipy Euler sequences are intrinsic, which is the BVH convention R = R0 @ R1 @ R2.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from torch import Tensor

from tedi_core.data.rotations import (
    EULER_ORDERS,
    axis_angle_to_matrix,
    euler_to_matrix,
    matrix_to_6d,
    matrix_to_euler,
    matrix_to_quat,
    quat_conjugate,
    quat_multiply,
    quat_rotate,
    quat_to_matrix,
    rotation_about_y,
    sixd_to_matrix,
)

ATOL = 1e-5
N = 256


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def t64(x: np.ndarray) -> Tensor:
    return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float64))


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def assert_same_quat_up_to_sign(q: np.ndarray, ref: np.ndarray) -> None:
    sign = np.sign(np.sum(q * ref, axis=-1, keepdims=True))
    np.testing.assert_allclose(q, sign * ref, atol=ATOL)


def assert_orthonormal(m: Tensor, atol: float = ATOL) -> None:
    assert torch.isfinite(m).all()
    eye = torch.eye(3, dtype=m.dtype).expand_as(m)
    torch.testing.assert_close(m.transpose(-1, -2) @ m, eye, atol=atol, rtol=0)
    det = torch.linalg.det(m)
    torch.testing.assert_close(det, torch.ones_like(det), atol=atol, rtol=0)


def random_rotations(rng: np.random.Generator, n: int = N) -> Rotation:
    return Rotation.random(n, random_state=rng)


def near_half_turns(rng: np.random.Generator) -> Rotation:
    """Rotations at and just below 180 degrees about random and basis axes."""
    axes = rng.normal(size=(30, 3))
    axes = np.concatenate([axes / np.linalg.norm(axes, axis=-1, keepdims=True), np.eye(3)])
    angles = np.array([np.pi, np.pi - 1e-7, np.pi - 1e-4, np.pi - 1e-2])
    return Rotation.from_rotvec((axes[:, None, :] * angles[None, :, None]).reshape(-1, 3))


# --- Euler angles -------------------------------------------------------------------------------


@pytest.mark.parametrize("order", EULER_ORDERS)
def test_euler_to_matrix_matches_scipy_intrinsic(order: str, rng: np.random.Generator) -> None:
    angles = rng.uniform(-np.pi, np.pi, size=(N, 3))
    ref = Rotation.from_euler(order.upper(), angles).as_matrix()
    np.testing.assert_allclose(euler_to_matrix(t64(angles), order).numpy(), ref, atol=ATOL)


def test_euler_to_matrix_is_bvh_channel_product() -> None:
    """ "Zrotation Xrotation Yrotation" -> R = Rz @ Rx @ Ry, angles in that channel order."""
    z, x, y = 0.3, -1.1, 2.0
    rz = Rotation.from_euler("z", z).as_matrix()
    rx = Rotation.from_euler("x", x).as_matrix()
    ry = Rotation.from_euler("y", y).as_matrix()
    got = euler_to_matrix(torch.tensor([z, x, y], dtype=torch.float64), "ZXY").numpy()
    np.testing.assert_allclose(got, rz @ rx @ ry, atol=1e-12)


def test_euler_order_is_case_insensitive(rng: np.random.Generator) -> None:
    angles = t64(rng.uniform(-np.pi, np.pi, size=(8, 3)))
    torch.testing.assert_close(euler_to_matrix(angles, "zxy"), euler_to_matrix(angles, "ZXY"))
    m = euler_to_matrix(angles, "ZXY")
    torch.testing.assert_close(matrix_to_euler(m, "zXy"), matrix_to_euler(m, "ZXY"))


@pytest.mark.parametrize("order", ["XYX", "XY", "XYZW", "", "ABC", "zyz"])
def test_invalid_euler_order_raises(order: str) -> None:
    angles = torch.zeros(3)
    with pytest.raises(ValueError, match="Euler order"):
        euler_to_matrix(angles, order)
    with pytest.raises(ValueError, match="Euler order"):
        matrix_to_euler(torch.eye(3), order)


@pytest.mark.parametrize("order", EULER_ORDERS)
def test_matrix_to_euler_recovers_principal_angles(order: str, rng: np.random.Generator) -> None:
    """Outer angles in (-pi, pi), middle in (-pi/2, pi/2) come back unchanged (and match scipy)."""
    angles = rng.uniform(-np.pi + 1e-3, np.pi - 1e-3, size=(N, 3))
    angles[:, 1] = rng.uniform(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3, size=N)
    got = matrix_to_euler(euler_to_matrix(t64(angles), order), order).numpy()
    np.testing.assert_allclose(got, angles, atol=ATOL)
    ref = Rotation.from_euler(order, angles).as_euler(order)
    np.testing.assert_allclose(got, ref, atol=ATOL)


@pytest.mark.parametrize("order", EULER_ORDERS)
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_matrix_to_euler_round_trip_including_gimbal_lock(
    order: str, dtype: torch.dtype, rng: np.random.Generator
) -> None:
    generic = rng.uniform(-np.pi, np.pi, size=(N, 3))
    lock = rng.uniform(-np.pi, np.pi, size=(4 * 16, 3))
    lock[:, 1] = np.repeat([np.pi / 2, -np.pi / 2, np.pi / 2 - 1e-7, -np.pi / 2 + 1e-9], 16)
    angles = torch.from_numpy(np.concatenate([generic, lock])).to(dtype)
    m = euler_to_matrix(angles, order)
    back = matrix_to_euler(m, order)
    assert back.dtype == dtype
    assert torch.isfinite(back).all()
    assert (back[:, 1].abs() <= np.pi / 2 + 1e-6).all()
    torch.testing.assert_close(euler_to_matrix(back, order), m, atol=ATOL, rtol=0)


@pytest.mark.parametrize("order", EULER_ORDERS)
@pytest.mark.parametrize("middle", [np.pi / 2, -np.pi / 2])
def test_matrix_to_euler_at_gimbal_lock_puts_the_free_angle_in_a0(
    order: str, middle: float, rng: np.random.Generator
) -> None:
    angles = rng.uniform(-np.pi / 2, np.pi / 2, size=(32, 3))
    angles[:, 1] = middle
    back = matrix_to_euler(euler_to_matrix(t64(angles), order), order).numpy()
    np.testing.assert_allclose(back[:, 1], middle, atol=ATOL)
    np.testing.assert_allclose(back[:, 2], 0.0, atol=ATOL)
    # Only a0 + a2 (cyclic, middle = +pi/2) or a0 - a2 is defined; it moves into a0 alone.
    cyclic = order in ("XYZ", "YZX", "ZXY")
    sign = 1.0 if cyclic == (middle > 0) else -1.0
    np.testing.assert_allclose(back[:, 0], angles[:, 0] + sign * angles[:, 2], atol=ATOL)


@pytest.mark.parametrize("order", EULER_ORDERS)
def test_matrix_to_euler_is_nan_free_on_non_rotations(order: str, rng: np.random.Generator) -> None:
    m = torch.cat([t64(rng.normal(size=(32, 3, 3))), torch.zeros(1, 3, 3, dtype=torch.float64)])
    assert torch.isfinite(matrix_to_euler(m, order)).all()


# --- quaternions --------------------------------------------------------------------------------


def test_quat_to_matrix_matches_scipy(rng: np.random.Generator) -> None:
    rot = random_rotations(rng)
    q = xyzw_to_wxyz(rot.as_quat())
    np.testing.assert_allclose(quat_to_matrix(t64(q)).numpy(), rot.as_matrix(), atol=ATOL)
    half = near_half_turns(rng)
    q_half = xyzw_to_wxyz(half.as_quat())
    np.testing.assert_allclose(quat_to_matrix(t64(q_half)).numpy(), half.as_matrix(), atol=ATOL)


def test_quat_to_matrix_normalises_and_maps_zero_to_identity(rng: np.random.Generator) -> None:
    q = rng.normal(size=(N, 4)) * rng.uniform(0.01, 100.0, size=(N, 1))
    ref = Rotation.from_quat(wxyz_to_xyzw(q)).as_matrix()  # scipy normalises too
    np.testing.assert_allclose(quat_to_matrix(t64(q)).numpy(), ref, atol=ATOL)
    torch.testing.assert_close(quat_to_matrix(torch.zeros(4)), torch.eye(3))


def test_matrix_to_quat_matches_scipy_including_half_turns(rng: np.random.Generator) -> None:
    for rot in (random_rotations(rng), near_half_turns(rng)):
        q = matrix_to_quat(t64(rot.as_matrix())).numpy()
        assert (q[:, 0] >= 0).all()
        np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
        assert_same_quat_up_to_sign(q, xyzw_to_wxyz(rot.as_quat()))


def test_quat_matrix_round_trip(rng: np.random.Generator) -> None:
    rot = random_rotations(rng) * near_half_turns(rng)[:1]
    m = t64(rot.as_matrix())
    torch.testing.assert_close(quat_to_matrix(matrix_to_quat(m)), m, atol=ATOL, rtol=0)


def test_matrix_to_quat_is_nan_free_on_non_rotations(rng: np.random.Generator) -> None:
    m = torch.cat([t64(rng.normal(size=(32, 3, 3))), torch.zeros(1, 3, 3, dtype=torch.float64)])
    q = matrix_to_quat(m)
    assert torch.isfinite(q).all()
    torch.testing.assert_close(q.norm(dim=-1), torch.ones(33, dtype=torch.float64))


def test_quat_multiply_matches_scipy_composition(rng: np.random.Generator) -> None:
    ra, rb = random_rotations(rng), random_rotations(rng)
    qa, qb = t64(xyzw_to_wxyz(ra.as_quat())), t64(xyzw_to_wxyz(rb.as_quat()))
    ab = quat_multiply(qa, qb)
    assert_same_quat_up_to_sign(ab.numpy(), xyzw_to_wxyz((ra * rb).as_quat()))
    torch.testing.assert_close(
        quat_to_matrix(ab), quat_to_matrix(qa) @ quat_to_matrix(qb), atol=ATOL, rtol=0
    )


def test_quat_conjugate_is_inverse(rng: np.random.Generator) -> None:
    rot = random_rotations(rng)
    q = t64(xyzw_to_wxyz(rot.as_quat()))
    identity = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64).expand_as(q)
    torch.testing.assert_close(quat_multiply(q, quat_conjugate(q)), identity)
    torch.testing.assert_close(quat_to_matrix(quat_conjugate(q)), quat_to_matrix(q).mT)


def test_quat_rotate_matches_scipy_apply(rng: np.random.Generator) -> None:
    rot = random_rotations(rng)
    v = rng.normal(size=(N, 3))
    got = quat_rotate(t64(xyzw_to_wxyz(rot.as_quat())), t64(v)).numpy()
    np.testing.assert_allclose(got, rot.apply(v), atol=ATOL)


def test_quat_rotate_broadcasts_one_quat_over_many_vectors(rng: np.random.Generator) -> None:
    q = t64(rng.normal(size=(4,)))
    v = t64(rng.normal(size=(5, 7, 3)))
    expected = (quat_to_matrix(q) @ v[..., None])[..., 0]
    torch.testing.assert_close(quat_rotate(q, v), expected)


# --- axis-angle and the vertical rotation -------------------------------------------------------


def test_axis_angle_matches_scipy_rotvec(rng: np.random.Generator) -> None:
    axes = rng.normal(size=(N, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, 2 * np.pi, N - 5), [0.0, 1e-12, 1e-8, 1e-4, np.pi]])
    rotvec = axes * angles[:, None]
    got = axis_angle_to_matrix(t64(rotvec)).numpy()
    np.testing.assert_allclose(got, Rotation.from_rotvec(rotvec).as_matrix(), atol=ATOL)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_axis_angle_is_safe_at_zero(dtype: torch.dtype) -> None:
    r = torch.zeros(2, 3, dtype=dtype, requires_grad=True)
    m = axis_angle_to_matrix(r)
    torch.testing.assert_close(m.detach(), torch.eye(3, dtype=dtype).expand(2, 3, 3))
    (m * torch.arange(9, dtype=dtype).reshape(3, 3)).sum().backward()
    assert r.grad is not None and torch.isfinite(r.grad).all()


def test_axis_angle_gradient_matches_finite_differences(rng: np.random.Generator) -> None:
    scales = np.array([1e-9, 1e-5, 1e-3, 1.0, 3.0, 6.0])[:, None]
    r = t64(rng.normal(size=(6, 3)) * scales).requires_grad_(True)
    assert torch.autograd.gradcheck(axis_angle_to_matrix, (r,))


def test_rotation_about_y_matches_scipy_and_keeps_vertical(rng: np.random.Generator) -> None:
    angle = rng.uniform(-np.pi, np.pi, size=N)
    m = rotation_about_y(t64(angle))
    np.testing.assert_allclose(
        m.numpy(), Rotation.from_euler("y", angle[:, None]).as_matrix(), atol=ATOL
    )
    up = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    torch.testing.assert_close(m @ up, up.expand(N, 3))


# --- 6D -----------------------------------------------------------------------------------------


def test_6d_round_trip_is_identity(rng: np.random.Generator) -> None:
    m = t64(random_rotations(rng).as_matrix())
    d6 = matrix_to_6d(m)
    torch.testing.assert_close(d6[..., :3], m[..., :, 0])
    torch.testing.assert_close(d6[..., 3:], m[..., :, 1])
    torch.testing.assert_close(sixd_to_matrix(d6), m, atol=ATOL, rtol=0)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_sixd_to_matrix_is_gram_schmidt_of_random_input(
    dtype: torch.dtype, rng: np.random.Generator
) -> None:
    d6 = torch.from_numpy(rng.normal(size=(N, 6))).to(dtype)
    m = sixd_to_matrix(d6)
    assert_orthonormal(m)
    a1, a2 = d6[..., :3], d6[..., 3:]
    torch.testing.assert_close(m[..., :, 0], a1 / a1.norm(dim=-1, keepdim=True))
    # b2 lies in span(a1, a2) on a2's side of a1: it is perpendicular to a1 x a2 and b2 . a2 > 0.
    normal = torch.cross(a1, a2, dim=-1)
    dots = (m[..., :, 1] * normal).sum(-1) / normal.norm(dim=-1)
    torch.testing.assert_close(dots, torch.zeros_like(dots), atol=ATOL, rtol=0)
    assert ((m[..., :, 1] * a2).sum(-1) > 0).all()


def test_sixd_to_matrix_gradient_matches_finite_differences(rng: np.random.Generator) -> None:
    d6 = t64(rng.normal(size=(16, 6))).requires_grad_(True)
    assert torch.autograd.gradcheck(sixd_to_matrix, (d6,))


def degenerate_6d(dtype: torch.dtype) -> Tensor:
    v = [0.3, -1.2, 0.7]
    rows = [
        [0.0] * 6,  # all zeros
        v + v,  # identical columns
        v + [-2 * x for x in v],  # anti-parallel columns
        [0.0, 1.0, 0.0, 0.0, 5.0, 0.0],  # parallel to e_y, where the fallback switches axis
        [0.0, 0.0, 0.0, *v],  # first column zero
        [*v, 0.0, 0.0, 0.0],  # second column zero
        [1e30, -2e30, 3e30, 1e-30, 0.0, -1e-30],  # huge and tiny magnitudes
    ]
    return torch.tensor(rows, dtype=dtype)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_sixd_to_matrix_degenerate_inputs_give_rotations(dtype: torch.dtype) -> None:
    m = sixd_to_matrix(degenerate_6d(dtype))
    assert m.dtype == dtype
    assert_orthonormal(m)
    torch.testing.assert_close(m[0], torch.eye(3, dtype=dtype))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_sixd_to_matrix_gradients_are_finite_on_degenerate_inputs(dtype: torch.dtype) -> None:
    d6 = degenerate_6d(dtype)[:-1].requires_grad_(True)
    weights = torch.arange(9, dtype=dtype).reshape(3, 3)
    (sixd_to_matrix(d6) * weights).sum().backward()
    assert d6.grad is not None and torch.isfinite(d6.grad).all()


# --- shapes, dtypes, validation -----------------------------------------------------------------

LEAD = (2, 5, 7)


SHAPED_CASES = [
    pytest.param(lambda x: euler_to_matrix(x, "ZXY"), (3,), (3, 3), id="euler_to_matrix"),
    pytest.param(lambda x: matrix_to_euler(x, "YXZ"), (3, 3), (3,), id="matrix_to_euler"),
    pytest.param(matrix_to_6d, (3, 3), (6,), id="matrix_to_6d"),
    pytest.param(sixd_to_matrix, (6,), (3, 3), id="sixd_to_matrix"),
    pytest.param(quat_to_matrix, (4,), (3, 3), id="quat_to_matrix"),
    pytest.param(matrix_to_quat, (3, 3), (4,), id="matrix_to_quat"),
    pytest.param(quat_conjugate, (4,), (4,), id="quat_conjugate"),
    pytest.param(lambda x: quat_multiply(x, x), (4,), (4,), id="quat_multiply"),
    pytest.param(lambda x: quat_rotate(x, x[..., 1:]), (4,), (3,), id="quat_rotate"),
    pytest.param(axis_angle_to_matrix, (3,), (3, 3), id="axis_angle_to_matrix"),
    pytest.param(rotation_about_y, (), (3, 3), id="rotation_about_y"),
]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize(("fn", "tail_in", "tail_out"), SHAPED_CASES)
def test_leading_dims_broadcast_and_dtype_is_kept(
    fn: Callable[[Tensor], Tensor],
    tail_in: tuple[int, ...],
    tail_out: tuple[int, ...],
    dtype: torch.dtype,
) -> None:
    x = torch.randn(*LEAD, *tail_in, generator=torch.Generator().manual_seed(0), dtype=dtype)
    out = fn(x)
    assert out.shape == (*LEAD, *tail_out)
    assert out.dtype == dtype
    assert torch.isfinite(out).all()
    # Each leading element is computed independently of the others.
    torch.testing.assert_close(out[1, 3], fn(x[1, 3]))


def test_quat_multiply_broadcasts_leading_dims(rng: np.random.Generator) -> None:
    a, b = t64(rng.normal(size=(5, 1, 4))), t64(rng.normal(size=(1, 7, 4)))
    out = quat_multiply(a, b)
    assert out.shape == (5, 7, 4)
    torch.testing.assert_close(out[2, 3], quat_multiply(a[2, 0], b[0, 3]))


@pytest.mark.parametrize(
    ("fn", "bad"),
    [
        (lambda x: euler_to_matrix(x, "XYZ"), torch.zeros(4)),
        (lambda x: matrix_to_euler(x, "XYZ"), torch.zeros(3, 4)),
        (matrix_to_6d, torch.zeros(3)),
        (sixd_to_matrix, torch.zeros(2, 3)),
        (quat_to_matrix, torch.zeros(3)),
        (matrix_to_quat, torch.zeros(4, 4)),
        (axis_angle_to_matrix, torch.zeros(4)),
    ],
)
def test_wrong_trailing_shape_raises(fn: Callable[[Tensor], Tensor], bad: Tensor) -> None:
    with pytest.raises(ValueError, match="must have shape"):
        fn(bad)
