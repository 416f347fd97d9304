"""tedi-train's help tells each training flag's meaning and the value a run takes without it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from tedi_core.cli.train import BUNDLED_CONFIGS, build_parser, field_comments, main
from tedi_core.model.config import TrainConfig


def _help(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as done:
        main([*argv, "--help"])
    assert done.value.code == 0
    return " ".join(capsys.readouterr().out.split())  # argparse's wrapping undone


def test_every_train_field_has_its_meaning_from_the_dataclass() -> None:
    comments = field_comments(TrainConfig)
    assert set(comments) == {f.name for f in dataclasses.fields(TrainConfig)}
    assert comments["p_random"].startswith("probability that a sample")  # a wrapped comment
    assert comments["steps"].startswith("optimiser steps in total")


def test_help_shows_the_dataclass_defaults_and_says_a_config_overrides_them(
    capsys: pytest.CaptureFixture[str],
) -> None:
    text = _help([], capsys)
    assert "--steps STEPS optimiser steps in total" in text
    assert "(default: 20000)" in text
    assert "a --config file's [train] table overrides them" in text
    assert "default.toml: steps=6000" in text  # what the bundled configs set


def test_help_with_a_config_shows_the_values_the_run_will_use(
    capsys: pytest.CaptureFixture[str],
) -> None:
    config = str(BUNDLED_CONFIGS / "default.toml")
    text = _help(["--config", config], capsys)
    assert "(config: 6000)" in text and "(default: 20000)" not in text
    assert "(config: 1000)" in text  # val_every
    assert "(default: 4)" in text  # stride: not in the file


def test_a_flag_value_is_parsed_over_the_config(tmp_path: Path) -> None:
    config = tmp_path / "c.toml"
    config.write_text("[train]\nsteps = 10\n")
    args = build_parser(str(config)).parse_args(["--data", "d", "--out", "o", "--steps", "3"])
    assert args.steps == 3 and args.batch_size is None
