"""One config source for a model and its training, saved inside every checkpoint.

A config file is TOML with up to three tables, each optional, each field optional:

    [model]   window = 96, fps = 30.0, frames_per_step = [1, 2, 4]
    [unet]    width = 64, multipliers = [1, 2, 4], ...   (see UnetConfig, unet.py)
    [train]   batch_size = 32, steps = 20000, ...        (see TrainConfig)

The unet's `channels` and `num_levels` are not set by hand: they follow from the data's feature
layout and the window (T = K, the paper's entanglement of diffusion time and motion time).
Likewise `[model] conditioned = true` asks for action and style conditioning, and the names
(ModelConfig.vocabulary, and the unet's num_actions and num_styles) come from the training
clips' labels (tedi_core/data/labels.py).
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from tedi_core.data.labels import Vocabulary
from tedi_core.model.denoiser import TARGETS, Target
from tedi_core.model.rootframe import ROOT_FRAMES, RootFrame
from tedi_core.model.unet import UnetConfig

LossKind = Literal["l1", "l2"]


@dataclass(frozen=True)
class ModelConfig:
    window: int = 96  # K = T: frames in the motion buffer, and diffusion levels
    fps: float = 30.0  # frame rate the model is trained and streams at
    frames_per_step: tuple[int, ...] = (1, 2, 4)  # s: frames popped per forward pass, trained for
    unet: UnetConfig = field(default_factory=UnetConfig)
    target: Target = "skip"  # what the network outputs: "x0" (paper), "skip" or "v" (denoiser.py)
    skip_power: float = 100.0  # with target "skip": x0 = abar**skip_power * x + F
    vocabulary: Vocabulary = field(default_factory=Vocabulary)  # labels known; empty: none
    root_frame: RootFrame = "world"  # the network's root displacement: "world" or "heading" axes

    def __post_init__(self) -> None:
        if self.window < 8:
            raise ValueError(f"window must be at least 8 frames, got {self.window}")
        if not self.frames_per_step or any(s < 1 for s in self.frames_per_step):
            raise ValueError(f"frames_per_step must be positive ints, got {self.frames_per_step}")
        for s in self.frames_per_step:
            if self.window % s:
                raise ValueError(f"window {self.window} is not a multiple of frames_per_step {s}")
        if self.target not in TARGETS:
            raise ValueError(f"target must be one of {TARGETS}, got {self.target!r}")
        if self.root_frame not in ROOT_FRAMES:
            raise ValueError(f"root_frame must be one of {ROOT_FRAMES}, got {self.root_frame!r}")
        if (self.unet.num_actions, self.unet.num_styles) != (
            len(self.vocabulary.actions),
            len(self.vocabulary.styles),
        ):
            raise ValueError(
                f"unet.num_actions/num_styles ({self.unet.num_actions}, {self.unet.num_styles}) "
                f"must match the vocabulary's {len(self.vocabulary.actions)} actions and "
                f"{len(self.vocabulary.styles)} styles"
            )
        if self.unet.num_levels != self.window:
            raise ValueError(f"unet.num_levels ({self.unet.num_levels}) must equal window")
        if self.window % self.unet.frames_multiple:
            raise ValueError(
                f"window {self.window} is not a multiple of {self.unet.frames_multiple}, "
                "which the U-Net's downsampling needs"
            )

    def to_dict(self) -> dict[str, Any]:
        return {
            "window": self.window,
            "fps": self.fps,
            "frames_per_step": list(self.frames_per_step),
            "unet": self.unet.to_dict(),
            "target": self.target,
            "skip_power": self.skip_power,
            "vocabulary": self.vocabulary.to_dict(),
            "root_frame": self.root_frame,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        return cls(
            window=int(data["window"]),
            fps=float(data["fps"]),
            frames_per_step=tuple(int(s) for s in data["frames_per_step"]),
            unet=UnetConfig.from_dict(data["unet"]),
            target=data.get("target", "x0"),
            skip_power=float(data.get("skip_power", 100.0)),
            vocabulary=Vocabulary.from_dict(data.get("vocabulary")),
            root_frame=data.get("root_frame", "world"),
        )


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 20_000  # optimiser steps in total (a resumed run continues up to this)
    batch_size: int = 32  # windows per step (per process under torchrun)
    lr: float = 1e-3  # AdamW peak learning rate
    warmup_steps: int = 300  # linear warm-up, then cosine decay to lr_min_ratio * lr
    lr_min_ratio: float = 0.1  # final learning rate as a fraction of lr
    weight_decay: float = 0.01  # AdamW weight decay
    grad_clip: float = 1.0  # max global gradient norm
    ema_decay: float = 0.999  # EMA of the weights; sampling uses the EMA weights
    p_random: float = (
        2 / 3
    )  # probability that a sample gets i.i.d. random levels (else a staircase)
    curriculum_steps: int = 0  # first steps where every frame of a sample shares one random level
    loss: LossKind = "l1"  # reconstruction loss on the normalised x0
    w_recon: float = 0.8  # weight of the x0 reconstruction loss
    w_fk: float = 0.1  # weight of the forward-kinematics joint-position loss
    w_foot: float = 0.1  # weight of the foot-contact (planted feet do not slide) loss
    w_vel: float = 0.0  # weight of the joint-velocity loss (frame-to-frame change, losses.py)
    w_speed: float = 0.0  # weight of the speed loss (root ground and joint speeds, losses.py)
    w_turn: float = 0.0  # weight of the turn-rate loss (how fast the heading turns, losses.py)
    chain: float = 0.0  # probability that a window runs from one clip's end into another's start
    relabel: float = 0.0  # P(a chained window has its second clip's labels on every frame)
    label_dropout: float = 0.1  # conditioned: P(no labels), P(no action), P(no style) per sample
    init: str = ""  # warm start from this model.pt (same network; new label tables start at 0)
    label_lr_scale: float = 1.0  # label tables learn at this multiple of lr (no weight decay)
    chain_blend: int = 8  # frames over which a chained window eases from one pose to the next
    still_speed: float = 0.07  # sizes/s of mean root-relative joint speed: slower is "still"
    trim_still: bool = False  # trim the still ends of training clips (tedi_core/data/chaining.py)
    trim_keep: int = 10  # frames of a still end that trimming keeps
    still_weight: float = 1.0  # sampling weight of a still window (a moving one weighs 1)
    balance: float = 0.0  # windows drawn 1 / (their action's windows) ** balance: 1 evens actions
    stride: int = 4  # frames between training windows cut from a clip
    val_fraction: float = 0.1  # share of files held out for validation (chosen by path hash)
    mirror: bool = True  # random left/right mirroring
    turn: bool = True  # random rotation about the vertical axis
    seed: int = 0  # seeds data order, levels and noise
    val_every: int = 500  # steps between validation losses
    val_batches: int = 8  # batches in one validation pass (fixed levels and noise)
    log_every: int = 50  # steps between CSV log rows
    checkpoint_minutes: float = 5.0  # wall-clock minutes between checkpoints
    workers: int = 0  # DataLoader worker processes

    def __post_init__(self) -> None:
        if not 0.0 <= self.p_random <= 1.0:
            raise ValueError(f"p_random must be in [0, 1], got {self.p_random}")
        if self.steps < 1 or self.batch_size < 1:
            raise ValueError("steps and batch_size must be positive")
        if not 0.0 <= self.label_dropout <= 1 / 3:
            raise ValueError(f"label_dropout must lie in [0, 1/3], got {self.label_dropout}")
        if not self.label_lr_scale > 0:
            raise ValueError(f"label_lr_scale must be positive, got {self.label_lr_scale}")
        if not 0.0 <= self.chain <= 1.0:
            raise ValueError(f"chain must be in [0, 1], got {self.chain}")
        if not 0.0 <= self.relabel <= 1.0:
            raise ValueError(f"relabel must be in [0, 1], got {self.relabel}")
        if self.still_speed < 0 or self.trim_keep < 0:
            raise ValueError("still_speed and trim_keep must be at least 0")
        if not 0 < self.still_weight <= 1:
            raise ValueError(f"still_weight must lie in (0, 1], got {self.still_weight}")
        if not 0.0 <= self.balance <= 1.0:
            raise ValueError(f"balance must lie in [0, 1], got {self.balance}")
        if self.chain_blend < 0:
            raise ValueError(f"chain_blend must be at least 0, got {self.chain_blend}")
        if self.loss not in ("l1", "l2"):
            raise ValueError(f"loss must be 'l1' or 'l2', got {self.loss!r}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def read_config(
    path: str | Path | None, channels: int, vocabulary: Vocabulary | None = None
) -> tuple[ModelConfig, TrainConfig]:
    """Model and training configs from a TOML file (or defaults), for data with `channels`
    and, where the file asks for `conditioned = true`, the labels in `vocabulary`."""
    data: dict[str, Any] = {}
    if path is not None:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
        unknown = set(data) - {"model", "unet", "train"}
        if unknown:
            raise ValueError(f"{path}: unknown config tables {sorted(unknown)}")
    model = dict(data.get("model", {}))
    window = int(model.get("window", ModelConfig.window))
    sizes = {"channels": channels, "num_levels": window}
    if model.pop("conditioned", False):
        if not vocabulary:
            raise ValueError(
                "the config asks for a conditioned model, but the data has no action or style "
                "labels (MANIFEST.csv with content/style columns, or a .json beside each clip)"
            )
        model["vocabulary"] = vocabulary
        sizes |= {"num_actions": len(vocabulary.actions), "num_styles": len(vocabulary.styles)}
    unet = _build(UnetConfig, {**data.get("unet", {}), **sizes})
    model_cfg = _build(ModelConfig, {**model, "unet": unet})
    return model_cfg, _build(TrainConfig, dict(data.get("train", {})))


def _build(cls: Any, values: dict[str, Any]) -> Any:
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(values) - set(names)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields {sorted(unknown)}")
    kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
    return cls(**kwargs)
