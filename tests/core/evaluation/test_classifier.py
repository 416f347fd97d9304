"""The motion classifier: inputs that ignore where the body stands, learning, scoring, the CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from tedi_core.cli import eval as eval_cli
from tedi_core.data.augment import Mirror
from tedi_core.data.bvh import write_bvh
from tedi_core.data.dataset import ClipInfo, Corpus, is_validation_file, load_corpus
from tedi_core.data.features import decode_motion, encode
from tedi_core.data.labels import LabelError, Vocabulary
from tedi_core.data.motion import Motion
from tedi_core.data.rotations import euler_to_matrix, rotation_about_y
from tedi_core.evaluation.classifier import (
    Classification,
    ClassifierConfig,
    MotionClassifier,
    Prediction,
    frame_inputs,
    frames_until_agreement,
    label_accuracy,
    mirror_inputs,
    train_classifier,
)
from tests.helpers.synthetic import legged_skeleton

FPS = 30.0
SPEED = 100.0  # cm/s, the walk's
TINY_SPLIT = 0.25  # the synthetic corpora hold few clips
TINY = ClassifierConfig(
    window=30, hop=10, width=16, steps=150, batch=32, eval_every=50, val_fraction=TINY_SPLIT
)


def synthetic(
    action: str, big: bool, frames: int = 90, seed: int = 0, turn: float = 0.0, crab: float = 0.0
) -> Motion:
    """The walk: legs swing and the root travels forward; the bob: both knees bend on the spot.
    `big` doubles the swing (the style). Heading and position are random per seed; a walk turns
    at `turn` rad/s and travels `crab` rad to the side of its facing."""
    skel = legged_skeleton()
    gen = torch.Generator().manual_seed(seed)
    heading, phase, x0, z0 = (torch.rand(4, generator=gen, dtype=torch.float64) * 6).tolist()
    t = torch.arange(frames, dtype=torch.float64) / FPS
    swing = (0.6 if big else 0.3) * torch.sin(2 * math.pi * 1.5 * t + phase)
    angles = torch.zeros(frames, skel.num_joints, 3, dtype=torch.float64)
    root = torch.zeros(frames, 3, dtype=torch.float64)
    root[:, 1] = 90.0
    if action == "walk":
        angles[:, skel.index("UpperLeg_L"), 1] = swing
        angles[:, skel.index("UpperLeg_R"), 1] = -swing
        travel = heading + turn * t + crab  # (N,)
        root[:, 0] = x0 * 100 + torch.cumsum(SPEED / FPS * torch.sin(travel), 0)
        root[:, 2] = z0 * 100 + torch.cumsum(SPEED / FPS * torch.cos(travel), 0)
    else:
        angles[:, skel.index("LowerLeg_L"), 1] = swing
        angles[:, skel.index("LowerLeg_R"), 1] = swing
        root[:, 0], root[:, 2] = x0 * 100, z0 * 100
    rotations = euler_to_matrix(angles, "ZXY")
    facing = heading + turn * t  # (N,)
    rotations[:, 0] = rotation_about_y(facing) @ rotations[:, 0]
    return Motion(skel, rotations, root, FPS)


def turned(motion: Motion, angle: float, shift: tuple[float, float]) -> Motion:
    """The same motion turned about the vertical axis and moved on the ground."""
    ry = rotation_about_y(torch.tensor(angle, dtype=torch.float64))
    rotations = motion.rotations.clone()
    rotations[:, 0] = ry @ rotations[:, 0]
    root = motion.root_positions @ ry.T + torch.tensor([shift[0], 0.0, shift[1]])
    return Motion(motion.skeleton, rotations, root, motion.fps)


LABELS = [("walk", True), ("walk", False), ("bob", True), ("bob", False)]


def clip_names(count: int, val_fraction: float) -> tuple[list[str], list[str]]:
    """`count` training and `count` validation file names under the corpus split."""
    names = [f"clip_{i:03d}.bvh" for i in range(400)]
    val = [n for n in names if is_validation_file(n, val_fraction)][:count]
    return [n for n in names if n not in val][:count], val


def synthetic_corpus(clips_per_split: int = 16) -> Corpus:
    train, val = clip_names(clips_per_split, TINY_SPLIT)
    clips, feats = [], []
    for i, name in enumerate(train + val):
        action, big = LABELS[i % len(LABELS)]
        motion = synthetic(action, big, seed=i)
        feats.append(encode(motion, torch.zeros(motion.num_frames, 4)).float())
        style = "big" if big else "small"
        clips.append(ClipInfo(name, FPS, motion.num_frames, {"content": action, "style": style}))
    return Corpus("synthetic", FPS, legged_skeleton(), tuple(clips), tuple(feats), ())


@pytest.fixture(scope="module")
def trained() -> MotionClassifier:
    torch.set_num_threads(1)
    return train_classifier(synthetic_corpus(), TINY, progress=False)


def test_inputs_do_not_depend_on_where_the_body_stands_or_faces() -> None:
    motion = synthetic("walk", True, seed=3)
    moved = turned(motion, 2.0, (300.0, -150.0))
    torch.testing.assert_close(frame_inputs(moved), frame_inputs(motion), atol=1e-9, rtol=0)


def test_walking_straight_reads_as_forward_speed_without_turning() -> None:
    motion = synthetic("walk", False, seed=5)
    size = motion.skeleton.size()
    velocity = frame_inputs(motion)[:, -3:]  # lateral, forward (sizes/s), turning (rad/s)
    expected = torch.tensor([0.0, SPEED / size, 0.0], dtype=torch.float64).expand_as(velocity)
    torch.testing.assert_close(velocity, expected, atol=1e-9, rtol=0)
    turning = frame_inputs(synthetic("walk", False, seed=5, turn=0.8))[:, -1]
    torch.testing.assert_close(turning, torch.full_like(turning, 0.8), atol=1e-9, rtol=0)


def test_mirrored_inputs_are_the_inputs_of_the_mirrored_motion() -> None:
    motion = synthetic("walk", True, seed=7, turn=0.8, crab=0.5)
    inputs = frame_inputs(motion)
    assert inputs[:, -3].abs().min() > 0.1 and inputs[:, -1].abs().min() > 0.1  # side, turn
    feats = encode(motion, torch.zeros(motion.num_frames, 4))
    mirror = Mirror.for_skeleton(motion.skeleton, motion.rotations)
    mirrored = decode_motion(mirror(feats), motion.skeleton, FPS)
    expected = frame_inputs(mirrored)
    torch.testing.assert_close(mirror_inputs(inputs, motion.skeleton), expected)


def test_classifier_learns_two_clearly_different_motions_and_their_styles(
    trained: MotionClassifier,
) -> None:
    assert trained.vocabulary == Vocabulary(("bob", "walk"), ("big", "small"))
    assert trained.report["action_accuracy"] == 1.0
    assert trained.report["style_accuracy"] >= 0.9
    fresh = synthetic("walk", False, seed=99)
    accuracy = label_accuracy(trained, fresh, "walk", "small")
    assert accuracy.action == 1.0 and accuracy.style is not None and accuracy.style >= 0.5
    assert label_accuracy(trained, fresh, "bob").action == 0.0
    with pytest.raises(LabelError, match="unknown action 'run'"):
        label_accuracy(trained, fresh, "run")


def test_features_and_motion_classify_alike(trained: MotionClassifier) -> None:
    motion = synthetic("bob", True, seed=42)
    feats = encode(motion, torch.zeros(motion.num_frames, 4))
    a, b = trained.classify(motion, hop=5), trained.classify(feats, hop=5)
    assert a.starts.tolist() == list(range(0, 90 - 30 + 1, 5))
    torch.testing.assert_close(a.prediction.action_probs, b.prediction.action_probs)


def test_save_load_round_trip_is_exact(trained: MotionClassifier, tmp_path: Path) -> None:
    trained.save(tmp_path / "clf.pt")
    back = MotionClassifier.load(tmp_path / "clf.pt")
    assert torch.load(tmp_path / "clf.pt", weights_only=True)["kind"] == "motion-classifier/1"
    assert (back.config, back.vocabulary, back.fps, back.report) == (
        trained.config,
        trained.vocabulary,
        trained.fps,
        trained.report,
    )
    windows = frame_inputs(synthetic("walk", True, seed=11)).float().unfold(0, 30, 7)
    before = trained.predict(windows.transpose(1, 2))
    after = back.predict(windows.transpose(1, 2))
    assert torch.equal(before.action_probs, after.action_probs)
    assert torch.equal(before.style_probs, after.style_probs)


def test_frames_until_counts_from_the_switch_to_the_end_of_the_first_agreeing_window() -> None:
    action = torch.tensor([1, 1, 1, 2, 1, 2, 2, 2, 1, 1])  # window i spans frames i .. i + 4
    probs = torch.zeros(10, 3)
    found = Classification(torch.arange(10), 5, Prediction(probs, probs, action, action))
    assert found.frames_until(2, switch_frame=4) == 3  # window 3 ends on frame 7
    assert found.frames_until(2, switch_frame=4, hold=2) == 5  # windows 5 and 6 agree
    assert found.frames_until(2, switch_frame=8) == 1  # window 4 (ends on 8) says 1
    assert found.frames_until(2, switch_frame=4, hold=4) is None  # never four in a row
    assert found.frames_until(2, switch_frame=4, until=7) is None  # window 3 ends on 7
    assert found.frames_until(1, switch_frame=4) == 0  # window 0 ends on the switch frame


def test_frames_until_agreement_after_a_switch_is_within_a_window(
    trained: MotionClassifier,
) -> None:
    bob, walk = synthetic("bob", True, seed=1), synthetic("walk", True, seed=2)
    rotations = torch.cat([bob.rotations, walk.rotations])
    root = torch.cat([bob.root_positions, walk.root_positions])
    stitched = Motion(bob.skeleton, rotations, root, FPS)
    frames = frames_until_agreement(trained, stitched, switch_frame=90, action="walk")
    assert frames is not None and 0 <= frames < trained.config.window
    assert frames_until_agreement(trained, stitched, 90, "bob", until=90) is None


def write_bvh_corpus(folder: Path) -> Path:
    folder.mkdir()
    train, val = clip_names(12, 0.1)  # the CLI trains with the default split
    for i, name in enumerate(train + val):
        action, big = LABELS[i % len(LABELS)]
        write_bvh(folder / name, synthetic(action, big, seed=i).to_bvh())
        labels = {"content": action, "style": "big" if big else "small"}
        (folder / name).with_suffix(".json").write_text(json.dumps(labels))
    return folder


def test_cli_trains_once_then_scores_from_the_cache(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("TEDI_CACHE_DIR", str(tmp_path / "cache"))
    data = write_bvh_corpus(tmp_path / "data")
    write_bvh(tmp_path / "gen.bvh", synthetic("walk", True, frames=120, seed=50).to_bvh())
    base = ["--data", str(data), "--steps", "40", "--json"]
    assert eval_cli.main(["classifier", *base]) == 0
    real = json.loads(capsys.readouterr().out)
    assert real["steps"] == 40 and set(real["per_action"]) <= {"walk", "bob"}
    cached = list((tmp_path / "cache").glob("classifier-*.pt"))
    assert len(cached) == 1
    gen = ["--generated", str(tmp_path / "gen.bvh"), "--action", "walk", "--hop", "20"]
    assert eval_cli.main(["classify", *base, *gen]) == 0
    out = json.loads(capsys.readouterr().out)
    (row,) = out["files"]
    assert row["windows"] == (120 - 60) // 20 + 1
    assert 0.0 <= row["action_accuracy"] <= 1.0 and row["style_accuracy"] is None
    assert math.isclose(sum(row["shares"]["action"].values()), 1.0)
    assert out["real"]["action_accuracy"] == real["action_accuracy"]
    assert list((tmp_path / "cache").glob("classifier-*.pt")) == cached
    assert eval_cli.main(["classify", *base, *gen[:2], "--action", "run"]) == 2
    assert "unknown action 'run'" in capsys.readouterr().err


@pytest.mark.slow
def test_real_data_smoke(bandai_dir: Path) -> None:
    corpus = load_corpus(bandai_dir, progress=False)
    train_ids, val_ids = corpus.split(0.1)
    clf = train_classifier(corpus, ClassifierConfig(steps=60, eval_every=30), progress=False)
    assert clf.vocabulary == Vocabulary.from_clip_labels(corpus.clips[i].labels for i in train_ids)
    assert clf.report["action_accuracy"] > 0.3  # the most common action is under 0.2
    clip = next(i for i in val_ids if corpus.features[i].shape[0] >= 120)
    found = clf.classify(corpus.features[clip], hop=30)
    assert found.starts.tolist() == list(range(0, corpus.features[clip].shape[0] - 59, 30))
    motion = decode_motion(corpus.features[clip].double(), corpus.skeleton, corpus.fps)
    mirrored = Mirror.for_skeleton(corpus.skeleton, motion.rotations)(corpus.features[clip])
    expected = frame_inputs(decode_motion(mirrored.double(), corpus.skeleton, corpus.fps))
    got = mirror_inputs(frame_inputs(motion), corpus.skeleton)
    # exact up to the skeleton's own asymmetry: left and right bones differ by under a millimetre
    torch.testing.assert_close(got, expected, atol=1e-3, rtol=0)
