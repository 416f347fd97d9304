"""Tiny untrained models: a stream of the synthetic skeleton in milliseconds on one CPU thread.

Two families, both on synthetic_skeleton() (7 joints, C channels) with a window of K frames:

- make_model(): the sampler tests' model. x0 target, identity normaliser, and any network in
  place of the seeded Unet1D (ConstantDenoiser, SnapDenoiser: outputs worked out by hand).
- tiny_model(): the server tests' model. v target, a normaliser centred on a standing root
  (height 90) with contacts at 0.5, and the metadata and sampling advice a checkpoint carries.
"""

from __future__ import annotations

import dataclasses
from typing import Any, cast

import numpy as np
import torch
from torch import Tensor, nn

from tedi_core.data.features import FeatureLayout
from tedi_core.data.labels import Vocabulary
from tedi_core.data.normalizer import Normalizer
from tedi_core.data.skeleton import Skeleton
from tedi_core.model.advice import SamplingAdvice
from tedi_core.model.checkpoint import TediModel
from tedi_core.model.config import ModelConfig
from tedi_core.model.schedule import NoiseSchedule
from tedi_core.model.unet import Unet1D, UnetConfig
from tests.helpers.synthetic import synthetic_skeleton

K = 16  # buffer frames (the window) of every tiny model
C = FeatureLayout(7).channels  # feature channels of the synthetic skeleton


def tiny_unet(channels: int, window: int = K) -> UnetConfig:
    """The Unet1D of every tiny model: width 16, two resolutions, one res block each."""
    return UnetConfig(
        channels=channels,
        num_levels=window,
        width=16,
        multipliers=(1, 2),
        res_blocks=1,
        level_embed_dim=32,
        norm_groups=4,
    )


# ------------------------------------------------------------------- the sampler tests' model


class ConstantDenoiser(nn.Module):
    """Predicts the same clean buffer whatever it sees: outputs can be worked out by hand."""

    def __init__(self, target: Tensor) -> None:
        super().__init__()
        self.target = target  # (C, K)

    def embed_levels(self, levels: Tensor) -> Tensor:
        return levels

    def forward(self, x: Tensor, levels: Tensor | None = None, *, cond: Any = None) -> Tensor:
        return self.target.expand(x.shape[0], -1, -1).clone()


class SnapDenoiser(nn.Module):
    """The ideal x0 predictor for data made of a few poses far apart from one another.

    Each noisy frame x_l at level l is mapped to the pose p minimising |x_l - sqrt(abar_l) p|:
    the posterior mode of a data set of well-separated poses, returned as the pose tensor
    itself, so frames it settles on come out bit for bit.
    """

    def __init__(self, poses: Tensor) -> None:
        super().__init__()
        self.poses = poses  # (P, C)
        self.signal = NoiseSchedule(K).sqrt_alphas_cumprod  # (T,)

    def embed_levels(self, levels: Tensor) -> Tensor:
        return levels

    def forward(self, x: Tensor, levels: Tensor | None = None, *, cond: Any = None) -> Tensor:
        lv = cond if levels is None else levels  # (B or 1, K)
        scaled = self.signal[lv][..., None, None] * self.poses  # (B, K, P, C)
        dist = (x.transpose(1, 2)[:, :, None, :] - scaled).square().sum(-1)  # (B, K, P)
        return self.poses[dist.argmin(-1)].transpose(1, 2)  # (B, C, K)


def make_model(network: nn.Module | None = None, window: int = K) -> TediModel:
    """The sampler tests' model: `network` (a seeded tiny Unet1D by default), x0 target."""
    unet = tiny_unet(C, window)
    config = ModelConfig(window=window, frames_per_step=(1, 2, 4), unet=unet, target="x0")
    if network is None:
        torch.manual_seed(0)
        network = Unet1D(unet).eval()
    norm = Normalizer(torch.zeros(C), torch.ones(C))
    layout = FeatureLayout(7)
    return TediModel(config, cast(Unet1D, network), synthetic_skeleton(), layout, norm, 0, {})


def conditioned(base: TediModel, vocabulary: Vocabulary) -> TediModel:
    """`base` with a conditioned network of the same shape, labelled by `vocabulary`, its label
    tables random (as if trained: a label changes the frames; row 0, no label, stays zero)."""
    unet = dataclasses.replace(
        base.config.unet,
        num_actions=len(vocabulary.actions),
        num_styles=len(vocabulary.styles),
    )
    config = dataclasses.replace(base.config, unet=unet, vocabulary=vocabulary)
    torch.manual_seed(1)
    network = Unet1D(unet).eval()
    with torch.no_grad():
        for table in network.label_embeds:
            table.weight[1:].normal_(0, 2)
    return dataclasses.replace(base, config=config, network=network)


VOCAB = Vocabulary(
    ("run", "walk", "wave-left-hand", "wave-right-hand", "walk-turn-left"), ("happy", "tired")
)
WALK, RUN = VOCAB.encode("walk", "happy"), VOCAB.encode("run", "tired")


def conditioned_model() -> TediModel:
    """make_model() conditioned on VOCAB, its label tables random (trained-looking)."""
    return conditioned(make_model(), VOCAB)


# -------------------------------------------------------------------- the server tests' model


def tiny_model(window: int = K, skeleton: Skeleton | None = None, smoothing: int = 0) -> TediModel:
    """An untrained model of the synthetic skeleton (or `skeleton`); contacts centred on 0.5;
    `smoothing` is the sampling advice its metadata carries (RollingSampler)."""
    skel = skeleton or synthetic_skeleton()
    layout = FeatureLayout(skel.num_joints)
    unet = tiny_unet(layout.channels, window)
    config = ModelConfig(window=window, frames_per_step=(1, 2, 4), unet=unet, target="v")
    torch.manual_seed(0)
    network = Unet1D(unet).eval()
    mean = torch.zeros(layout.channels)
    mean[layout.root_height] = 90.0
    mean[layout.contacts] = 0.5
    norm = Normalizer(mean, torch.ones(layout.channels))
    metadata: dict[str, Any] = {"data_fingerprint": "tiny"}
    advice = SamplingAdvice(smoothing=smoothing)
    return TediModel(config, network, skel, layout, norm, 7, metadata, advice)


TINY_VOCAB = Vocabulary(("run", "walk", "wave"), ("happy", "tired"))


TINY_GAITS = {"walk": 1.2, "run": 2.6, "wave": 0.05}  # real speeds, sizes/s (model/gaits.py)


def tiny_conditioned_model(guidance: float | None = None, smoothing: int = 0) -> TediModel:
    """tiny_model() conditioned on TINY_VOCAB, its label tables random (as if trained: a label
    changes the frames); `guidance` the default scale its metadata advises."""
    base = conditioned(tiny_model(smoothing=smoothing), TINY_VOCAB)
    metadata = {**base.metadata, "data_fingerprint": "tiny-conditioned", "gaits": TINY_GAITS}
    advice = base.advice
    if guidance is not None:
        advice = dataclasses.replace(advice, guidance=guidance)
    return dataclasses.replace(base, metadata=metadata, advice=advice)


CARRIER_OFFSET = (3.0, 0.0, -7.0)


def carrier_skeleton() -> Skeleton:
    """synthetic_skeleton() under a carrier joint_Root at CARRIER_OFFSET; root = Hips (as the
    bundled model's joint_Root above Hips)."""
    base = synthetic_skeleton()
    offsets = np.vstack([CARRIER_OFFSET, [0.8, 90.0, -4.0], base.offsets[1:]])
    parents = (-1, 0, *(p + 1 for p in base.parents[1:]))
    return Skeleton(("joint_Root", *base.names), parents, offsets, (None,) * 8, root=1)


def carrier_model() -> TediModel:
    """A tiny_model()-sized network on carrier_skeleton(): a recording must fold the carrier's
    offset and rotation into the root's BVH translation."""
    skeleton = carrier_skeleton()
    layout = FeatureLayout(skeleton.num_joints)
    unet = tiny_unet(layout.channels)
    config = ModelConfig(window=K, frames_per_step=(1, 2, 4), unet=unet, target="v")
    torch.manual_seed(0)
    network = Unet1D(unet).eval()
    mean = torch.zeros(layout.channels)
    mean[layout.root_height] = 90.0
    norm = Normalizer(mean, torch.ones(layout.channels))
    return TediModel(config, network, skeleton, layout, norm, 7, {"data_fingerprint": "carrier"})


def humanoid_model() -> TediModel:
    """tiny_model() on tests.helpers.rigs.HUMANOID: the bundled model's joint names, so the
    built-in rigs (VRM, Mixamo, UE5) fit it."""
    from tests.helpers.rigs import HUMANOID

    parents = tuple(HUMANOID.parents)
    skeleton = Skeleton(HUMANOID.names, parents, HUMANOID.offsets, (None,) * len(parents), root=1)
    return tiny_model(skeleton=skeleton)
