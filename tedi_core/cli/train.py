"""`tedi-train`: train a TEDi model on a folder of BVH files.

Every field of TrainConfig is also a flag (`--batch-size 16`, `--no-mirror`, ...): a flag wins
over the --config file's [train] value, which wins over the dataclass default. `--help` shows
each field's meaning and the value a run takes without the flag (`--config F --help`: F's).
Under `torchrun --nproc_per_node=N` the same command trains data-parallel.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import logging
import re
import sys
import textwrap
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from tedi_core.cli import add_version
from tedi_core.data.dataset import load_corpus
from tedi_core.data.features import FeatureLayout
from tedi_core.data.labels import Vocabulary
from tedi_core.model.config import TrainConfig, read_config
from tedi_core.model.distributed import init_distributed, shutdown
from tedi_core.model.train import Trainer

BUNDLED_CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def build_parser(config: str | None = None) -> argparse.ArgumentParser:
    """The parser; its help shows, per TrainConfig field, what it means and the value a run
    takes without the flag: the `config` file's [train] value if it sets one, else the
    dataclass default."""
    parser = argparse.ArgumentParser(
        prog="tedi-train",
        description=textwrap.fill(
            "Train a TEDi model. Writes RUN_DIR/train.csv, loss.png, last.pt (resumable) and "
            "model.pt (EMA weights, what tedi-generate and tedi-serve load).",
            78,
        ),
        epilog=_bundled_epilog(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_version(parser)
    parser.add_argument("--data", required=True, help="folder searched recursively for .bvh files")
    parser.add_argument("--out", required=True, help="run folder for logs and checkpoints")
    parser.add_argument("--config", help="TOML file with [model], [unet] and [train] tables")
    parser.add_argument("--resume", action="store_true", help="continue from RUN_DIR/last.pt")
    parser.add_argument("--device", default="auto", help="cpu, cuda, cuda:1 or auto (default)")
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_train_flags(parser, config)
    return parser


def _add_train_flags(parser: argparse.ArgumentParser, config: str | None) -> None:
    """One flag per TrainConfig field. A flag wins over the --config file's [train] value,
    which wins over the dataclass default."""
    table = _train_table(config)
    shown = (
        f"the value {config} sets (config: ...), else the dataclass default (default: ...)"
        if table
        else "TrainConfig's defaults; a --config file's [train] table overrides them (put "
        "--config F before --help to see F's values)"
    )
    group = parser.add_argument_group(
        "training settings",
        textwrap.fill(f"Each flag overrides one TrainConfig field. Shown: {shown}.", 78),
    )
    meanings = field_comments(TrainConfig)
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        value, where = (table[f.name], "config") if f.name in table else (f.default, "default")
        text = f"{meanings.get(f.name, f.name)} ({where}: {value!r})".replace("%", "%%")
        if f.type in ("bool", bool):
            group.add_argument(
                flag, dest=f.name, action=argparse.BooleanOptionalAction, default=None, help=text
            )
        else:
            kind = {"int": int, "float": float}.get(str(f.type), str)
            group.add_argument(flag, dest=f.name, type=kind, default=None, help=text)


def field_comments(cls: type) -> dict[str, str]:
    """Each field's trailing comment in `cls`'s source (what the field means), by name; a
    comment wrapped onto the next line still belongs to the field above it."""
    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    out: dict[str, str] = {}
    name: str | None = None
    for line in source.splitlines()[1:]:
        if match := re.match(r"    (\w+): [^#]*", line):
            name = match.group(1)
        elif not line.startswith(("        ", "    )")):  # not a wrapped field's next line
            name = None
        if name is not None and "  # " in line:
            out[name] = line.split("  # ", 1)[1].strip()
    return out


def _train_table(config: str | None) -> dict[str, Any]:
    """The [train] table of a config file; empty when there is none or it cannot be read
    (main reports that error when it reads the file for the run)."""
    if config is None:
        return {}
    try:
        with open(config, "rb") as fh:
            table = tomllib.load(fh).get("train", {})
    except (OSError, tomllib.TOMLDecodeError):
        return {}
    return dict(table) if isinstance(table, dict) else {}


def _bundled_epilog() -> str:
    """What each bundled config (tedi_core/configs) sets in its [train] table, where that
    differs from the dataclass default."""
    defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig)}
    rows = []
    for path in sorted(BUNDLED_CONFIGS.glob("*.toml")):
        table = _train_table(str(path))
        changed = " ".join(f"{k}={v!r}" for k, v in table.items() if defaults.get(k) != v)
        rows.append(textwrap.fill(f"{path.name}: {changed}", 78, subsequent_indent="    "))
    if not rows:
        return ""
    head = "bundled configs (tedi_core/configs): their [train] values unlike the defaults:"
    return "\n".join([head, *rows]).replace("%", "%%")


def _config_arg(argv: Sequence[str] | None) -> str | None:
    """--config, read ahead so that --help can show the file's values."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--config")
    known, _ = pre.parse_known_args(argv)
    config: str | None = known.config
    return config


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser(_config_arg(argv)).parse_args(argv)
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
