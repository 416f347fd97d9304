from __future__ import annotations

import json
from pathlib import Path

import pytest

from tedi_core.cli.data import main
from tedi_core.data.bvh import read_bvh, write_bvh
from tests.helpers.synthetic import synthetic_clip


@pytest.fixture()
def folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("TEDI_CACHE_DIR", str(tmp_path / "cache"))
    out = tmp_path / "data"
    out.mkdir()
    for i, frames in enumerate((50, 100, 200)):
        write_bvh(out / f"c{i}.bvh", synthetic_clip(frames, 30.0, seed=i).to_bvh())
    return out


def test_inspect_json_reports_clips_frames_and_windows(
    folder: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert (
        main(
            ["inspect", str(folder), "--window", "64", "--window", "128", "--stride", "8", "--json"]
        )
        == 0
    )
    report = json.loads(capsys.readouterr().out)
    assert report["clips"] == 3 and report["frames"] == 350
    assert report["skeleton"]["joints"] == 7 and report["skeleton"]["root_motion_joint"] == "Hips"
    by_k = {w["window"]: w for w in report["windows"]}
    assert by_k[64]["clips_kept"] == 2 and by_k[64]["frames_kept"] == 300
    assert by_k[64]["windows"] == (100 - 64) // 8 + 1 + (200 - 64) // 8 + 1
    assert by_k[128]["clips_kept"] == 1


def test_inspect_text_output(folder: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inspect", str(folder)]) == 0
    out = capsys.readouterr().out
    assert "3 clips, 350 frames" in out and "root motion on 'Hips'" in out


def test_convert_resamples_and_keeps_the_channel_layout(
    cmu_files: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "walk30.bvh"
    assert main(["convert", str(cmu_files[0]), str(out), "--fps", "30"]) == 0
    src, dst = read_bvh(cmu_files[0]), read_bvh(out)
    assert dst.num_frames == (src.num_frames - 1) // 4 + 1
    assert abs(dst.fps - 30.0) < 1e-3
    assert [j.channels for j in dst.joints] == [j.channels for j in src.joints]
    assert "-> " in capsys.readouterr().out


def test_missing_folder_is_a_clean_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["inspect", str(tmp_path / "nope")]) == 2
    assert "no such folder" in capsys.readouterr().err


def test_help_lists_both_commands(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "inspect" in out and "convert" in out
