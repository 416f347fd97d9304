"""Foot-contact labels from foot speed and height.

A foot joint is in contact on a frame when it is both slow and low. Both thresholds are
fractions of the skeleton's size (Skeleton.size(), about a leg's length), so centimetre and
metre data get the same labels. "Low" is measured from the joint's own resting height (a robust
low percentile over the clip, capped near the ground) because an ankle never reaches the floor.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from tedi_core.data.skeleton import Skeleton


@dataclass(frozen=True)
class ContactThresholds:
    speed: float = 0.25  # max foot speed in skeleton sizes per second (about 25 cm/s on a human)
    height: float = 0.06  # max height above the joint's resting height, in skeleton sizes
    rest_percentile: float = 5.0  # the joint's resting height: this percentile of its heights
    rest_cap: float = 0.15  # resting height is at most this many sizes above the ground (y = 0)


def foot_contacts(
    positions: Tensor, skeleton: Skeleton, fps: float, thresholds: ContactThresholds | None = None
) -> Tensor:
    """(N, 4) contact labels (left heel, left toe, right heel, right toe) in {0, 1}.

    positions: (N, J, 3) world joint positions, Y up.
    """
    th = thresholds or ContactThresholds()
    feet = list(skeleton.foot_joints())
    p = positions[:, feet].double()  # (N, 4, 3)
    n = p.shape[0]
    if n < 2:
        return torch.ones(n, len(feet), dtype=positions.dtype)
    velocity = torch.zeros_like(p)
    velocity[1:-1] = (p[2:] - p[:-2]) * (fps / 2)
    velocity[0] = (p[1] - p[0]) * fps
    velocity[-1] = (p[-1] - p[-2]) * fps
    size = skeleton.size()
    speed = velocity.norm(dim=-1)  # (N, 4)
    height = p[..., 1]
    rest = torch.quantile(height, th.rest_percentile / 100.0, dim=0).clamp(max=th.rest_cap * size)
    slow = speed < th.speed * size
    low = height < rest + th.height * size
    return (slow & low).to(positions.dtype)
