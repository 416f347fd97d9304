"""The cosine noise schedule and the per-frame DDPM posterior used by TEDi.

A plain object: it holds tables, never a network. The sampler passes the network's x0 prediction
into `NoiseSchedule.step`; the network (unet.py) knows nothing of diffusion.

Symbols (Ho et al. 2020, "DDPM"; Nichol & Dhariwal 2021, "Improved DDPM"; TEDi paper Sec. 3):

    T             num_levels          number of noise levels; a level is an int in [0, T)
    t = -1        CLEAN               the clean level: alpha_bar_{-1} = 1 (only ever a target)
    beta_t        betas[t]            variance added going from level t-1 to level t
    alpha_t       alphas[t]           1 - beta_t
    alpha_bar_t   alphas_cumprod[t]   prod_{i<=t} alpha_i, so level 0 carries one beta of noise
    x_0 (m_0)     x0                  the clean window, (B, C, K)
    x_t (m_t)     x_a, x_b            the noisy window, frame k at level t[n, k]
    alpha_{a|b}   alpha_ab            alpha_bar_a / alpha_bar_b: signal kept going from b up to a
    beta_{a|b}    beta_ab             1 - alpha_{a|b}: variance added going from b up to a
    mu~, beta~    Posterior           mean and variance of q(x_b | x_a, x_0), for b < a

TEDi gives every frame its own level (paper Eqs. 2-3): levels are (B, K), entry [n, k] the level
of frame k of window n, and every formula below is applied frame by frame.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["CLEAN", "NoiseSchedule", "Posterior", "staircase"]

CLEAN = -1  # the level of a clean frame (alpha_bar = 1); valid as a posterior target only


@dataclass(frozen=True)
class Posterior:
    """q(x_b | x_a, x_0), a Gaussian with per-frame variance."""

    mean: Tensor  # (B, C, K): mu~
    variance: Tensor  # (B or 1, 1, K): beta~, shared by the C channels of a frame


def _cosine_betas(num_levels: int, s: float, max_beta: float) -> Tensor:
    """Betas (T,) in float64 of the cosine schedule (Improved DDPM Eq. 17), clipped at max_beta."""
    t = torch.arange(num_levels + 1, dtype=torch.float64) / num_levels
    f = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2  # alpha_bar(t) up to the factor f(0)
    return (1 - f[1:] / f[:-1]).clamp(max=max_beta)


class NoiseSchedule:
    """Cosine betas and the tables derived from them, as float32 tensors of shape (T,).

    Computed in float64 and cast once. `to(device)` returns a copy on another device; levels
    passed to the methods must live on the schedule's device.
    """

    def __init__(self, num_levels: int, s: float = 0.008, max_beta: float = 0.999) -> None:
        if num_levels < 1:
            raise ValueError(f"num_levels must be at least 1, got {num_levels}")
        if s < 0:
            raise ValueError(f"s must be non-negative, got {s}")
        if not 0 < max_beta < 1:
            raise ValueError(f"max_beta must lie in (0, 1), got {max_beta}")
        self.num_levels = num_levels
        self.s = s
        self.max_beta = max_beta
        betas = _cosine_betas(num_levels, s, max_beta)  # (T,) float64
        alphas_cumprod = torch.cumprod(1 - betas, dim=0)
        self.betas = betas.float()
        self.alphas = (1 - betas).float()
        self.alphas_cumprod = alphas_cumprod.float()
        self.sqrt_alphas_cumprod = alphas_cumprod.sqrt().float()
        self.sqrt_one_minus_alphas_cumprod = (1 - alphas_cumprod).sqrt().float()
        self.log_alphas_cumprod = alphas_cumprod.log().float()
        # The same tables with the clean level -1 prepended, indexed by level + 1. Jumps use
        # log alpha_bar so that beta_{a|b} = -expm1(log alpha_bar_a - log alpha_bar_b) keeps its
        # precision in float32 both for one-level jumps near the clean end and for tiny alpha_bar.
        self._log_abar = torch.cat([torch.zeros(1), self.log_alphas_cumprod])  # (T + 1,)
        self._one_minus_abar = torch.cat([torch.zeros(1), (1 - alphas_cumprod).float()])

    def __repr__(self) -> str:
        return f"NoiseSchedule(num_levels={self.num_levels}, s={self.s}, max_beta={self.max_beta})"

    @property
    def device(self) -> torch.device:
        return self.betas.device

    def to(self, device: torch.device | str) -> NoiseSchedule:
        """A copy whose tables live on `device`."""
        moved = copy.copy(self)
        for name, value in vars(self).items():
            if isinstance(value, Tensor):
                setattr(moved, name, value.to(device))
        return moved

    def q_sample(self, x0: Tensor, levels: Tensor, noise: Tensor) -> Tensor:
        """x_t = sqrt(alpha_bar_t) x_0 + sqrt(1 - alpha_bar_t) noise, frame by frame.

        x0, noise: (B, C, K); levels: (B, K) or (1, K), ints in [0, T). Returns (B, C, K).
        """
        _check_same_shape(x0, x0=x0, noise=noise)
        levels = self._check_levels(levels, "levels", x0, lowest=0)
        signal = self.sqrt_alphas_cumprod[levels].unsqueeze(1)  # (B, 1, K)
        sigma = self.sqrt_one_minus_alphas_cumprod[levels].unsqueeze(1)  # (B, 1, K)
        return signal * x0 + sigma * noise

    def posterior(self, x0: Tensor, x_a: Tensor, a: Tensor, b: Tensor) -> Posterior:
        """q(x_b | x_a, x_0) for a jump of one or more levels, frame by frame.

        The DDPM posterior (DDPM Eqs. 6-7) with alpha_bar_{t-1} -> alpha_bar_b and
        beta_t -> beta_{a|b}:
            mu~   = sqrt(alpha_bar_b) beta_{a|b} / (1 - alpha_bar_a) x_0
                    + sqrt(alpha_{a|b}) (1 - alpha_bar_b) / (1 - alpha_bar_a) x_a
            beta~ = (1 - alpha_bar_b) / (1 - alpha_bar_a) beta_{a|b}
        b = a - 1 is the plain DDPM posterior; b = -1 (CLEAN) gives mean x_0 and variance 0.

        x0, x_a: (B, C, K); a: (B, K) or (1, K) in [0, T); b: same shape as a, in [-1, T) with
        b < a everywhere.
        """
        _check_same_shape(x0, x0=x0, x_a=x_a)
        a = self._check_levels(a, "a", x0, lowest=0)
        b = self._check_levels(b, "b", x0, lowest=CLEAN)
        if a.shape != b.shape:
            raise ValueError(
                f"a and b must have the same shape, got {tuple(a.shape)}, {tuple(b.shape)}"
            )
        if bool((b >= a).any()):
            raise ValueError("every target level b must be below its source level a")
        log_abar_a, log_abar_b = self._log_abar[a + 1], self._log_abar[b + 1]  # (B, K)
        one_minus_abar_a = self._one_minus_abar[a + 1]  # 1 - alpha_bar_a, (B, K)
        ratio = self._one_minus_abar[b + 1] / one_minus_abar_a  # (1 - abar_b) / (1 - abar_a)
        log_alpha_ab = log_abar_a - log_abar_b  # log alpha_{a|b}
        beta_ab = -torch.expm1(log_alpha_ab)  # beta_{a|b}
        coef_x0 = torch.exp(0.5 * log_abar_b) * beta_ab / one_minus_abar_a
        coef_x0 = torch.where(b == CLEAN, 1.0, coef_x0)  # exactly x_0, not 1 - O(eps)
        coef_xa = torch.exp(0.5 * log_alpha_ab) * ratio
        mean = coef_x0.unsqueeze(1) * x0 + coef_xa.unsqueeze(1) * x_a  # (B, C, K)
        return Posterior(mean=mean, variance=(ratio * beta_ab).unsqueeze(1))  # var (B, 1, K)

    def step(self, x0_pred: Tensor, x_a: Tensor, a: Tensor, b: Tensor, noise: Tensor) -> Tensor:
        """Sample x_b ~ q(x_b | x_a, x_0 = x0_pred): mu~ + sqrt(beta~) noise, (B, C, K).

        `noise` (B, C, K) comes from the caller so each stream can draw from its own generator.
        The TEDi update is a = the buffer's staircase, b = a - frames_per_step.
        """
        _check_same_shape(x0_pred, noise=noise)
        post = self.posterior(x0_pred, x_a, a, b)
        return post.mean + post.variance.sqrt() * noise

    def _check_levels(self, levels: Tensor, name: str, x: Tensor, lowest: int) -> Tensor:
        """Validate per-frame levels for a (B, C, K) tensor x; return them as int64."""
        if levels.dtype.is_floating_point or levels.dtype.is_complex or levels.dtype == torch.bool:
            raise ValueError(f"{name} must be an integer tensor, got {levels.dtype}")
        batch, frames = x.shape[0], x.shape[2]
        if levels.dim() != 2 or levels.shape[1] != frames or levels.shape[0] not in (1, batch):
            raise ValueError(
                f"{name} must have shape ({batch}, {frames}) or (1, {frames}) for x of shape "
                f"{tuple(x.shape)}, got {tuple(levels.shape)}"
            )
        if levels.numel() > 0:
            low, high = int(levels.min()), int(levels.max())
            if low < lowest or high >= self.num_levels:
                raise ValueError(
                    f"{name} must lie in [{lowest}, {self.num_levels}), got [{low}, {high}]"
                )
        return levels.long()


def _check_same_shape(reference: Tensor, **tensors: Tensor) -> None:
    """Raise ValueError unless every tensor is (B, C, K) with the reference's shape."""
    for name, t in tensors.items():
        if t.dim() != 3 or t.shape != reference.shape:
            raise ValueError(
                f"{name} must have shape (B, C, K) = {tuple(reference.shape)}, got {tuple(t.shape)}"
            )


def staircase(num_frames: int, frames_per_step: int = 1) -> Tensor:
    """The inference layout of levels over a buffer of K frames, (K,) int64.

    Frame i sits at level s * floor(i / s) + s - 1 (s = frames_per_step): s = 1 gives 0..K-1, the
    paper's monotonic schedule. One forward pass moves every frame down s levels; the first s
    frames then reach -1 (clean) and are popped, and s fresh frames enter at the top.
    """
    if num_frames < 1 or frames_per_step < 1:
        raise ValueError(
            f"num_frames and frames_per_step must be positive, got {num_frames}, {frames_per_step}"
        )
    if num_frames % frames_per_step:
        raise ValueError(
            f"num_frames={num_frames} is not a multiple of frames_per_step={frames_per_step}"
        )
    i = torch.arange(num_frames)
    return frames_per_step * (i // frames_per_step) + frames_per_step - 1
