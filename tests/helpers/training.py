"""A tiny training run: its config and a Trainer on a synthetic corpus, on the CPU."""

from __future__ import annotations

from pathlib import Path

import torch

from tedi_core.data.dataset import load_corpus
from tedi_core.model.config import TrainConfig, read_config
from tedi_core.model.distributed import DistInfo
from tedi_core.model.train import Trainer

TINY = """
[model]
window = 16
frames_per_step = [1, 2, 4]
[unet]
width = 16
multipliers = [1, 2]
res_blocks = 1
level_embed_dim = 32
norm_groups = 4
[train]
batch_size = 4
warmup_steps = 2
log_every = 2
val_every = 4
val_batches = 1
val_fraction = 0.3
"""


def trainer(data: Path, config: Path, out: Path, **overrides: object) -> Trainer:
    """A single-process CPU Trainer of the corpus in `data` with the config file `config`,
    writing to `out`; `overrides` replace fields of the [train] table."""
    corpus = load_corpus(data, cache_dir=out.parent / "cache", progress=False)
    model_cfg, train_cfg = read_config(config, channels=49)
    train_cfg = TrainConfig(**{**train_cfg.to_dict(), **overrides})
    return Trainer(
        corpus, model_cfg, train_cfg, out, DistInfo(), torch.device("cpu"), progress=False
    )
