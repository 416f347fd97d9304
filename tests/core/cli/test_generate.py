from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from tedi_core.cli.generate import main
from tedi_core.data.bvh import read_bvh, write_bvh
from tests.helpers.checkpoints import save_model, tiny_checkpoint
from tests.helpers.models import tiny_conditioned_model
from tests.helpers.synthetic import synthetic_clip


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


def run_npz(tmp_path: Path, name: str, *extra: str) -> dict[str, np.ndarray]:
    out = tmp_path / f"{name}.npz"
    args = ["--checkpoint", str(tmp_path / "m.pt"), "--frames", "40", "--out", str(out)]
    assert main([*args, *extra]) == 0
    with np.load(out) as data:
        return dict(data)


def test_npz_output_holds_features_root_path_and_quaternions(tmp_path: Path) -> None:
    tiny_checkpoint(tmp_path / "m.pt")
    data = run_npz(tmp_path, "gen")
    skel = synthetic_clip(4, 30.0, 0).skeleton
    assert data["features"].shape == (40, 49) and data["root_positions"].shape == (40, 3)
    assert data["rotations_quat"].shape == (40, 7, 4) and float(data["fps"]) == 30.0
    assert tuple(data["joint_names"]) == skel.names
    np.testing.assert_allclose(np.linalg.norm(data["rotations_quat"], axis=-1), 1, atol=1e-6)
    assert np.all(data["rotations_quat"][..., 0] >= 0)  # w first, w >= 0
    xz = np.cumsum(data["features"][:, :2], axis=0)  # decoded from the world origin
    np.testing.assert_allclose(data["root_positions"][:, [0, 2]], xz, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(data["root_positions"][:, 1], data["features"][:, 2], rtol=1e-6)


def test_guide_and_trajectory_change_only_frames_sharing_the_buffer_with_them(
    tmp_path: Path,
) -> None:
    # the tiny model is untrained, so the test shows the guide and the trajectory reached the
    # stream: frames popped before their first frame entered the buffer (K = 16) are untouched
    tiny_checkpoint(tmp_path / "m.pt")
    write_bvh(tmp_path / "guide.bvh", synthetic_clip(10, 30.0, 2).to_bvh())
    traj = {"start": 24, "xz": [[i * 2.0, 0.0] for i in range(10)], "height": [90.0] * 10}
    (tmp_path / "path.json").write_text(json.dumps(traj))
    plain = run_npz(tmp_path, "plain")["features"]
    guided = run_npz(tmp_path, "guided", "--guide", f"{tmp_path / 'guide.bvh'}@20")["features"]
    steered = run_npz(tmp_path, "steered", "--trajectory", str(tmp_path / "path.json"))
    for out, start in [(guided, 20), (steered["features"], 24)]:
        untouched = start - 16 + 2
        np.testing.assert_array_equal(out[:untouched], plain[:untouched])
        assert not np.allclose(out[untouched:], plain[untouched:])


def test_frames_and_seconds_are_exclusive(tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as e:
        main(["--frames", "10", "--seconds", "1", "--out", str(tmp_path / "x.bvh")])
    assert e.value.code == 2


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--guide", "no-frame.bvh"], "expected FILE.bvh@FRAME"),
        (["--guide", "{guide}@x"], "expected FILE.bvh@FRAME"),
        (["--guide", "{guide}@3"], "too late.*earliest start is 5"),
        (["--guide", "{guide}@10", "--guide", "{guide}@15"], "overlaps.*frames 15..19"),
        (["--trajectory", "{bad_json}"], "--trajectory .*bad.json"),
        (["--trajectory", "{late_path}"], "too late.*earliest start is 5"),
        (["--frames", "0"], "at least 1"),
    ],
)
def test_bad_guides_and_trajectories_are_clear_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    tiny_checkpoint(tmp_path / "m.pt")
    files = {
        "guide": tmp_path / "guide.bvh",
        "bad_json": tmp_path / "bad.json",
        "late_path": tmp_path / "late.json",
    }
    write_bvh(files["guide"], synthetic_clip(10, 30.0, 2).to_bvh())
    files["bad_json"].write_text("{not json")
    files["late_path"].write_text(json.dumps({"start": 2, "xz": [[0, 0], [1, 0]]}))
    extra = [e.format(**files) for e in extra]
    args = ["--checkpoint", str(tmp_path / "m.pt"), "--frames", "30"]
    assert main([*args, "--out", str(tmp_path / "x.npz"), *extra]) == 2
    err = capsys.readouterr().err
    assert re.search(f"tedi-generate: error: .*{message}", err), err
    assert not (tmp_path / "x.npz").exists()


def test_labels_and_switches_change_only_frames_sharing_the_buffer_with_them(
    tmp_path: Path,
) -> None:
    save_model(tiny_conditioned_model(), tmp_path / "m.pt")
    walk = run_npz(tmp_path, "walk", "--action", "walk", "--style", "happy")["features"]
    switched = run_npz(
        tmp_path, "switched", "--action", "walk", "--style", "happy", "--switch", "30:run"
    )["features"]
    untouched = 30 - 16 + 1
    np.testing.assert_array_equal(switched[:untouched], walk[:untouched])
    assert not np.allclose(switched[30:], walk[30:])
    # the style in force is kept: "30:run" is "30:run:happy", not "30:run:" (no style)
    kept = run_npz(
        tmp_path, "kept", "--action", "walk", "--style", "happy", "--switch", "30:run:happy"
    )
    np.testing.assert_array_equal(kept["features"], switched)
    cleared = run_npz(
        tmp_path, "cleared", "--action", "walk", "--style", "happy", "--switch", "30:run:"
    )
    assert not np.allclose(cleared["features"][30:], switched[30:])
    guided = run_npz(tmp_path, "guided", "--action", "walk", "--style", "happy", "--guidance", "3")
    assert not np.allclose(guided["features"], walk)
    plain = run_npz(tmp_path, "plain")["features"]
    assert not np.allclose(plain, walk)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--action", "fly"], "unknown action 'fly'; this model knows: run, walk, wave"),
        (["--style", "grumpy"], "unknown style 'grumpy'; this model knows: happy, tired"),
        (["--switch", "20:fly"], "unknown action 'fly'"),
        (["--switch", "x:run"], "expected N:ACTION"),
        (["--switch=-3:run"], "expected N:ACTION"),
        (["--guidance", "-1"], "guidance must lie in"),
        (["--guidance", "nan"], "guidance must lie in"),
    ],
)
def test_bad_labels_are_clear_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    save_model(tiny_conditioned_model(), tmp_path / "m.pt")
    args = ["--checkpoint", str(tmp_path / "m.pt"), "--frames", "10"]
    assert main([*args, "--out", str(tmp_path / "x.npz"), *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tedi-generate: error: ") and message in err, err
    assert not (tmp_path / "x.npz").exists()


def test_labels_for_an_unconditioned_model_are_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tiny_checkpoint(tmp_path / "m.pt")
    args = ["--checkpoint", str(tmp_path / "m.pt"), "--frames", "10", "--action", "walk"]
    assert main([*args, "--out", str(tmp_path / "x.npz")]) == 2
    assert "this model is not conditioned" in capsys.readouterr().err
