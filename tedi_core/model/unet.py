"""A 1D U-Net over time: a noisy motion window and its per-frame levels in, the clean window out.

The network knows nothing of diffusion (schedule.py does): `Unet1D(x, levels) -> x0`, with x and
x0 (B, C, K) channel-first and levels (B, K), one noise level per frame. A conditioned network
(num_actions, num_styles > 0) also takes labels (B, 2, K), an action id and a style id per frame
(tedi_core/data/labels.py; id 0 is "no label"): their embeddings are added to the level
embedding before its MLP, so they reach every block through the same FiLM. The label tables
start at zero, so a network warm-started from an unconditioned one computes exactly what that
one did.

For multipliers (1, 2, 4):

    frames  channels   layers
    K       C -> w     input conv
    K       1w         res_blocks x [res (+ attention)]       -> skips
    K/2     2w         res_blocks x [res (+ attention)]       -> skips
    K/4     4w         res_blocks x [res (+ attention)]       -> skips
    K/4     4w         middle: res, attention, res
    K/4     4w         res_blocks x [res on (x, skip) (+ attention)], then upsample, and so on up
    K       1w -> C    norm, SiLU, output conv

Each residual block applies a per-frame FiLM (scale, shift) of the level embedding, pooled over
time to the block's resolution. Convolutions and attention are length-agnostic: any K that is a
positive multiple of 2 ** (len(multipliers) - 1) works, with no positional table tied to K.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, fields
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["LevelConditioning", "Unet1D", "UnetConfig", "sinusoidal_embedding"]


@dataclass(frozen=True)
class UnetConfig:
    """Architecture of Unet1D; saved with the weights as to_dict() plain data."""

    channels: int = 139  # C: feature channels per frame, in and out (3 + 22 * 6 + 4 by default)
    num_levels: int = 96  # T: levels are ints in [0, T); the embedding accepts exactly these
    width: int = 64  # base channel count, at full temporal resolution
    multipliers: tuple[int, ...] = (1, 2, 4)  # width * m channels per resolution; K halves between
    res_blocks: int = 2  # residual blocks per resolution on the way down (the same on the way up)
    attention: tuple[bool, ...] = ()  # self-attention after each block, per resolution; () = none
    heads: int = 4  # attention heads (the middle always has one attention layer)
    level_embed_dim: int = 128  # E: per-frame level embedding size (sinusoid and MLP)
    dropout: float = 0.0  # dropout inside residual blocks
    kernel_size: int = 3  # temporal kernel of the convolutions (odd, keeps the length)
    norm_groups: int = 8  # GroupNorm groups; divides every channel count
    num_actions: int = 0  # action names a conditioned network knows (0: no action input)
    num_styles: int = 0  # style names (0: no style input); both embed id 0 as "no label"

    def __post_init__(self) -> None:
        # Accept lists (from JSON) but store tuples, so the config stays hashable.
        object.__setattr__(self, "multipliers", tuple(self.multipliers))
        object.__setattr__(self, "attention", tuple(bool(a) for a in self.attention))
        for name in ("channels", "num_levels", "width", "res_blocks", "heads", "norm_groups"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.num_actions < 0 or self.num_styles < 0:
            raise ValueError("num_actions and num_styles must be at least 0")
        if not self.multipliers or min(self.multipliers) < 1:
            raise ValueError(f"multipliers must be positive integers, got {self.multipliers}")
        if self.attention and len(self.attention) != len(self.multipliers):
            raise ValueError(
                f"attention needs one flag per multiplier ({len(self.multipliers)}) or none, "
                f"got {self.attention}"
            )
        for ch in self.resolution_channels:
            if ch % self.norm_groups:
                raise ValueError(
                    f"norm_groups={self.norm_groups} must divide every width (got {ch})"
                )
        for ch in {self.resolution_channels[-1], *self._attention_channels()}:
            if ch % self.heads:
                raise ValueError(f"heads={self.heads} must divide attention width {ch}")
        if self.level_embed_dim < 2 or self.level_embed_dim % 2:
            raise ValueError(f"level_embed_dim must be even and >= 2, got {self.level_embed_dim}")
        if not 0 <= self.dropout < 1:
            raise ValueError(f"dropout must lie in [0, 1), got {self.dropout}")
        if self.kernel_size < 1 or self.kernel_size % 2 == 0:
            raise ValueError(f"kernel_size must be odd and positive, got {self.kernel_size}")

    @property
    def conditioned(self) -> bool:
        """Whether the network takes action or style labels."""
        return self.num_actions > 0 or self.num_styles > 0

    @property
    def resolution_channels(self) -> tuple[int, ...]:
        """Channels at each resolution, full resolution first."""
        return tuple(self.width * m for m in self.multipliers)

    @property
    def frames_multiple(self) -> int:
        """K must be a positive multiple of this: one halving per extra resolution."""
        return 2 ** (len(self.multipliers) - 1)

    def _attention_channels(self) -> list[int]:
        return [ch for ch, on in zip(self.resolution_channels, self.attention, strict=False) if on]

    def to_dict(self) -> dict[str, Any]:
        """Plain data (ints, floats, lists) for a checkpoint."""
        return {f.name: _plain(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> UnetConfig:
        """Inverse of to_dict; missing keys take their defaults, unknown keys raise."""
        unknown = set(data) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown UnetConfig fields: {sorted(unknown)}")
        return cls(**data)


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


@dataclass(frozen=True)
class LevelConditioning:
    """Everything the network computes from the levels alone, reusable across calls.

    At inference the staircase never changes: compute `cond = model.embed_levels(levels)` once
    (levels (1, K) serve any number of streams) and call `model(x, cond=cond)` every frame; the
    result is that of `model(x, levels)`. Recompute after the weights change.
    """

    films: tuple[Tensor, ...]  # per residual block (by ResBlock.index): (B or 1, 2 ch, K / 2**r)
    num_frames: int  # K the levels had

    @property
    def batch_size(self) -> int:
        return self.films[0].shape[0]


def sinusoidal_embedding(levels: Tensor, dim: int) -> Tensor:
    """Integer levels (B, K) -> sin/cos features (B, dim, K) (Vaswani et al. 2017)."""
    half = dim // 2
    exponent = torch.arange(half, device=levels.device, dtype=torch.float32) / half
    freqs = torch.exp(-math.log(10000.0) * exponent)  # (half,)
    angles = levels.float()[:, None, :] * freqs[None, :, None]  # (B, half, K)
    return torch.cat([angles.sin(), angles.cos()], dim=1)  # (B, dim, K)


class ResBlock(nn.Module):
    """Norm-SiLU-conv twice, with a per-frame FiLM of the level embedding on the second norm."""

    def __init__(self, c_in: int, c_out: int, resolution: int, config: UnetConfig) -> None:
        super().__init__()
        self.resolution = resolution  # runs at K / 2**resolution frames
        self.index = -1  # position of its FiLM in LevelConditioning.films, set by Unet1D
        pad = config.kernel_size // 2
        self.norm1 = nn.GroupNorm(config.norm_groups, c_in)
        self.conv1 = nn.Conv1d(c_in, c_out, config.kernel_size, padding=pad)
        self.film = nn.Conv1d(config.level_embed_dim, 2 * c_out, 1)  # embedding -> scale, shift
        self.norm2 = nn.GroupNorm(config.norm_groups, c_out)
        self.dropout = nn.Dropout(config.dropout)
        self.conv2 = nn.Conv1d(c_out, c_out, config.kernel_size, padding=pad)
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: Tensor, film: Tensor) -> Tensor:
        """x (B, c_in, K_r), film (B or 1, 2 c_out, K_r) -> (B, c_out, K_r)."""
        h = self.conv1(F.silu(self.norm1(x)))  # (B, c_out, K_r)
        scale, shift = film.chunk(2, dim=1)  # (B or 1, c_out, K_r) each
        h = self.norm2(h) * (1 + scale) + shift
        h = self.conv2(self.dropout(F.silu(h)))
        return self.skip(x) + h


class Attention(nn.Module):
    """Full multi-head self-attention over the frames, residual."""

    def __init__(self, channels: int, config: UnetConfig) -> None:
        super().__init__()
        self.heads = config.heads
        self.norm = nn.GroupNorm(config.norm_groups, channels)
        self.qkv = nn.Conv1d(channels, 3 * channels, 1)
        self.proj = nn.Conv1d(channels, channels, 1)

    def forward(self, x: Tensor) -> Tensor:
        """x (B, ch, K_r) -> (B, ch, K_r)."""
        b, ch, frames = x.shape
        qkv = self.qkv(self.norm(x)).reshape(b, 3, self.heads, ch // self.heads, frames)
        q, k, v = qkv.transpose(-1, -2).unbind(1)  # (B, 3, nh, hs, K) -> 3 x (B, nh, K, hs)
        y = F.scaled_dot_product_attention(q, k, v)  # (B, nh, K, hs)
        y = y.transpose(-1, -2).reshape(b, ch, frames)  # (B, ch, K)
        return x + self.proj(y)


class Layer(nn.Module):
    """A residual block, optionally followed by self-attention."""

    def __init__(self, c_in: int, c_out: int, resolution: int, attend: bool, config: UnetConfig):
        super().__init__()
        self.res = ResBlock(c_in, c_out, resolution, config)
        self.attn = Attention(c_out, config) if attend else nn.Identity()

    def forward(self, x: Tensor, cond: LevelConditioning) -> Tensor:
        return self.attn(self.res(x, cond.films[self.res.index]))


class Stage(nn.Module):
    """The layers at one resolution, then a resampling to the next (Identity at the end).

    Going down, every layer's output is kept as a skip; going up, every layer takes the latest
    skip concatenated to its input, so the two paths pair up in reverse order.
    """

    def __init__(self, layers: list[Layer], resample: nn.Module, up: bool) -> None:
        super().__init__()
        self.layers = nn.ModuleList(layers)
        self.resample = resample
        self.up = up

    def forward(self, h: Tensor, cond: LevelConditioning, skips: list[Tensor]) -> Tensor:
        """h (B, ch_in, K_r) -> (B, ch_r, K_r halved or doubled by the resampling)."""
        for layer in self.layers:
            if self.up:
                h = torch.cat([h, skips.pop()], dim=1)  # (B, ch + ch_skip, K_r)
            h = layer(h, cond)
            if not self.up:
                skips.append(h)
        return self.resample(h)


class Unet1D(nn.Module):
    """x (B, C, K) at per-frame levels (B, K) -> predicted clean window x0 (B, C, K)."""

    def __init__(self, config: UnetConfig) -> None:
        super().__init__()
        self.config = config
        chans, e, n = config.resolution_channels, config.level_embed_dim, len(config.multipliers)
        attend = config.attention or (False,) * n
        # Per-frame level embedding MLP, as 1x1 convs over (B, E, K).
        self.level_mlp = nn.Sequential(nn.Conv1d(e, e, 1), nn.SiLU(), nn.Conv1d(e, e, 1))
        self.label_embeds = nn.ModuleList(
            [
                nn.Embedding(n + 1, e, padding_idx=0)  # row 0, "no label", stays zero
                for n in (config.num_actions, config.num_styles)
                if n
            ]
        )  # action table first; none for an unconditioned network
        for table in self.label_embeds:
            assert isinstance(table, nn.Embedding)
            nn.init.zeros_(table.weight)  # start as the unconditioned network
        self.input = nn.Conv1d(
            config.channels, config.width, config.kernel_size, padding=config.kernel_size // 2
        )
        c, down, up = config.width, [], []
        for r in range(n):
            layers = [
                Layer(c if i == 0 else chans[r], chans[r], r, attend[r], config)
                for i in range(config.res_blocks)
            ]
            c = chans[r]
            halve = nn.Conv1d(c, c, 3, stride=2, padding=1) if r < n - 1 else nn.Identity()
            down.append(Stage(layers, halve, up=False))
        self.down = nn.ModuleList(down)
        self.middle = nn.ModuleList(
            [Layer(c, c, n - 1, True, config), Layer(c, c, n - 1, False, config)]
        )
        for r in reversed(range(n)):
            layers = [
                Layer((c if i == 0 else chans[r]) + chans[r], chans[r], r, attend[r], config)
                for i in range(config.res_blocks)
            ]
            c = chans[r]
            double = _Upsample(c, config.kernel_size) if r > 0 else nn.Identity()
            up.append(Stage(layers, double, up=True))
        self.up = nn.ModuleList(up)
        self.output = nn.Sequential(
            nn.GroupNorm(config.norm_groups, c),
            nn.SiLU(),
            nn.Conv1d(c, config.channels, config.kernel_size, padding=config.kernel_size // 2),
        )
        for i, block in enumerate(self._res_blocks()):
            block.index = i

    def _res_blocks(self) -> Iterator[ResBlock]:
        return (m for m in self.modules() if isinstance(m, ResBlock))

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def check_length(self, num_frames: int) -> None:
        """Raise ValueError unless K = num_frames is a positive multiple of frames_multiple."""
        m = self.config.frames_multiple
        if num_frames < 1:
            raise ValueError(f"K={num_frames} must be positive; use a multiple of {m}")
        if num_frames % m:
            lower = num_frames - num_frames % m
            options = f"{lower} or {lower + m}" if lower else f"{m}"
            raise ValueError(f"K={num_frames} is not a multiple of {m}; use {options}")

    def embed_levels(self, levels: Tensor, labels: Tensor | None = None) -> LevelConditioning:
        """Levels (B, K) in [0, T), and labels (B or 1, 2, K) for a conditioned network (None:
        all "no label") -> the per-block FiLM tensors (see LevelConditioning)."""
        self._check_levels(levels)
        self.check_length(levels.shape[1])
        e = sinusoidal_embedding(levels, self.config.level_embed_dim)  # (B, E, K)
        if labels is not None:
            e = e + self.embed_labels(labels, levels.shape[1])
        pooled = [F.silu(self.level_mlp(e))]  # (B, E, K), then (B, E, K / 2**r) per resolution
        for _ in range(1, len(self.config.multipliers)):
            pooled.append(F.avg_pool1d(pooled[-1], 2))
        films = tuple(block.film(pooled[block.resolution]) for block in self._res_blocks())
        return LevelConditioning(films=films, num_frames=levels.shape[1])

    def embed_labels(self, labels: Tensor, num_frames: int) -> Tensor:
        """Labels (B, 2, K) long, action and style ids per frame -> (B, E, K) summed embeddings."""
        cfg = self.config
        if not cfg.conditioned:
            raise ValueError("this network takes no labels (num_actions = num_styles = 0)")
        if labels.dim() != 3 or labels.shape[1:] != (2, num_frames) or labels.dtype != torch.long:
            raise ValueError(
                f"labels must be long (B, 2, {num_frames}), got {labels.dtype} "
                f"{tuple(labels.shape)}"
            )
        out = torch.zeros(labels.shape[0], cfg.level_embed_dim, num_frames, device=labels.device)
        tables = iter(self.label_embeds)
        for row, size in enumerate((cfg.num_actions, cfg.num_styles)):
            if not size:
                continue
            ids = labels[:, row]  # (B, K)
            if _checkable(ids) and (int(ids.min()) < 0 or int(ids.max()) > size):
                raise ValueError(
                    f"label ids of row {row} must lie in [0, {size}], "
                    f"got [{int(ids.min())}, {int(ids.max())}]"
                )
            out = out + next(tables)(ids).transpose(1, 2)  # (B, E, K)
        return out

    def forward(
        self,
        x: Tensor,
        levels: Tensor | None = None,
        *,
        cond: LevelConditioning | None = None,
        labels: Tensor | None = None,
    ) -> Tensor:
        """x (B, C, K) and either levels (B or 1, K) (with labels (B or 1, 2, K) when
        conditioned) or cond from embed_levels -> x0 (B, C, K)."""
        cond = self._conditioning(x, levels, cond, labels)
        skips: list[Tensor] = []
        h = self.input(x)  # (B, w, K)
        for stage in self.down:
            h = stage(h, cond, skips)  # (B, ch_r, K / 2**(r + 1)), except at the bottom
        for layer in self.middle:
            h = layer(h, cond)
        for stage in self.up:
            h = stage(h, cond, skips)  # (B, ch_r, K / 2**(r - 1)), except at the top
        return self.output(h)  # (B, C, K)

    def _conditioning(
        self,
        x: Tensor,
        levels: Tensor | None,
        cond: LevelConditioning | None,
        labels: Tensor | None,
    ) -> LevelConditioning:
        if x.dim() != 3 or x.shape[1] != self.config.channels:
            raise ValueError(
                f"x must have shape (B, {self.config.channels}, K), got {tuple(x.shape)}"
            )
        batch, _, frames = x.shape
        self.check_length(frames)
        if cond is not None and levels is None:
            if labels is not None:
                raise ValueError("labels go into embed_levels when cond is given")
            if cond.num_frames != frames or cond.batch_size not in (1, batch):
                raise ValueError(
                    f"cond was computed for batch {cond.batch_size} and K={cond.num_frames}, "
                    f"x has batch {batch} and K={frames}"
                )
            return cond
        if levels is None or cond is not None:
            raise ValueError("pass exactly one of levels and cond")
        if levels.dim() != 2 or levels.shape[1] != frames or levels.shape[0] not in (1, batch):
            raise ValueError(
                f"levels must have shape ({batch}, {frames}) or (1, {frames}), "
                f"got {tuple(levels.shape)}"
            )
        if labels is not None and labels.shape[0] not in (1, batch):
            raise ValueError(f"labels must have batch {batch} or 1, got {tuple(labels.shape)}")
        return self.embed_levels(levels, labels)

    def _check_levels(self, levels: Tensor) -> None:
        t = self.config.num_levels
        if levels.dim() != 2 or levels.dtype.is_floating_point or levels.dtype == torch.bool:
            raise ValueError(
                f"levels must be an integer tensor (B, K), got {levels.dtype} {tuple(levels.shape)}"
            )
        if _checkable(levels) and (int(levels.min()) < 0 or int(levels.max()) >= t):
            raise ValueError(
                f"levels must lie in [0, {t}), got [{int(levels.min())}, {int(levels.max())}]"
            )


def _checkable(ids: Tensor) -> bool:
    """Whether integer inputs can be range-checked: not while torch.export traces the network
    (an ONNX graph, tedi_core/portable/export.py), where their values are symbolic."""
    return bool(ids.numel()) and not torch.compiler.is_exporting()


class _Upsample(nn.Module):
    """Nearest-neighbour doubling of the frames, then a convolution."""

    def __init__(self, channels: int, kernel_size: int) -> None:
        super().__init__()
        self.conv = nn.Conv1d(channels, channels, kernel_size, padding=kernel_size // 2)

    def forward(self, x: Tensor) -> Tensor:
        return self.conv(F.interpolate(x, scale_factor=2.0, mode="nearest"))  # (B, ch, 2 K_r)
