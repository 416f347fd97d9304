from __future__ import annotations

import pytest
import torch

from tedi_core.data.augment import turn
from tedi_core.data.chaining import ClipChainer, smoothed_speed, trim_still_ends
from tedi_core.data.contacts import foot_contacts
from tedi_core.data.features import FeatureLayout, encode
from tests.helpers.synthetic import synthetic_clip


def clip_features(frames: int, seed: int) -> tuple[torch.Tensor, object]:
    motion = synthetic_clip(frames, 30.0, seed)
    contacts = foot_contacts(motion.global_positions(), motion.skeleton, motion.fps)
    return encode(motion, contacts).float(), motion.skeleton


def test_the_second_clip_is_turned_to_continue_the_first_heading() -> None:
    a, skel = clip_features(40, 0)
    b, _ = clip_features(40, 1)
    chainer = ClipChainer([a, b], skel, window=32, blend=4)  # type: ignore[arg-type]
    for angle in (0.3, -2.0, 3.0):
        turned = turn(b, torch.tensor(angle, dtype=torch.float64), chainer.top_joints)
        diff = chainer.heading(turned[5]) - chainer.heading(b[5])
        assert float(torch.remainder(diff - angle + torch.pi, 2 * torch.pi) - torch.pi) == (
            pytest.approx(0.0, abs=1e-5)
        )
    joined = chainer.join(a[-20:], b[:12])
    assert joined.shape == (32, a.shape[1])
    seam = joined[20]
    h_tail, h_head = chainer.heading(a[-1]), chainer.heading(seam)
    assert float(torch.cos(h_tail - h_head)) == pytest.approx(1.0, abs=1e-3)
    layout = FeatureLayout(skel.num_joints)  # type: ignore[attr-defined]
    torch.testing.assert_close(joined[:20], a[-20:])  # the tail is untouched
    # root displacements and contacts are the second clip's own (turned), never blended
    torch.testing.assert_close(joined[20:, layout.contacts], b[:12, layout.contacts])
    # the pose eases in: the first head frame sits closer to the tail's last pose than b's own
    pose = layout.rotations
    assert float((joined[20, pose] - a[-1, pose]).abs().max()) < float(
        (b[0, pose] - a[-1, pose]).abs().max()
    )
    torch.testing.assert_close(
        joined[-1, pose], turn(b, h_tail - chainer.heading(b[0]), chainer.top_joints)[11, pose]
    )


def test_sampled_windows_mix_two_clips_and_use_short_ones() -> None:
    a, skel = clip_features(10, 0)  # shorter than the window: unusable alone
    b, _ = clip_features(30, 1)
    chainer = ClipChainer([a, b], skel, window=32)  # type: ignore[arg-type]
    gen = torch.Generator().manual_seed(0)
    for _ in range(20):
        w = chainer.sample(gen)
        assert w.shape == (32, a.shape[1]) and bool(torch.isfinite(w).all())
    with pytest.raises(ValueError, match="two clips"):
        ClipChainer([a], skel, window=32)  # type: ignore[arg-type]


def test_still_ends_are_trimmed_to_the_frames_kept() -> None:
    moving, skel = clip_features(40, 2)
    still_start = moving[:1].repeat(30, 1)
    still_start[:, :2] = 0  # standing: no root displacement either
    still_end = moving[-1:].repeat(25, 1)
    still_end[:, :2] = 0
    clip = torch.cat([still_start, moving, still_end])
    speed = smoothed_speed(clip, skel, 30.0)  # type: ignore[arg-type]
    assert float(speed[:20].max()) < 0.01 and float(speed[40:60].min()) > 0.05
    cut = trim_still_ends(clip, speed, still=0.03, keep=5)
    # the smoothing window (15 frames) reaches 7 frames into each still end before it reads still
    assert 40 + 10 <= cut.shape[0] <= 40 + 10 + 2 * 8
    starts = [a for a in range(31) if torch.equal(clip[a : a + cut.shape[0]], cut)]
    assert starts and starts[0] + cut.shape[0] >= 70  # one slice holding every moving frame
    never = moving[:1].repeat(30, 1)
    never[:, :2] = 0
    v = smoothed_speed(never, skel, 30.0)  # type: ignore[arg-type]
    assert trim_still_ends(never, v, still=0.03, keep=5).shape[0] == 30  # never moves: kept
