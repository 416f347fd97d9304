"""What the network's output means: the x0 prediction from the network and the noisy input.

The network knows nothing of diffusion; this wrapper turns its output into the x0 estimate
that the losses, the inpainting and the posterior step use.

    target = "x0"    x0 = F(x_l, l)                      (the paper)
    target = "skip"  x0 = abar_l**p * x_l + F(x_l, l)    (a skip of nearly clean input frames)
    target = "v"     x0 = sqrt(abar_l) * x_l + sqrt(1 - abar_l) * F(x_l, l)

With "skip" a nearly clean frame is passed through and the network only adds a correction, so
the frame popped at level 0 is as sharp as the buffer holds it, while noisier frames get the
paper's plain x0 prediction. The power p (ModelConfig.skip_power, 100 by default) decides
where the skip fades out: the input noise it lets through, abar**p * sqrt(1 - abar), peaks at
4% (level 3 of 96) for p = 100. With p = 1 (a plain abar skip) it reaches 38% at mid levels
(abar = 2/3), noise an undertrained network passes straight into its x0 estimate: the rolling
output jitters (docs/model-card.md, "What was tried").

"v" is the v-prediction parametrisation (F learns -v, v = sqrt(abar) noise - sqrt(1-abar) x0),
written as an x0 estimate: c_skip = sqrt(abar) is the best linear guess of a unit-variance x0
from x_l, and the network's output is scaled by c_out = sqrt(1 - abar). Near level 0 the
network's error reaches x0 scaled down (by 0.08 at level 4 of 96), so pinned and nearly clean
frames are carried through almost exactly by any network width, while at the top levels it is
the paper's x0 prediction; F's target has unit variance at every level.

With a `heading` frame (ModelConfig.root_frame = "heading", rootframe.py) the two root
displacement channels of F are read in the body's heading frame and turned into world axes
before they enter the x0 estimate; the skip part, x_l, is in world axes already.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor, nn

from tedi_core.model.rootframe import HeadingFrame
from tedi_core.model.schedule import NoiseSchedule
from tedi_core.model.unet import LevelConditioning

Target = Literal["x0", "skip", "v"]
TARGETS: tuple[Target, ...] = ("x0", "skip", "v")


class Denoiser:
    def __init__(
        self,
        network: nn.Module,
        schedule: NoiseSchedule,
        target: Target,
        skip_power: float = 100.0,
        heading: HeadingFrame | None = None,
    ) -> None:
        if target not in TARGETS:
            raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
        self.network = network
        self.schedule = schedule
        self.target = target
        self.heading = heading  # None: the network's root displacement is in world axes
        abar = schedule.alphas_cumprod.double()
        if target == "v":
            self.skip = abar.sqrt().float()  # (T,) c_skip
            self.out = (1 - abar).sqrt().float()  # (T,) c_out
        else:
            self.skip = abar.pow(skip_power).float()
            self.out = torch.ones_like(self.skip)

    def __call__(
        self,
        x: Tensor,
        levels: Tensor,
        cond: LevelConditioning | None = None,
        labels: Tensor | None = None,
    ) -> Tensor:
        """x (B, C, K) at levels (B or 1, K) -> x0 estimate (B, C, K); `cond` caches levels (and
        labels); `labels` (B or 1, 2, K) are a conditioned network's per-frame label ids."""
        if cond is not None:
            out = self.network(x, cond=cond)
        elif labels is not None:
            out = self.network(x, levels, labels=labels)
        else:
            out = self.network(x, levels)
        if self.target == "x0":
            x0 = out
            skip_xz = None
        else:
            c_skip = self.skip.to(x.device)[levels].unsqueeze(1)  # (B or 1, 1, K)
            if self.target == "v":
                out = self.out.to(x.device)[levels].unsqueeze(1) * out
            x0 = c_skip * x + out
            skip_xz = c_skip * x[:, :2]
        if self.heading is None:
            return x0
        world = self.heading.to_world(out[:, :2], x0)  # FeatureLayout.root_xz: channels 0-1
        return torch.cat([world if skip_xz is None else skip_xz + world, x0[:, 2:]], dim=1)
