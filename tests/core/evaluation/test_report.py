"""The evaluation metrics on constructed motion, where the right answer is known."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from tedi_core.cli import eval as eval_cli
from tedi_core.data.bvh import read_bvh, write_bvh
from tedi_core.data.motion import Motion
from tedi_core.data.rotations import euler_to_matrix
from tedi_core.data.skeleton import Skeleton
from tedi_core.evaluation import scores
from tedi_core.evaluation.bodyparts import BodyParts
from tedi_core.evaluation.features import (
    GEOMETRIC_NAMES,
    geometric_features,
    kinetic_features,
    window_starts,
)
from tedi_core.evaluation.markdown import _command
from tedi_core.evaluation.outpaint import outpaint_features, seam_frames
from tedi_core.evaluation.output import write_json
from tests.helpers.models import make_model

FPS = 30.0
# A humanoid in centimetres: the joints every metric looks for, named like the Bandai set.
HUMAN = (
    ("Hips", -1, (0, 0, 0)),
    ("Spine", 0, (0, 15, 0)),
    ("Chest", 1, (0, 15, 0)),
    ("Neck", 2, (0, 15, 0)),
    ("Head", 3, (0, 10, 0)),
    ("UpperArm_L", 2, (15, 10, 0)),
    ("LowerArm_L", 5, (25, 0, 0)),
    ("Hand_L", 6, (22, 0, 0)),
    ("UpperArm_R", 2, (-15, 10, 0)),
    ("LowerArm_R", 8, (-25, 0, 0)),
    ("Hand_R", 9, (-22, 0, 0)),
    ("UpperLeg_L", 0, (10, -5, 0)),
    ("LowerLeg_L", 11, (0, -40, 0)),
    ("Foot_L", 12, (0, -40, 0)),
    ("Toes_L", 13, (0, -5, 10)),
    ("UpperLeg_R", 0, (-10, -5, 0)),
    ("LowerLeg_R", 15, (0, -40, 0)),
    ("Foot_R", 16, (0, -40, 0)),
    ("Toes_R", 17, (0, -5, 10)),
)
STANDING = 90.0  # hip height with straight legs: feet 5 cm above y = 0


def human() -> Skeleton:
    names = tuple(n for n, _, _ in HUMAN)
    parents = tuple(p for _, p, _ in HUMAN)
    offsets = np.array([o for _, _, o in HUMAN], dtype=np.float64)
    return Skeleton(names, parents, offsets, (None,) * len(names), 0)


def dancing(frames: int, seed: int = 0, shift: int = 0) -> Motion:
    """Every joint swings on its own sine: a periodic motion (period 6 s) of `frames` frames."""
    skel = human()
    gen = torch.Generator().manual_seed(seed)
    phase = torch.rand(1, skel.num_joints, 3, generator=gen, dtype=torch.float64) * 6
    t = (torch.arange(frames, dtype=torch.float64) + shift)[:, None, None] / FPS
    angles = 0.4 * torch.sin(t * (2 * math.pi / 6) * (1 + torch.arange(3)) + phase)
    root = torch.zeros(frames, 3, dtype=torch.float64)
    root[:, 1] = STANDING
    return Motion(skel, euler_to_matrix(angles, "ZXY"), root, FPS)


def frozen(frames: int) -> Motion:
    pose = dancing(1)
    root = torch.zeros(frames, 3, dtype=torch.float64)
    root[:, 1] = STANDING
    root[:, 0] = torch.arange(frames) * 2.0  # gliding: a frozen pose that travels
    return Motion(pose.skeleton, pose.rotations.expand(frames, -1, -1, -1).clone(), root, FPS)


def test_body_parts_are_found_by_name_and_hierarchy() -> None:
    skel = human()
    parts = BodyParts.of(skel)
    name = skel.names.__getitem__
    assert name(parts.head) == "Head"
    assert [name(j) for j in parts.hands] == ["Hand_L", "Hand_R"]
    assert [name(j) for j in parts.elbows] == ["LowerArm_L", "LowerArm_R"]
    assert [name(j) for j in parts.knees] == ["LowerLeg_L", "LowerLeg_R"]
    assert [name(j) for j in parts.hips] == ["UpperLeg_L", "UpperLeg_R"]


def test_body_parts_of_the_cmu_skeleton(cmu_files: list[Path]) -> None:
    skel = Motion.from_bvh(read_bvh(cmu_files[0])).skeleton
    parts = BodyParts.of(skel)
    assert skel.names[parts.hands[0]] == "LeftHand"
    assert skel.names[parts.knees[1]] == "RightLeg"
    assert skel.names[parts.head] == "Head"


def test_a_frozen_pose_collapses_both_curves_to_zero() -> None:
    speed, variance = scores.collapse_curves(frozen(600))
    assert speed.shape == (9,) and variance.shape == (10,)
    assert float(speed.abs().max()) < 1e-9 and float(variance.abs().max()) < 1e-12
    moving_speed, moving_variance = scores.collapse_curves(dancing(600))
    assert float(moving_speed.min()) > 0.05 and float(moving_variance.min()) > 1e-4
    ref = scores.Reference.build([dancing(900, seed=s) for s in range(3)], window_seconds=1.0)
    row = scores.score([frozen(900)], ref)
    assert row["speed_ratio_min"] < 1e-9 and row["variance_ratio_last_minute"] < 1e-9


def test_fid_of_a_motion_with_itself_is_zero_and_a_time_shift_is_nearly_zero() -> None:
    motion = dancing(3600)
    other = dancing(3600, seed=7)
    for extract in (kinetic_features, geometric_features):
        feats = extract(motion, 30)
        stats = scores.FeatureStats.of(feats)
        own = stats.normalise(feats)
        shifted = stats.normalise(extract(dancing(3600, shift=11), 30))
        different = stats.normalise(extract(other, 30))
        # float error: square roots of the covariance's near-zero eigenvalues are ~sqrt(eps)
        assert abs(scores.frechet_distance(own, own)) < 1e-5
        fid_shift = scores.frechet_distance(shifted, own)
        assert 0 <= fid_shift < 0.05 * scores.frechet_distance(different, own)


def test_a_teleport_shows_up_as_peak_jerk_at_its_frame() -> None:
    motion = dancing(300)
    rotations = motion.rotations.clone()
    t = 150
    rotations[t:, 6] = rotations[t:, 6] @ euler_to_matrix(
        torch.tensor([0.0, 0.0, 0.8], dtype=torch.float64), "ZXY"
    )  # the left elbow snaps by 46 degrees between frames 149 and 150
    snapped = Motion(motion.skeleton, rotations, motion.root_positions, FPS)
    smooth = scores.transition_jerk(motion, [t], 0.0)["pj"]
    at = scores.transition_jerk(snapped, [t], 0.0)["pj"]
    elsewhere = scores.transition_jerk(snapped, [t + 60], 0.0)["pj"]
    assert at > 20 * smooth
    assert elsewhere < 1.5 * scores.transition_jerk(motion, [t + 60], 0.0)["pj"]
    assert scores.transition_jerk(snapped, [3], 0.0)["transitions"] == 0  # too near the start


def test_feet_sliding_at_a_known_speed_for_half_the_frames_give_a_known_ratio() -> None:
    pose = frozen(1)
    n = 301
    root = torch.zeros(n, 3, dtype=torch.float64)
    root[:, 1] = STANDING - 5.0  # the feet on the ground
    size = pose.skeleton.size()
    root[:151, 0] = torch.arange(151) * (1.0 * size / FPS)  # 1 size/s for 150 steps
    root[151:, 0] = root[150, 0]  # then still
    motion = Motion(pose.skeleton, pose.rotations.expand(n, -1, -1, -1).clone(), root, FPS)
    assert scores.foot_skate(motion) == pytest.approx(150 / 300)


def test_divergence_is_zero_for_one_seed_twice_and_positive_for_two() -> None:
    a, b = dancing(120), dancing(120, seed=3)
    assert float(scores.divergence_curve([a, a]).abs().max()) < 1e-12
    assert float(scores.divergence_curve([a, b]).min()) > 0.01
    with pytest.raises(ValueError, match="two streams"):
        scores.divergence_curve([a])


def test_features_have_one_row_per_window_and_the_documented_width() -> None:
    motion = dancing(300)
    assert window_starts(300, 120) == [0, 60, 120, 180]
    assert kinetic_features(motion, 120).shape == (4, 3 * motion.skeleton.num_joints)
    geo = geometric_features(motion, 120)
    assert geo.shape == (4, len(GEOMETRIC_NAMES))
    flags = geo[:, :17]
    assert bool(((flags >= 0) & (flags <= 1)).all())  # fractions of frames


def test_outpainting_keeps_the_primer_half_and_emits_the_requested_frames() -> None:
    model = make_model()
    k = model.config.window
    assert seam_frames(16, 60) == [16, 24, 32, 40, 48, 56]
    assert seam_frames(16, 30, primed=True) == [0, 8, 16, 24]
    primer = torch.randn(k, model.layout.channels, generator=torch.Generator().manual_seed(0))
    out = outpaint_features(model, 3 * k // 2 + 1, seeds=[0, 1], primer=primer)
    assert out.shape == (2, 3 * k // 2 + 1, model.layout.channels)
    assert bool(torch.isfinite(out).all())
    assert not torch.equal(out[0], out[1])  # one noise source per seed
    again = outpaint_features(model, 3 * k // 2 + 1, seeds=[0, 1], primer=primer)
    assert torch.equal(out, again)
    with pytest.raises(ValueError, match="primer needs"):
        outpaint_features(model, 10, seeds=[0], primer=primer[:2])


def test_metrics_cli_scores_bvh_files_against_a_reference_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ref_dir = tmp_path / "ref"
    ref_dir.mkdir()
    for seed in range(3):
        write_bvh(ref_dir / f"real_{seed}.bvh", dancing(400, seed=seed).to_bvh())
    generated = tmp_path / "gen.bvh"
    write_bvh(generated, frozen(400).to_bvh())
    code = eval_cli.main(
        [
            "metrics",
            "--generated",
            str(generated),
            "--reference",
            str(ref_dir),
            "--window-seconds",
            "1",
            "--transitions",
            "100,200",
            "--guide",
            f"{generated}@100",
            "--json",
        ]
    )
    out = json.loads(capsys.readouterr().out, parse_constant=_no_nan)
    assert code == 1 and out["frozen"] is True  # the frozen pose reads as frozen, loudly
    assert out["metrics"]["speed_ratio_min"] < 1e-6
    assert out["metrics"]["pj"] >= 0 and out["reference"]["joint_speed"] > 0
    # the frozen clip is its own guide: every pose matches, and nothing jerks into it
    assert out["metrics"]["guide_gen_joint_error"] < 1e-6
    assert out["metrics"]["guide_gen_pj_into_guide"] < 1e-6


def _no_nan(constant: str) -> None:
    raise AssertionError(f"{constant} in the JSON")


def test_metrics_cli_scores_clips_too_short_for_some_figures_and_says_why(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ref_dir = tmp_path / "ref"
    ref_dir.mkdir()
    for seed, frames in enumerate((300, 400, 500)):  # unequal lengths: no common last minute
        write_bvh(ref_dir / f"real_{seed}.bvh", dancing(frames, seed=seed).to_bvh())
    short = tmp_path / "short.bvh"
    write_bvh(short, dancing(40, seed=7).to_bvh())  # under one feature window of 1 s
    argv = ["metrics", "--generated", str(short), "--reference", str(ref_dir), "--json"]
    code = eval_cli.main([*argv, "--window-seconds", "2"])
    out = json.loads(capsys.readouterr().out, parse_constant=_no_nan)
    assert code == 0 and out["frozen"] is False
    assert out["metrics"]["fid_kinetic"] is None
    assert "feature windows" in out["unscored"]["fid_kinetic"]
    assert out["metrics"]["speed_ratio_min"] is None and out["metrics"]["jerk_p95"] > 0
    code = eval_cli.main(["metrics", "--generated", str(ref_dir), "--reference", str(ref_dir)])
    text = capsys.readouterr().out
    assert code == 0 and "speed_ratio_last_minute: not scored, the motions differ" in text


def test_metrics_cli_refuses_an_empty_folder_with_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = eval_cli.main(["metrics", "--generated", str(tmp_path), "--reference", str(tmp_path)])
    assert code == 2
    assert "no .bvh files" in capsys.readouterr().err


def test_a_kept_section_is_replaced_in_place_before_the_definitions(tmp_path: Path) -> None:
    from tedi_core.evaluation.markdown import (
        KEPT_END,
        KEPT_START,
        kept_section,
        replace_kept_section,
    )

    page = tmp_path / "evaluation.md"
    page.write_text("# Evaluation\n\n## Main table\n\n## Metric definitions\n\ntext\n")
    assert kept_section(page) == []
    replace_kept_section(page, ["## Labels", "first"])
    replace_kept_section(page, ["## Labels", "second"])
    once = page.read_text()
    replace_kept_section(page, ["## Labels", "second"])
    assert page.read_text() == once  # rewriting the same section changes nothing
    lines = once.splitlines()
    assert lines.count(KEPT_START) == 1 and "first" not in lines
    assert kept_section(page) == [KEPT_START, "## Labels", "second", KEPT_END]
    assert lines.index(KEPT_END) < lines.index("## Metric definitions")


def test_kept_sections_of_several_writers_live_side_by_side(tmp_path: Path) -> None:
    from tedi_core.evaluation.markdown import KEPT_END, kept_section, kept_start
    from tedi_core.evaluation.markdown import replace_kept_section as replace

    page = tmp_path / "evaluation.md"
    page.write_text("# Evaluation\n\n## Metric definitions\n")
    replace(page, ["## Labels", "one"])
    replace(page, ["## Response", "a"], writer="tedi-bench response")
    replace(page, ["## Response", "b"], writer="tedi-bench response")
    labels, response = kept_start("bench/labels.py"), kept_start("tedi-bench response")
    assert kept_section(page) == [
        *(labels, "## Labels", "one", KEPT_END),
        *(response, "## Response", "b", KEPT_END),
    ]
    replace(page, ["## Labels", "two"])  # each writer's in its place
    assert kept_section(page)[:4] == [labels, "## Labels", "two", KEPT_END]


def test_a_report_is_printed_and_written_where_asked(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    report = {"min_speed_vs_walk": 0.495, "streams": [{"action": "walk-left"}]}
    path = tmp_path / "deep" / "folder" / "report.json"
    write_json(report, path)
    assert json.loads(path.read_text()) == report
    assert json.loads(capsys.readouterr().out) == report
    write_json(report, None)  # printed only
    assert json.loads(capsys.readouterr().out) == report


def test_the_reports_command_names_the_checkpoints_it_ran() -> None:
    ran = {"tedi": "bundled default", "outpaint": "a/out.pt", "ablation": "b/stair.pt"}
    head, flags = _command(ran, 1)
    assert head.split()[:2] == ["tedi-eval", "report"]
    assert flags.split() == ["--outpaint", "a/out.pt", "--ablation", "b/stair.pt", "--threads", "1"]
    _, flags = _command({**ran, "tedi": "runs/x.pt"}, 2)
    assert flags.split()[:2] == ["--tedi", "runs/x.pt"] and flags.endswith("--threads 2")
