"""Self-describing checkpoints: config, skeleton, feature layout, normaliser and weights.

A checkpoint is one `torch.save` file holding only tensors and plain data (dict, list, str,
int, float, bool, None). It is read with `torch.load(weights_only=True)` and then checked again
for anything else, so a file cannot run code or smuggle objects. `load_model()` rebuilds the
network from the file alone, with no training code; with no argument it loads the default
model bundled in the package.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from tedi_core.data.features import FeatureLayout
from tedi_core.data.normalizer import Normalizer
from tedi_core.data.skeleton import Skeleton
from tedi_core.model.advice import SamplingAdvice
from tedi_core.model.config import ModelConfig
from tedi_core.model.gaits import gaits_of
from tedi_core.model.unet import Unet1D

FORMAT = "tedi-stream-checkpoint/1"
DEFAULT_MODEL = "default.pt"


class CheckpointError(ValueError):
    """A checkpoint file is unreadable, of another format, or holds something it must not."""


@dataclass(frozen=True, eq=False)
class TediModel:
    """Everything needed to sample: the EMA network and how its features map to motion."""

    config: ModelConfig
    network: Unet1D
    skeleton: Skeleton
    layout: FeatureLayout
    normalizer: Normalizer
    step: int
    metadata: dict[str, Any]  # provenance: data fingerprint, training config, ...
    advice: SamplingAdvice = field(default_factory=SamplingAdvice)  # the sampler's defaults


def save_checkpoint(path: str | os.PathLike[str], payload: dict[str, Any]) -> None:
    """Write `payload` (checked to be tensors and plain data) atomically, tagged with FORMAT."""
    data = {"format": FORMAT, **payload}
    _check_plain(data, "checkpoint")
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(target.name + ".tmp")
    torch.save(data, tmp)
    tmp.replace(target)


def read_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The payload of a checkpoint file, refusing anything that is not tensors and plain data."""
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as err:  # torch raises UnpicklingError, RuntimeError, EOFError, ...
        raise CheckpointError(
            f"{path}: not a safe tedi checkpoint ({type(err).__name__}: {err})"
        ) from err
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a {FORMAT} file")
    _check_plain(data, str(path))
    return data


def model_payload(
    config: ModelConfig,
    skeleton: Skeleton,
    normalizer: Normalizer,
    weights: dict[str, Tensor],
    step: int,
    metadata: dict[str, Any] | None = None,
    advice: SamplingAdvice | None = None,
) -> dict[str, Any]:
    """The part of a checkpoint that sampling needs; the advice goes in metadata["sampling"]."""
    layout = FeatureLayout.for_skeleton(skeleton)
    meta = dict(metadata or {})
    if advice is not None:
        meta["sampling"] = advice.to_dict()
    return {
        "config": config.to_dict(),
        "skeleton": skeleton.to_dict(),
        "layout": {"num_joints": layout.num_joints, "channels": layout.channel_names(skeleton)},
        "normalizer": normalizer.to_dict(),
        "weights": {k: v.detach().cpu() for k, v in weights.items()},
        "step": step,
        "metadata": meta,
    }


def load_model(path: str | os.PathLike[str] | None = None, device: str = "cpu") -> TediModel:
    """The model of a checkpoint (EMA weights, eval mode); the bundled default with no path."""
    if path is None:
        path = default_model_path()
    data = read_checkpoint(path)
    try:
        config = ModelConfig.from_dict(data["config"])
        skeleton = Skeleton.from_dict(data["skeleton"])
        layout = FeatureLayout(int(data["layout"]["num_joints"]))
        normalizer = Normalizer.from_dict(data["normalizer"])
        network = Unet1D(config.unet)
        weights = {k: v.float() for k, v in data["weights"].items()}
        network.load_state_dict(weights)
        metadata = dict(data.get("metadata", {}))
        advice = SamplingAdvice.from_dict(metadata.pop("sampling", {}))
        gaits_of(metadata)  # checked here: a bad table fails at load, not at the first command
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise CheckpointError(f"{path}: incomplete or inconsistent checkpoint: {err}") from err
    if layout.channels != config.unet.channels:
        raise CheckpointError(
            f"{path}: layout has {layout.channels} channels, network {config.unet.channels}"
        )
    network.eval().requires_grad_(False).to(device)
    return TediModel(
        config,
        network,
        skeleton,
        layout,
        normalizer,
        int(data["step"]),
        metadata,
        advice,
    )


def default_model_path() -> Path:
    """The checkpoint shipped in the package (tedi_core/models/default.pt)."""
    path = Path(str(resources.files("tedi_core") / "models" / DEFAULT_MODEL))
    if not path.exists():
        raise CheckpointError(f"the bundled default model is missing at {path}")
    return path


def _check_plain(value: Any, where: str) -> None:
    if value is None or isinstance(value, (str, int, float, bool, Tensor)):
        return
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, (str, int)):
                raise CheckpointError(f"{where}: key {k!r} is not a string or int")
            _check_plain(v, f"{where}.{k}")
        return
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_plain(v, f"{where}[{i}]")
        return
    raise CheckpointError(f"{where}: holds a {type(value).__name__}, not tensors and plain data")
