from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from tedi_core.bvh import read_bvh, write_bvh
from tedi_core.cli.generate import main
from tests.core.test_checkpoint import tiny_checkpoint
from tests.synthetic import synthetic_clip


@pytest.fixture(autouse=True)
def one_thread() -> object:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_generate_writes_a_bvh_of_the_model_skeleton(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tiny_checkpoint(tmp_path / "m.pt")
    out = tmp_path / "gen.bvh"
    png = tmp_path / "strip.png"
    args = [
        "--checkpoint",
        str(tmp_path / "m.pt"),
        "--seconds",
        "2",
        "--out",
        str(out),
        "--json",
        "--filmstrip",
        str(png),
    ]
    assert main(args) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    figures = json.loads(capsys.readouterr().out)
    assert figures["frames"] == 60 and figures["finite"] is True
    bvh = read_bvh(out)
    assert bvh.num_frames == 60 and tuple(bvh.names) == synthetic_clip(4, 30.0, 0).skeleton.names


def test_generate_continues_a_primer_from_its_last_root_position(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tiny_checkpoint(tmp_path / "m.pt")
    clip = synthetic_clip(40, 30.0, 1)
    write_bvh(tmp_path / "primer.bvh", clip.to_bvh())
    out = tmp_path / "gen.bvh"
    args = [
        "--checkpoint",
        str(tmp_path / "m.pt"),
        "--primer",
        str(tmp_path / "primer.bvh"),
        "--seconds",
        "1",
        "--frames-per-step",
        "2",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    assert read_bvh(out).num_frames == 30


def test_a_primer_of_another_skeleton_is_a_clear_error(
    tmp_path: Path, cmu_files: list[Path], capsys: pytest.CaptureFixture[str]
) -> None:
    tiny_checkpoint(tmp_path / "m.pt")
    args = [
        "--checkpoint",
        str(tmp_path / "m.pt"),
        "--primer",
        str(cmu_files[0]),
        "--out",
        str(tmp_path / "x.bvh"),
    ]
    assert main(args) == 2
    assert "not the model's" in capsys.readouterr().err
