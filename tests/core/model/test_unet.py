"""Behaviour of Unet1D on tiny configs: shapes, lengths, cached conditioning, per-frame levels."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from tedi_core.model.schedule import staircase
from tedi_core.model.unet import LevelConditioning, Unet1D, UnetConfig
from tests.helpers.tolerances import ONE_PASS

TINY = UnetConfig(
    channels=5,
    num_levels=128,
    width=16,
    multipliers=(1, 2, 4),
    res_blocks=1,
    attention=(False, True, False),
    heads=2,
    level_embed_dim=32,
    norm_groups=4,
)


@pytest.fixture(scope="module")
def model() -> Unet1D:
    torch.manual_seed(0)
    return Unet1D(TINY).eval()


@pytest.mark.parametrize("frames", [16, 32, 96, 128])
@pytest.mark.parametrize("batch", [1, 3])
def test_output_has_input_shape(model: Unet1D, frames: int, batch: int) -> None:
    x = torch.randn(batch, TINY.channels, frames)
    levels = torch.randint(0, TINY.num_levels, (batch, frames))
    with torch.no_grad():
        out = model(x, levels)
    assert out.shape == (batch, TINY.channels, frames)
    assert torch.isfinite(out).all()


@pytest.mark.parametrize(
    ("frames", "message"),
    [
        (90, "K=90 is not a multiple of 4; use 88 or 92"),
        (2, "K=2 is not a multiple of 4; use 4"),
        (0, "K=0 must be positive; use a multiple of 4"),
    ],
)
def test_check_length_names_the_accepted_lengths(model: Unet1D, frames: int, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        model.check_length(frames)


def test_forward_rejects_a_disallowed_length(model: Unet1D) -> None:
    with pytest.raises(ValueError, match="use 16 or 20"):
        model(torch.randn(1, TINY.channels, 18), torch.zeros(1, 18, dtype=torch.long))


def test_cached_conditioning_gives_identical_outputs(model: Unet1D) -> None:
    levels = torch.randint(0, TINY.num_levels, (2, 32))
    x = torch.randn(2, TINY.channels, 32)
    with torch.no_grad():
        cond = model.embed_levels(levels)
        assert isinstance(cond, LevelConditioning)
        assert torch.equal(model(x, levels), model(x, cond=cond))


def test_batch_one_cache_broadcasts_over_streams(model: Unet1D) -> None:
    levels = staircase(32)[None]  # (1, K): the staircase shared by all streams
    x = torch.randn(3, TINY.channels, 32)
    with torch.no_grad():
        cond = model.embed_levels(levels)
        assert cond.batch_size == 1
        cached = model(x, cond=cond)
        uncached = model(x, levels.expand(3, 32))
        one_by_one = torch.cat([model(x[i : i + 1], levels) for i in range(3)])
    # the level embedding of a batch of 1 against 3, and passes of 1 against 3: up to rounding
    torch.testing.assert_close(cached, uncached, **ONE_PASS)
    torch.testing.assert_close(cached, one_by_one, **ONE_PASS)


def test_cache_for_another_length_is_rejected(model: Unet1D) -> None:
    with torch.no_grad():
        cond = model.embed_levels(staircase(32)[None])
    with pytest.raises(ValueError, match="K=32"):
        model(torch.randn(1, TINY.channels, 16), cond=cond)
    with pytest.raises(ValueError, match="exactly one"):
        model(torch.randn(1, TINY.channels, 32))


def test_level_of_one_frame_changes_outputs_near_that_frame(model: Unet1D) -> None:
    frames, k = 64, 40
    x = torch.randn(1, TINY.channels, frames, generator=torch.Generator().manual_seed(1))
    levels = torch.full((1, frames), 10)
    moved = levels.clone()
    moved[0, k] = 100
    with torch.no_grad():
        change = (model(x, moved) - model(x, levels)).abs().amax(dim=1)[0]  # (K,)
    assert change[k] > 0
    near = change[k - 2 : k + 3].max()
    far = torch.cat([change[: k - 8], change[k + 9 :]]).max()
    assert near > 2 * far  # the conditioning is per frame, not a global summary


def test_labels_start_as_the_unconditioned_network_and_act_per_frame(model: Unet1D) -> None:
    conditioned = Unet1D(dataclasses.replace(TINY, num_actions=3, num_styles=2))
    state = {k: v for k, v in conditioned.state_dict().items() if not k.startswith("label_embeds")}
    model.load_state_dict(state)
    levels = torch.randint(0, TINY.num_levels, (2, 16))
    x = torch.randn(2, TINY.channels, 16)
    labels = torch.tensor([[1, 2], [3, 1]])[:, :, None].expand(2, 2, 16).clone()
    with torch.no_grad():
        # zero-initialised tables: labels change nothing until trained
        assert torch.equal(conditioned(x, levels, labels=labels), model(x, levels))
        for table in conditioned.label_embeds:
            table.weight[1:].normal_()  # row 0, "no label", is zero by construction
        null = torch.zeros_like(labels)
        assert torch.equal(conditioned(x, levels, labels=null), conditioned(x, levels))
        assert not torch.allclose(conditioned(x, levels, labels=labels), conditioned(x, levels))
        cond = conditioned.embed_levels(levels, labels)
        assert torch.equal(conditioned(x, cond=cond), conditioned(x, levels, labels=labels))
    with pytest.raises(ValueError, match="ids of row 0"):
        conditioned.embed_levels(levels, torch.full((2, 2, 16), 4))
    with pytest.raises(ValueError, match="takes no labels"):
        model.embed_levels(levels, labels)


def test_levels_out_of_range_are_rejected(model: Unet1D) -> None:
    x = torch.randn(1, TINY.channels, 16)
    with pytest.raises(ValueError, match=r"\[0, 128\)"):
        model(x, torch.full((1, 16), 128))
    with pytest.raises(ValueError, match="integer"):
        model(x, torch.zeros(1, 16))
    with pytest.raises(ValueError, match="levels must have shape"):
        model(x, torch.zeros(16, dtype=torch.long)[None].expand(2, 16))


def test_config_round_trips_through_plain_data() -> None:
    data = TINY.to_dict()
    assert data["multipliers"] == [1, 2, 4]
    restored = UnetConfig.from_dict(json.loads(json.dumps(data)))
    assert restored == TINY
    assert hash(restored) == hash(TINY)
    with pytest.raises(ValueError, match="unknown"):
        UnetConfig.from_dict({**data, "depth": 3})


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"multipliers": ()}, "multipliers"),
        ({"attention": (True,)}, "one flag per multiplier"),
        ({"width": 18}, "norm_groups"),
        ({"heads": 3}, "heads"),
        ({"kernel_size": 4}, "kernel_size"),
        ({"level_embed_dim": 31}, "level_embed_dim"),
        ({"dropout": 1.0}, "dropout"),
        ({"channels": 0}, "channels"),
    ],
)
def test_invalid_config_raises(overrides: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        UnetConfig.from_dict({**TINY.to_dict(), **overrides})


def test_num_parameters_counts_every_weight(model: Unet1D) -> None:
    assert model.num_parameters() == sum(p.numel() for p in model.parameters()) > 0


def test_a_few_steps_overfit_a_fixed_batch() -> None:
    torch.manual_seed(0)
    config = UnetConfig(
        channels=4,
        num_levels=16,
        width=16,
        multipliers=(1, 2),
        res_blocks=1,
        heads=2,
        level_embed_dim=16,
        norm_groups=4,
    )
    net = Unet1D(config)
    target = torch.randn(4, 4, 16)
    x = target + 0.5 * torch.randn_like(target)
    levels = torch.randint(0, 16, (4, 16))
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(40):
        opt.zero_grad()
        loss = torch.nn.functional.mse_loss(net(x, levels), target)
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.1 * losses[0]
