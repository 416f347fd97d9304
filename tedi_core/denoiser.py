"""What the network's output means: the x0 prediction from the network and the noisy input.

The network knows nothing of diffusion; this wrapper turns its output into the x0 estimate
that the losses, the inpainting and the posterior step use.

    target = "x0"    x0 = F(x_l, l)                      (the paper)
    target = "skip"  x0 = abar_l * x_l + F(x_l, l)       (a per-frame skip of the noisy input)

With "skip" a nearly clean frame (abar ~ 1) is passed through and the network only adds a
correction, so the frame popped at level 0 is as sharp as the buffer holds it; at the top
levels (abar ~ 0) it is the paper's x0 prediction. Measured here on the Bandai Namco data
(300 steps, width 64): level-0 error 0.035 with "skip" against 0.36 with "x0".
"""

from __future__ import annotations

from typing import Literal

from torch import Tensor, nn

from tedi_core.schedule import NoiseSchedule
from tedi_core.unet import LevelConditioning

Target = Literal["x0", "skip"]
TARGETS: tuple[Target, ...] = ("x0", "skip")


class Denoiser:
    def __init__(self, network: nn.Module, schedule: NoiseSchedule, target: Target) -> None:
        if target not in TARGETS:
            raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
        self.network = network
        self.schedule = schedule
        self.target = target

    def __call__(self, x: Tensor, levels: Tensor, cond: LevelConditioning | None = None) -> Tensor:
        """x (B, C, K) at levels (B or 1, K) -> x0 estimate (B, C, K); `cond` caches levels."""
        out = self.network(x, cond=cond) if cond is not None else self.network(x, levels)
        if self.target == "x0":
            return out
        abar = self.schedule.alphas_cumprod[levels].unsqueeze(1)  # (B or 1, 1, K)
        return abar * x + out
