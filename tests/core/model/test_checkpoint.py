from __future__ import annotations

from collections import OrderedDict
from pathlib import Path

import pytest
import torch

from tedi_core.model.checkpoint import (
    FORMAT,
    CheckpointError,
    load_model,
    read_checkpoint,
    save_checkpoint,
)
from tests.helpers.checkpoints import tiny_checkpoint
from tests.helpers.synthetic import synthetic_clip


class Smuggled:
    pass


def test_save_then_load_gives_identical_outputs(tmp_path: Path) -> None:
    net = tiny_checkpoint(tmp_path / "m.pt").eval()
    model = load_model(tmp_path / "m.pt")
    x, levels = torch.randn(2, 49, 16), torch.randint(0, 16, (2, 16))
    with torch.no_grad():
        torch.testing.assert_close(model.network(x, levels), net(x, levels), rtol=0, atol=0)
    assert model.step == 3 and model.layout.channels == 49
    assert model.skeleton.names == synthetic_clip(8, 30.0, 0).skeleton.names


def test_a_pickled_object_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "evil.pt"
    torch.save({"format": FORMAT, "weights": Smuggled()}, path)
    with pytest.raises(CheckpointError, match="not a safe tedi checkpoint"):
        read_checkpoint(path)


def test_only_tensors_and_plain_data_are_written(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="Smuggled"):
        save_checkpoint(tmp_path / "x.pt", {"weights": OrderedDict(a=Smuggled())})


def test_other_files_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(1)}, path)
    with pytest.raises(CheckpointError, match="not a tedi-stream-checkpoint"):
        read_checkpoint(path)
    (tmp_path / "garbage.pt").write_bytes(b"\x00garbage")
    with pytest.raises(CheckpointError):
        read_checkpoint(tmp_path / "garbage.pt")


def test_a_checkpoint_missing_weights_is_a_clear_error(tmp_path: Path) -> None:
    tiny_checkpoint(tmp_path / "m.pt")
    data = read_checkpoint(tmp_path / "m.pt")
    data["weights"].pop(next(iter(data["weights"])))
    save_checkpoint(tmp_path / "broken.pt", {k: v for k, v in data.items() if k != "format"})
    with pytest.raises(CheckpointError, match="inconsistent"):
        load_model(tmp_path / "broken.pt")
