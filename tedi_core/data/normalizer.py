"""Per-channel normalisation of features: x_n = (x - mean) / std."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

# The smallest std a channel is divided by. A channel that barely moves in the data (a hinge
# joint's off-axis rotation components, a static joint) would otherwise be blown up to values
# of 100 or more by the division and drown every other channel in the network's input.
MIN_STD = 1e-4


@dataclass(frozen=True, eq=False)
class Normalizer:
    mean: Tensor  # (C,)
    std: Tensor  # (C,)

    @classmethod
    def fit(cls, features: list[Tensor], min_std: float | Tensor = MIN_STD) -> Normalizer:
        """Mean and std over every frame of every (N_i, C) clip, std floored at `min_std`.

        `min_std` is a float or a (C,) tensor of per-channel floors.
        """
        if not features:
            raise ValueError("cannot fit a normaliser on no data")
        allf = torch.cat([f.double() for f in features], dim=0)
        mean = allf.mean(dim=0)
        std = allf.std(dim=0, unbiased=False)
        std = torch.maximum(std, torch.as_tensor(min_std, dtype=std.dtype).expand_as(std))
        return cls(mean.float(), std.float())

    def normalize(self, x: Tensor) -> Tensor:
        """(..., C) -> (..., C)."""
        return (x - self.mean.to(x)) / self.std.to(x)

    def denormalize(self, x: Tensor) -> Tensor:
        return x * self.std.to(x) + self.mean.to(x)

    def to(self, device: torch.device | str) -> Normalizer:
        return Normalizer(self.mean.to(device), self.std.to(device))

    def to_dict(self) -> dict[str, Tensor]:
        return {"mean": self.mean.clone(), "std": self.std.clone()}

    @classmethod
    def from_dict(cls, data: dict[str, Tensor]) -> Normalizer:
        mean, std = data["mean"], data["std"]
        if mean.shape != std.shape or mean.ndim != 1:
            raise ValueError("normaliser mean and std must be (C,) tensors of one shape")
        if not bool(torch.all(std > 0)):
            raise ValueError("normaliser std must be positive")
        return cls(mean.float(), std.float())
