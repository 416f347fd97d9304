"""The network's root displacement in the body's heading frame (ModelConfig.root_frame).

The features keep the paper's root displacement in world xz (tedi_core/data/features.py):
guides, trajectory control and every consumer read it that way. But under random turning
(tedi_core.data.augment.turn) a world displacement points anywhere, its mean is zero, and an x0
estimate that is unsure of the direction (an L1 loss on each axis) shrinks it towards zero: a
world-frame model's root covers a small fraction of the real ground speed while its joints walk
and run (docs/model-card.md, "the root displacement in the heading frame").

With `root_frame = "heading"` the network's two root-displacement outputs are read in the frame
of the body's own heading instead (forward/sideways, as the body faces in the x0 estimate of
the same frame), and turned into world axes before the x0 estimate leaves the denoiser. Walking
forward is then one sign on one axis, whatever the direction. Only what the network's output
means changes: the features, the noise, inpainting and losses stay in world axes.

The heading is the horizontal part of the root joint's world rotation's x column (as in
tedi_core/data/chaining.py), taken from the x0 estimate's own rotations, without gradient (the
displacement loss trains the displacement outputs, not the rotations). The turn is made in raw
units (denormalised by the channels' std), so it is a true rotation whatever the two stds are.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from tedi_core.data.features import FeatureLayout
from tedi_core.data.normalizer import Normalizer
from tedi_core.data.rotations import sixd_to_matrix
from tedi_core.data.skeleton import Skeleton

RootFrame = Literal["world", "heading"]
ROOT_FRAMES: tuple[RootFrame, ...] = ("world", "heading")
EPS = 1e-4  # squared length of the heading vector below which it fades to zero


class HeadingFrame:
    """Turns (B, 2, K) heading-frame displacement outputs into world axes, per frame."""

    def __init__(self, skeleton: Skeleton, layout: FeatureLayout, normalizer: Normalizer) -> None:
        self.chain = skeleton.root_chain()
        self.layout = layout
        self.mean = normalizer.mean
        self.std = normalizer.std

    def to(self, device: torch.device | str) -> HeadingFrame:
        self.mean, self.std = self.mean.to(device), self.std.to(device)
        return self

    def heading(self, x0: Tensor) -> Tensor:
        """(B, 2, K) unit (x, z) heading of the root joint in normalised x0 (B, C, K)."""
        mean = self.mean.to(x0.device)[:, None]
        std = self.std.to(x0.device)[:, None]
        world = None
        for j in self.chain:
            sl = self.layout.joint(j)
            sixd = (x0[:, sl].float() * std[sl] + mean[sl]).transpose(1, 2)  # (B, K, 6)
            r = sixd_to_matrix(sixd)  # (B, K, 3, 3)
            world = r if world is None else world @ r
        assert world is not None
        return ground_heading(world).transpose(1, 2)  # (B, 2, K)

    def to_world(self, local: Tensor, x0: Tensor) -> Tensor:
        """`local` (B, 2, K): normalised displacement outputs in the heading frame -> world."""
        with torch.no_grad():
            h = self.heading(x0)
        std = self.std.to(local.device)[self.layout.root_xz][:, None]  # (2, 1)
        a, b = (local.float() * std).unbind(1)  # along the heading, and across it
        hx, hz = h.unbind(1)
        world = torch.stack([a * hx - b * hz, a * hz + b * hx], dim=1)  # rotate by the heading
        return (world / std).to(local.dtype)


def ground_heading(world: Tensor) -> Tensor:
    """(..., 3, 3) world rotations of the root -> (..., 2) unit heading on the ground (x, z):
    the x column's horizontal part, fading to zero where it is shorter than sqrt(EPS)."""
    axis = world[..., [0, 2], 0]
    return axis / (axis.square().sum(-1, keepdim=True) + EPS).sqrt()


def heading_frame(
    root_frame: RootFrame, skeleton: Skeleton, layout: FeatureLayout, normalizer: Normalizer
) -> HeadingFrame | None:
    """What a Denoiser takes for a model's `root_frame`: None for world axes."""
    if root_frame not in ROOT_FRAMES:
        raise ValueError(f"root_frame must be one of {ROOT_FRAMES}, got {root_frame!r}")
    return HeadingFrame(skeleton, layout, normalizer) if root_frame == "heading" else None
