from __future__ import annotations

import pytest
import torch

from tedi_core.data.normalizer import Normalizer


def test_normalize_then_denormalize_is_the_identity() -> None:
    clips = [torch.randn(50, 7) * 3 + 2, torch.randn(30, 7)]
    norm = Normalizer.fit(clips)
    x = torch.randn(4, 7)
    torch.testing.assert_close(norm.denormalize(norm.normalize(x)), x)
    z = norm.normalize(torch.cat(clips))
    torch.testing.assert_close(z.mean(0), torch.zeros(7), atol=1e-5, rtol=0)
    torch.testing.assert_close(z.std(0, unbiased=False), torch.ones(7), atol=1e-4, rtol=0)


def test_nearly_constant_channels_are_not_blown_up() -> None:
    clip = torch.randn(200, 3)
    clip[:, 1] = 5.0 + 1e-6 * torch.randn(200)
    norm = Normalizer.fit([clip], min_std=torch.tensor([1e-4, 0.05, 1e-4]))
    assert float(norm.std[1]) == pytest.approx(0.05)
    assert float(norm.normalize(clip)[:, 1].abs().max()) < 1e-3
    assert float(norm.std[0]) == pytest.approx(float(clip[:, 0].std(unbiased=False)), rel=1e-4)


def test_dict_round_trip_and_validation() -> None:
    norm = Normalizer.fit([torch.randn(10, 4)])
    back = Normalizer.from_dict(norm.to_dict())
    torch.testing.assert_close(back.mean, norm.mean)
    with pytest.raises(ValueError, match="positive"):
        Normalizer.from_dict({"mean": torch.zeros(4), "std": torch.zeros(4)})
    with pytest.raises(ValueError, match="no data"):
        Normalizer.fit([])
