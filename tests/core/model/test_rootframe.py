"""The network's root displacement in the body's heading frame (tedi_core/model/rootframe.py)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from torch import Tensor, nn

from tedi_core.data.augment import turn
from tedi_core.data.features import FeatureLayout, encode
from tedi_core.data.normalizer import Normalizer
from tedi_core.model.checkpoint import load_model
from tedi_core.model.config import ModelConfig, read_config
from tedi_core.model.denoiser import Denoiser
from tedi_core.model.rootframe import HeadingFrame, heading_frame
from tedi_core.model.schedule import NoiseSchedule
from tedi_core.sampling.sampler import RollingSampler
from tests.helpers.synthetic import synthetic_clip
from tests.helpers.training import TINY, trainer


class Fixed(nn.Module):
    """A 'network' whose output is a fixed tensor."""

    def __init__(self, out: Tensor) -> None:
        super().__init__()
        self.out = out

    def forward(self, x: Tensor, levels: Tensor | None = None, **_: object) -> Tensor:
        return self.out


def walking_features() -> tuple[Tensor, HeadingFrame, list[int]]:
    motion = synthetic_clip(16, 30.0, 0)
    feats = encode(motion, torch.zeros(16, 4, dtype=motion.rotations.dtype)).float()  # (16, C)
    layout = FeatureLayout.for_skeleton(motion.skeleton)
    c = layout.channels
    frame = HeadingFrame(motion.skeleton, layout, Normalizer(torch.zeros(c), torch.ones(c)))
    tops = [j for j, p in enumerate(motion.skeleton.parents) if p < 0]
    return feats, frame, tops


def test_turning_the_body_turns_the_world_displacement_with_it() -> None:
    """The same heading-frame output means a world displacement that turns with the body."""
    feats, frame, tops = walking_features()
    local = torch.randn(1, 2, feats.shape[0])
    angle = torch.tensor(0.7)
    x0 = feats.T[None]
    turned = turn(feats, angle, tops).T[None]
    world = frame.to_world(local, x0)
    world_turned = frame.to_world(local, turned)
    # augment.turn turns a displacement: dx' = cos a dx + sin a dz, dz' = -sin a dx + cos a dz
    c, s = math.cos(0.7), math.sin(0.7)
    expected = torch.stack(
        [c * world[:, 0] + s * world[:, 1], -s * world[:, 0] + c * world[:, 1]], 1
    )
    torch.testing.assert_close(world_turned, expected, atol=1e-5, rtol=0)
    torch.testing.assert_close(
        world.norm(dim=1), local.norm(dim=1), atol=0, rtol=1e-3
    )  # a rotation


def test_a_heading_denoiser_turns_only_the_networks_displacement() -> None:
    feats, frame, _ = walking_features()
    k = feats.shape[0]
    x = feats.T[None].clone()
    out = torch.randn(1, feats.shape[1], k) * 0.01
    out[:, 2:] = 0  # the network changes nothing but the displacement
    levels = torch.zeros(1, k, dtype=torch.long)  # skip ~1: x0 = x + F
    world = Denoiser(Fixed(out), NoiseSchedule(k), "skip")(x, levels)
    heading = Denoiser(Fixed(out), NoiseSchedule(k), "skip", heading=frame)(x, levels)
    torch.testing.assert_close(heading[:, 2:], world[:, 2:], rtol=0, atol=0)
    c_skip_x = world[:, :2] - out[:, :2]
    torch.testing.assert_close(heading[:, :2] - c_skip_x, frame.to_world(out[:, :2], world))
    assert not torch.allclose(heading[:, :2], world[:, :2])


def test_root_frame_is_part_of_the_saved_config() -> None:
    cfg = ModelConfig(root_frame="heading")
    assert ModelConfig.from_dict(cfg.to_dict()).root_frame == "heading"
    old = cfg.to_dict()
    del old["root_frame"]  # a checkpoint from before the option
    assert ModelConfig.from_dict(old).root_frame == "world"
    with pytest.raises(ValueError, match="root_frame"):
        ModelConfig(root_frame="body")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="root_frame"):
        heading_frame("body", None, None, None)  # type: ignore[arg-type]


def test_a_heading_model_trains_saves_and_streams(
    run_setup: tuple[Path, Path], tmp_path: Path
) -> None:
    data, _ = run_setup
    config = tmp_path / "heading.toml"
    config.write_text(TINY.replace("[unet]", 'root_frame = "heading"\n[unet]'))
    model_cfg, _ = read_config(config, channels=49)
    assert model_cfg.root_frame == "heading"
    trainer(data, config, tmp_path / "run", steps=3).run()
    model = load_model(tmp_path / "run" / "model.pt")
    assert model.config.root_frame == "heading"
    sampler = RollingSampler(model, 1)
    assert sampler.denoiser.heading is not None
    stream = sampler.start(seed=0)
    frames = [sampler.step([stream])[0].frames for _ in range(40)]
    assert torch.isfinite(torch.cat(frames)).all()
