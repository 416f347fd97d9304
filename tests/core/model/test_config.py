from __future__ import annotations

from pathlib import Path

import pytest

from tedi_core.model.config import ModelConfig, TrainConfig, read_config


def test_defaults_tie_levels_to_the_window_and_channels_to_the_data() -> None:
    model, train = read_config(None, channels=139)
    assert model.unet.num_levels == model.window == 96
    assert model.unet.channels == 139
    assert train == TrainConfig()


def test_toml_overrides_each_table(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text(
        "[model]\nwindow = 64\nframes_per_step = [1, 2]\n"
        "[unet]\nwidth = 32\nmultipliers = [1, 2]\n"
        "[train]\nsteps = 7\nloss = 'l2'\n"
    )
    model, train = read_config(path, channels=10)
    assert (model.window, model.frames_per_step, model.unet.num_levels) == (64, (1, 2), 64)
    assert (model.unet.width, model.unet.multipliers) == (32, (1, 2))
    assert (train.steps, train.loss) == (7, "l2")
    assert ModelConfig.from_dict(model.to_dict()) == model


def test_unknown_fields_and_tables_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[train]\nstepz = 3\n")
    with pytest.raises(ValueError, match="stepz"):
        read_config(path, channels=10)
    path.write_text("[trian]\nsteps = 3\n")
    with pytest.raises(ValueError, match="trian"):
        read_config(path, channels=10)


def test_window_must_suit_frames_per_step_and_downsampling(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[model]\nwindow = 90\nframes_per_step = [1, 4]\n")
    with pytest.raises(ValueError, match="multiple"):
        read_config(path, channels=10)
    with pytest.raises(ValueError, match="p_random"):
        TrainConfig(p_random=1.5)
