"""Tiny checkpoints on disk, for the code that loads a model from a file (CLIs, processes)."""

from __future__ import annotations

from pathlib import Path

import torch

from tedi_core.data.normalizer import Normalizer
from tedi_core.model.checkpoint import TediModel, model_payload, save_checkpoint
from tedi_core.model.config import ModelConfig
from tedi_core.model.unet import Unet1D
from tests.helpers.models import C, K, tiny_unet
from tests.helpers.synthetic import synthetic_skeleton


def tiny_checkpoint(path: Path) -> Unet1D:
    """A fresh, unseeded tiny Unet1D saved at `path` (K = 16, trained for frames_per_step
    (1, 2), step 3, identity normaliser, no metadata); returns the network it saved."""
    config = ModelConfig(window=K, frames_per_step=(1, 2), unet=tiny_unet(C))
    net = Unet1D(config.unet)
    norm = Normalizer(torch.zeros(C), torch.ones(C))
    skeleton = synthetic_skeleton()
    save_checkpoint(path, model_payload(config, skeleton, norm, net.state_dict(), step=3))
    return net


def save_model(model: TediModel, path: Path) -> str:
    """`model` as a checkpoint at `path` (config, skeleton, normaliser, weights, step, metadata
    and sampling advice: loading it gives the same model); the path, as a CLI takes it."""
    payload = model_payload(
        model.config,
        model.skeleton,
        model.normalizer,
        model.network.state_dict(),
        model.step,
        model.metadata,
        model.advice,
    )
    save_checkpoint(path, payload)
    return str(path)
