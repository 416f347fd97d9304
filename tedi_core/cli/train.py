"""`tedi-train`: train a TEDi model on a folder of BVH files.

Every field of TrainConfig is also a flag (`--batch-size 16`, `--no-mirror`, ...) that overrides
the config file. Under `torchrun --nproc_per_node=N` the same command trains data-parallel.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from tedi_core.data.dataset import load_corpus
from tedi_core.data.features import FeatureLayout
from tedi_core.data.labels import Vocabulary
from tedi_core.model.config import TrainConfig, read_config
from tedi_core.model.distributed import init_distributed, shutdown
from tedi_core.model.train import Trainer


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tedi-train",
        description="Train a TEDi model. Writes RUN_DIR/train.csv, loss.png, last.pt (resumable) "
        "and model.pt (EMA weights, what tedi-generate and tedi-serve load).",
    )
    parser.add_argument("--data", required=True, help="folder searched recursively for .bvh files")
    parser.add_argument("--out", required=True, help="run folder for logs and checkpoints")
    parser.add_argument("--config", help="TOML file with [model], [unet] and [train] tables")
    parser.add_argument("--resume", action="store_true", help="continue from RUN_DIR/last.pt")
    parser.add_argument("--device", default="auto", help="cpu, cuda, cuda:1 or auto (default)")
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    group = parser.add_argument_group("training overrides (defaults from the config file)")
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        if f.type in ("bool", bool):
            group.add_argument(
                flag,
                dest=f.name,
                action=argparse.BooleanOptionalAction,
                default=None,
                help=f"default {f.default}",
            )
        else:
            kind = {"int": int, "float": float}.get(str(f.type), str)
            group.add_argument(
                flag, dest=f.name, type=kind, default=None, help=f"default {f.default}"
            )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(
        ("cuda" if torch.cuda.is_available() else "cpu") if args.device == "auto" else args.device
    )
    dist = init_distributed(device)
    if device.type == "cuda" and dist.world > 1:
        device = torch.device("cuda", dist.local_rank)
    try:
        corpus = load_corpus(args.data, progress=dist.is_main and not args.no_progress)
        channels = FeatureLayout.for_skeleton(corpus.skeleton).channels
        everything = Vocabulary.from_clip_labels(c.labels for c in corpus.clips)
        _, train_cfg = read_config(args.config, channels, everything)
        overrides: dict[str, Any] = {
            f.name: getattr(args, f.name)
            for f in dataclasses.fields(TrainConfig)
            if getattr(args, f.name) is not None
        }
        train_cfg = dataclasses.replace(train_cfg, **overrides)
        train_ids, _ = corpus.split(train_cfg.val_fraction)  # a model knows training labels only
        vocabulary = Vocabulary.from_clip_labels(corpus.clips[i].labels for i in train_ids)
        model_cfg, _ = read_config(args.config, channels, vocabulary)
        if abs(corpus.fps - model_cfg.fps) > 1e-6:
            corpus = load_corpus(args.data, fps=model_cfg.fps, progress=dist.is_main)
        trainer = Trainer(
            corpus,
            model_cfg,
            train_cfg,
            Path(args.out),
            dist,
            device,
            progress=not args.no_progress,
        )
        if dist.is_main:
            logging.info(
                "network: %.2f M parameters; %d training clips, %d validation clips",
                trainer.network.num_parameters() / 1e6,
                len(trainer.train_clips),
                len(trainer.val_clips),
            )
        trainer.run(resume=args.resume)
    except (FileNotFoundError, ValueError) as err:
        print(f"tedi-train: error: {err}", file=sys.stderr)
        return 2
    finally:
        shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
