from __future__ import annotations

import pytest
import torch
from torch import Tensor, nn

from tedi_core.model.denoiser import Denoiser
from tedi_core.model.schedule import NoiseSchedule


class Zero(nn.Module):
    def forward(self, x: Tensor, levels: Tensor | None = None, *, cond: object = None) -> Tensor:
        return torch.zeros_like(x)


def test_skip_target_passes_a_nearly_clean_frame_through() -> None:
    schedule = NoiseSchedule(16)
    x = torch.randn(2, 5, 16)
    levels = torch.arange(16).expand(2, 16)
    x0 = Denoiser(Zero(), schedule, "skip", skip_power=1.0)(x, levels)
    abar = schedule.alphas_cumprod
    torch.testing.assert_close(x0[..., 0], abar[0] * x[..., 0])
    torch.testing.assert_close(x0[..., 15], abar[15] * x[..., 15])
    assert float(abar[0]) > 0.98 and float(abar[15]) < 0.01


def test_x0_target_is_the_network_output() -> None:
    x = torch.randn(1, 3, 8)
    assert torch.all(Denoiser(Zero(), NoiseSchedule(8), "x0")(x, torch.zeros(1, 8).long()) == 0)
    with pytest.raises(ValueError, match="target"):
        Denoiser(Zero(), NoiseSchedule(8), "eps")  # type: ignore[arg-type]


def test_default_skip_fades_out_before_the_noise_is_large() -> None:
    schedule = NoiseSchedule(96)
    denoiser = Denoiser(Zero(), schedule, "skip")
    abar = schedule.alphas_cumprod.double()
    passed = denoiser.skip.double() * (1 - abar).sqrt()  # input noise let into the x0 estimate
    assert float(denoiser.skip[0]) > 0.9 and float(passed.max()) < 0.05


def test_v_target_scales_the_network_by_the_noise_it_removes() -> None:
    schedule = NoiseSchedule(96)
    x = torch.randn(2, 5, 96)
    levels = torch.arange(96).expand(2, 96)
    abar = schedule.alphas_cumprod

    class One(Zero):
        def forward(
            self, x: Tensor, levels: Tensor | None = None, *, cond: object = None
        ) -> Tensor:
            return torch.ones_like(x)

    x0 = Denoiser(One(), schedule, "v")(x, levels)
    torch.testing.assert_close(x0, abar.sqrt() * x + (1 - abar).sqrt())
    # at level 0 an output of 1 moves the estimate by under 3%: nearly clean frames carry through
    assert float((1 - abar[0]).sqrt()) < 0.03 and float(abar[-1]) < 1e-3
