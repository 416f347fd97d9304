"""Closed-form invariants of the cosine schedule and the multi-level per-frame posterior."""

from __future__ import annotations

import math

import pytest
import torch

from tedi_core.model.schedule import CLEAN, NoiseSchedule, Posterior, staircase

T = 64


@pytest.fixture(scope="module")
def schedule() -> NoiseSchedule:
    return NoiseSchedule(T)


def reference_betas(num_levels: int, s: float = 0.008, max_beta: float = 0.999) -> list[float]:
    """Improved DDPM Eq. 17 in Python floats (float64), independently of the module."""

    def f(t: float) -> float:
        return math.cos((t / num_levels + s) / (1 + s) * math.pi / 2) ** 2

    return [min(1 - f(i + 1) / f(i), max_beta) for i in range(num_levels)]


def reference_alpha_bars(betas: list[float]) -> list[float]:
    """alpha_bar_t for t = -1, 0, ..., T-1 (index t + 1), float64."""
    out = [1.0]
    for beta in betas:
        out.append(out[-1] * (1 - beta))
    return out


def ddpm_step(abar: list[float], betas: list[float], t: int) -> tuple[float, float, float]:
    """(coef_x0, coef_xt, variance) of q(x_{t-1} | x_t, x_0) as in DDPM Eqs. 6-7, float64."""
    abar_t, abar_prev = abar[t + 1], abar[t]
    beta = betas[t]
    coef_x0 = math.sqrt(abar_prev) * beta / (1 - abar_t)
    coef_xt = math.sqrt(1 - beta) * (1 - abar_prev) / (1 - abar_t)
    return coef_x0, coef_xt, beta * (1 - abar_prev) / (1 - abar_t)


def composed(abar: list[float], betas: list[float], a: int, b: int) -> tuple[float, float, float]:
    """q(x_b | x_a, x_0) by chaining single DDPM steps a -> a-1 -> ... -> b.

    x_{t-1} = m x_0 + n x_t + sqrt(v) e, with x_t = A x_0 + B x_a + (noise of variance V), gives
    A' = m + n A, B' = n B, V' = n^2 V + v: exact marginalisation of linear-Gaussian steps.
    """
    coef_x0, coef_xa, var = 0.0, 1.0, 0.0
    for t in range(a, b, -1):
        m, n, v = ddpm_step(abar, betas, t)
        coef_x0, coef_xa, var = m + n * coef_x0, n * coef_xa, n * n * var + v
    return coef_x0, coef_xa, var


def coefficients(
    schedule: NoiseSchedule, a: torch.Tensor, b: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Read the posterior's coefficients on x_0 and x_a, and its variance, per frame (B, K)."""
    shape = (a.shape[0], 1, a.shape[1])
    ones, zeros = torch.ones(shape), torch.zeros(shape)
    on_x0 = schedule.posterior(ones, zeros, a, b)
    on_xa = schedule.posterior(zeros, ones, a, b)
    return on_x0.mean[:, 0], on_xa.mean[:, 0], on_x0.variance[:, 0]


def test_betas_match_float64_reference_and_are_clipped(schedule: NoiseSchedule) -> None:
    betas = reference_betas(T)
    assert schedule.betas.dtype == torch.float32
    torch.testing.assert_close(schedule.betas, torch.tensor(betas).float(), rtol=1e-6, atol=0)
    # alpha_bar near the top is tiny: a float32 cosine would lose its relative precision there.
    abar = torch.tensor(reference_alpha_bars(betas)[1:], dtype=torch.float64)
    torch.testing.assert_close(schedule.alphas_cumprod.double(), abar, rtol=1e-6, atol=0)
    assert schedule.betas.max().item() == pytest.approx(0.999)
    assert schedule.betas[-1].item() == pytest.approx(0.999)


def test_lower_max_beta_clips_every_level_above_it() -> None:
    clipped = NoiseSchedule(T, max_beta=0.05)
    raw = torch.tensor(reference_betas(T, max_beta=1.0))
    assert torch.all(clipped.betas <= 0.05 + 1e-8)
    assert torch.equal(clipped.betas == torch.tensor(0.05), raw > 0.05)


def test_q_sample_at_level_zero_is_identity_up_to_first_beta(schedule: NoiseSchedule) -> None:
    x0, noise = torch.randn(2, 5, 8), torch.randn(2, 5, 8)
    levels = torch.zeros(2, 8, dtype=torch.long)
    out = schedule.q_sample(x0, levels, noise)
    abar0 = schedule.alphas_cumprod[0]
    expected = abar0.double().sqrt() * x0.double() + (1 - abar0.double()).sqrt() * noise.double()
    torch.testing.assert_close(out.double(), expected, rtol=0, atol=1e-6)
    beta0 = schedule.betas[0].item()
    assert 1 - abar0.item() == pytest.approx(beta0, rel=1e-5)  # the variance is one beta
    assert (
        schedule.q_sample(x0, levels, torch.zeros_like(x0)) - x0
    ).abs().max() <= beta0 * x0.abs().max()
    bound = beta0 * x0.abs() + math.sqrt(beta0) * noise.abs() + 1e-6
    assert torch.all((out - x0).abs() <= bound)


def test_q_sample_uses_each_frames_own_level(schedule: NoiseSchedule) -> None:
    x0, noise = torch.randn(3, 4, 6), torch.randn(3, 4, 6)
    levels = torch.randint(0, T, (3, 6))
    out = schedule.q_sample(x0, levels, noise)
    for n in range(3):
        for k in range(6):
            abar = schedule.alphas_cumprod[levels[n, k]]
            expected = abar.sqrt() * x0[n, :, k] + (1 - abar).sqrt() * noise[n, :, k]
            torch.testing.assert_close(out[n, :, k], expected)


def test_q_sample_broadcasts_one_level_row_over_the_batch(schedule: NoiseSchedule) -> None:
    x0, noise = torch.randn(4, 2, 6), torch.randn(4, 2, 6)
    row = staircase(6)[None]
    assert torch.equal(
        schedule.q_sample(x0, row, noise), schedule.q_sample(x0, row.expand(4, 6), noise)
    )


def test_one_level_jump_is_the_ddpm_posterior(schedule: NoiseSchedule) -> None:
    betas = reference_betas(T)
    abar = reference_alpha_bars(betas)
    a = torch.arange(1, T)[None]  # (1, T-1)
    coef_x0, coef_xa, var = coefficients(schedule, a, a - 1)
    expected = torch.tensor([ddpm_step(abar, betas, t) for t in range(1, T)], dtype=torch.float64)
    torch.testing.assert_close(coef_x0[0].double(), expected[:, 0], rtol=0, atol=1e-6)
    torch.testing.assert_close(coef_xa[0].double(), expected[:, 1], rtol=0, atol=1e-6)
    torch.testing.assert_close(var[0].double(), expected[:, 2], rtol=0, atol=1e-6)


@pytest.mark.parametrize("jump", [1, 2, 4, 7, 31])
def test_multi_level_jump_equals_composed_ddpm_steps(schedule: NoiseSchedule, jump: int) -> None:
    betas = reference_betas(T)
    abar = reference_alpha_bars(betas)
    a = torch.arange(jump - 1, T)[None]  # every source level whose target is >= -1
    b = a - jump
    coef_x0, coef_xa, var = coefficients(schedule, a, b)
    expected = torch.tensor(
        [composed(abar, betas, int(s), int(s) - jump) for s in a[0]], dtype=torch.float64
    )
    torch.testing.assert_close(coef_x0[0].double(), expected[:, 0], rtol=0, atol=1e-5)
    torch.testing.assert_close(coef_xa[0].double(), expected[:, 1], rtol=0, atol=1e-5)
    torch.testing.assert_close(var[0].double(), expected[:, 2], rtol=0, atol=1e-5)


def test_jump_to_clean_returns_x0_with_zero_variance(schedule: NoiseSchedule) -> None:
    x0, x_a, noise = torch.randn(2, 3, 5), torch.randn(2, 3, 5), torch.randn(2, 3, 5)
    a = torch.tensor([[0, 1, 5, 30, T - 1], [3, 0, T - 1, 2, 9]])
    b = torch.full_like(a, CLEAN)
    post = schedule.posterior(x0, x_a, a, b)
    assert isinstance(post, Posterior)
    assert torch.equal(post.mean, x0)
    assert torch.equal(post.variance, torch.zeros(2, 1, 5))
    assert torch.equal(schedule.step(x0, x_a, a, b, noise), x0)


def test_posterior_uses_each_frames_own_jump(schedule: NoiseSchedule) -> None:
    x0, x_a = torch.randn(2, 3, 4), torch.randn(2, 3, 4)
    a = torch.tensor([[5, 9, 63, 1], [40, 2, 7, 0]])
    b = torch.tensor([[4, 1, 30, -1], [39, -1, 3, -1]])
    post = schedule.posterior(x0, x_a, a, b)
    for n in range(2):
        for k in range(4):
            one = schedule.posterior(
                x0[n : n + 1, :, k : k + 1],
                x_a[n : n + 1, :, k : k + 1],
                a[n : n + 1, k : k + 1],
                b[n : n + 1, k : k + 1],
            )
            torch.testing.assert_close(post.mean[n, :, k], one.mean[0, :, 0])
            torch.testing.assert_close(post.variance[n, 0, k], one.variance[0, 0, 0])


def test_step_adds_scaled_caller_noise(schedule: NoiseSchedule) -> None:
    x0, x_a, noise = torch.randn(2, 3, 4), torch.randn(2, 3, 4), torch.randn(2, 3, 4)
    a = staircase(4, 2)[None].expand(2, 4)  # levels (1, 1, 3, 3)
    b = a - 2
    post = schedule.posterior(x0, x_a, a, b)
    torch.testing.assert_close(
        schedule.step(x0, x_a, a, b, noise), post.mean + post.variance.sqrt() * noise
    )


def test_to_returns_a_copy_on_the_device(schedule: NoiseSchedule) -> None:
    moved = schedule.to("cpu")
    assert moved is not schedule
    assert moved.device == torch.device("cpu")
    assert torch.equal(moved.alphas_cumprod, schedule.alphas_cumprod)


@pytest.mark.parametrize(
    ("a", "b", "match"),
    [
        ([[3, 3]], [[3, 1]], "below"),
        ([[3, 3]], [[4, 1]], "below"),
        ([[T, 3]], [[1, 1]], r"a must lie in \[0, 64\)"),
        ([[-1, 3]], [[-1, 1]], r"a must lie in \[0, 64\)"),
        ([[3, 3]], [[-2, 1]], r"b must lie in \[-1, 64\)"),
        ([[3, 3, 3]], [[1, 1, 1]], "shape"),
    ],
)
def test_posterior_rejects_invalid_levels(
    schedule: NoiseSchedule, a: list[list[int]], b: list[list[int]], match: str
) -> None:
    x = torch.zeros(1, 2, 2)
    with pytest.raises(ValueError, match=match):
        schedule.posterior(x, x, torch.tensor(a), torch.tensor(b))


def test_invalid_inputs_raise(schedule: NoiseSchedule) -> None:
    x = torch.zeros(2, 3, 4)
    with pytest.raises(ValueError, match="integer"):
        schedule.q_sample(x, torch.zeros(2, 4), x)
    with pytest.raises(ValueError, match="shape"):
        schedule.q_sample(x, torch.zeros(2, dtype=torch.long), x)  # (B,) is not per-frame
    with pytest.raises(ValueError, match="noise"):
        schedule.q_sample(x, torch.zeros(2, 4, dtype=torch.long), torch.zeros(2, 3, 5))
    with pytest.raises(ValueError, match="0, 64"):
        schedule.q_sample(x, torch.full((2, 4), CLEAN), x)
    with pytest.raises(ValueError, match="num_levels"):
        NoiseSchedule(0)
    with pytest.raises(ValueError, match="max_beta"):
        NoiseSchedule(8, max_beta=1.0)


def test_staircase_layouts() -> None:
    assert staircase(5).tolist() == [0, 1, 2, 3, 4]
    assert staircase(6, 2).tolist() == [1, 1, 3, 3, 5, 5]
    assert staircase(8, 4).tolist() == [3, 3, 3, 3, 7, 7, 7, 7]
    assert staircase(8, 4).dtype == torch.long


@pytest.mark.parametrize("s", [1, 2, 4])
def test_staircase_pops_s_clean_frames_per_pass(s: int) -> None:
    levels = staircase(16, s)
    after = levels - s
    assert after[:s].tolist() == [CLEAN] * s
    # The rest is the staircase of the remaining frames, and s fresh frames enter at the top.
    assert torch.equal(after[s:], levels[:-s])
    assert levels[-1].item() == 15


def test_staircase_requires_a_multiple_of_the_step() -> None:
    with pytest.raises(ValueError, match="multiple"):
        staircase(10, 4)
    with pytest.raises(ValueError, match="positive"):
        staircase(0)
