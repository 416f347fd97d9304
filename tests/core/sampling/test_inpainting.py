from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from torch import Tensor

from tedi_core.data.augment import turn
from tedi_core.data.normalizer import Normalizer
from tedi_core.data.primer import Primer
from tedi_core.model.checkpoint import TediModel
from tedi_core.sampling.generate import generate_features
from tedi_core.sampling.inpainting import (
    Controller,
    Guide,
    ScheduleError,
    Trajectory,
    trajectory_from_json,
)
from tedi_core.sampling.sampler import RollingSampler, Stream
from tests.helpers.models import C, ConstantDenoiser, K, SnapDenoiser, make_model

LAYOUT = make_model(ConstantDenoiser(torch.zeros(C, K))).layout


def far_apart_poses(frames: int) -> Tensor:
    return 5 * torch.randn(frames, C, generator=torch.Generator().manual_seed(3))


def started(model: TediModel | None = None, steps: int = 0) -> tuple[Controller, Stream]:
    sampler = RollingSampler(model or make_model(ConstantDenoiser(torch.zeros(C, K))))
    stream = sampler.start(seed=0)
    for _ in range(steps):
        sampler.step([stream])
    return Controller(sampler, stream), stream


def pin_at(stream: Stream, frame: int) -> tuple[Tensor, Tensor]:
    """(values (C,), mask (C,)) pinned at `frame`, inside the buffer or still pending."""
    if frame in stream.pending:
        values, mask, _ = stream.pending[frame]
        return values, mask
    pos = frame - stream.head
    if 0 <= pos < stream.pin_mask.shape[1]:
        return stream.pin_values[:, pos], stream.pin_mask[:, pos]
    return torch.zeros(C), torch.zeros(C, dtype=torch.bool)


def channels(*slices: slice) -> Tensor:
    mask = torch.zeros(C, dtype=torch.bool)
    for s in slices:
        mask[s] = True
    return mask


@pytest.mark.parametrize("s", [1, 2, 4])
def test_every_guide_frame_appears_in_the_output_exactly(s: int) -> None:
    # A guide's first `margin` frames (its way in) are pinned only at buffer positions >=
    # margin, never at position 0 where frames are popped: what comes out is the model's own
    # x0 prediction at position 0. So for them "appears exactly" is a claim about pin and
    # denoiser together (the later frames are strict pins: see the next test): the pin
    # steers the buffer frame through the posterior steps at positions >= margin, and a
    # denoiser that reads what the buffer holds then carries it through the margin unpinned.
    # The snapping denoiser is that denoiser made exact: the data are a resting pose and the
    # guide's poses, far apart, and each noisy frame is mapped to the pose it is a noised
    # copy of. A guide frame that reaches position margin - 1 as a noised copy of itself is
    # read back as the guide frame, and the last step to level -1 has posterior mean x0 and
    # variance 0, so it is emitted bit for bit.
    guide = far_apart_poses(8)
    model = make_model(SnapDenoiser(torch.cat([torch.zeros(1, C), guide])))
    out = generate_features(model, 40, seed=0, frames_per_step=s, guides=[Guide(guide, 20)])
    assert torch.equal(out[20:28], guide)
    unguided = generate_features(model, 40, seed=0, frames_per_step=s)
    assert not torch.equal(unguided[20:28], guide)  # the pins put it there, not the denoiser


@pytest.mark.parametrize("s", [1, 2])
def test_guide_frames_past_the_way_in_come_out_bit_for_bit_from_any_network(s: int) -> None:
    model = make_model()  # the tiny real Unet1D: it reproduces nothing by itself
    guide = far_apart_poses(12)
    out = generate_features(model, 48, seed=1, frames_per_step=s, guides=[Guide(guide, 24)])
    margin = RollingSampler(model).margin
    assert torch.equal(out[24 + margin : 36], guide[margin:])
    assert not torch.allclose(out[24 : 24 + margin], guide[:margin])  # the model's way in


def test_trajectory_displacements_past_the_way_in_come_out_exactly() -> None:
    model = make_model()
    layout = model.layout
    xz = torch.cumsum(torch.full((20, 2), 0.5), dim=0)
    out = generate_features(model, 48, seed=2, trajectory=Trajectory(20, xz))
    margin = RollingSampler(model).margin
    want = torch.diff(xz, dim=0)[margin - 1 :]  # displacements of frames 20 + margin ..
    torch.testing.assert_close(out[20 + margin : 40, layout.root_xz], want, rtol=0, atol=1e-5)


def test_a_guide_changes_only_the_frames_that_share_the_buffer_with_it() -> None:
    model = make_model()  # the tiny real Unet1D
    guide = Guide(far_apart_poses(4), 60)
    out = generate_features(model, 64, seed=5, guides=[guide])
    plain = generate_features(model, 64, seed=5)
    # frame 60 enters the buffer's top position once frame 60 - K has been popped; the frame
    # popped on that step is predicted from a buffer that never held the guide
    first_touched = 60 - K + 2
    assert torch.equal(out[:first_touched], plain[:first_touched])
    assert not torch.allclose(out[first_touched:60], plain[first_touched:60])


def test_overlapping_guides_are_refused_with_the_frames_that_overlap() -> None:
    ctl, _ = started()
    ctl.schedule_guide(Guide(torch.zeros(8, C), 20))  # frames 20..27
    with pytest.raises(ScheduleError, match=r"overlaps scheduled guides at frames 25\.\.27") as e:
        ctl.schedule_guide(Guide(torch.zeros(4, C), 25))
    assert e.value.earliest_frame == 28
    with pytest.raises(ScheduleError, match=r"frames 20\.\.21") as e:
        ctl.schedule_guide(Guide(torch.zeros(12, C), 10))
    assert e.value.earliest_frame == 28
    ctl.schedule_guide(Guide(torch.zeros(4, C), 28))  # right after it is fine
    ctl.schedule_guide(Guide(torch.zeros(5, C), 15))  # and right before it


def test_a_guide_inside_the_margin_or_in_the_past_is_refused_with_the_earliest_frame() -> None:
    ctl, stream = started(steps=K - 1 + 10)  # warmed up, frames 0..9 emitted
    assert stream.head == 10 and ctl.earliest_frame == 15
    for start in (14, 12, 3):
        with pytest.raises(ScheduleError, match=r"too late.*earliest start is 15") as e:
            ctl.schedule_guide(Guide(torch.zeros(4, C), start))
        assert e.value.earliest_frame == 15
    ctl.schedule_guide(Guide(torch.zeros(4, C), 15))
    with pytest.raises(ScheduleError) as e:
        ctl.schedule_guide(Guide(torch.zeros(4, C), 12))
    assert e.value.earliest_frame == 19  # too late, and 15..18 are taken


def test_guide_frames_are_never_written_over_the_primer() -> None:
    sampler = RollingSampler(make_model(ConstantDenoiser(torch.zeros(C, K))))
    stream = sampler.start(seed=0, primer=torch.randn(12, C))
    ctl = Controller(sampler, stream)
    with pytest.raises(ScheduleError) as e:
        ctl.schedule_guide(Guide(torch.zeros(4, C), -3))
    assert e.value.earliest_frame == 0


def test_a_turned_guide_is_pinned_turned_and_normalised() -> None:
    norm = Normalizer(torch.linspace(-1, 1, C), torch.linspace(0.5, 2, C))
    model = dataclasses.replace(make_model(ConstantDenoiser(torch.zeros(C, K))), normalizer=norm)
    ctl, stream = started(model)
    feats = torch.randn(3, C)
    ctl.schedule_guide(Guide(feats, 8, turn=True, heading=math.pi / 2))
    turned = turn(feats, torch.tensor(math.pi / 2, dtype=torch.float64), [0])
    assert not torch.allclose(turned, feats)
    for i in range(3):
        values, mask = pin_at(stream, 8 + i)
        assert bool(mask.all())
        torch.testing.assert_close(norm.denormalize(values), turned[i])


def test_a_trajectory_pins_only_root_displacements_and_heights() -> None:
    norm = Normalizer(torch.linspace(-1, 1, C), torch.linspace(0.5, 2, C))
    model = dataclasses.replace(make_model(ConstantDenoiser(torch.zeros(C, K))), normalizer=norm)
    ctl, stream = started(model)
    xz = torch.tensor([[0.0, 0.0], [1.0, 0.5], [2.5, 1.0], [4.0, 2.0], [5.0, 4.0], [7.0, 5.0]])
    height = torch.linspace(0.9, 1.0, 6)
    ctl.set_trajectory(Trajectory(13, xz, height))  # frames 13..15 in the buffer, 16.. pending
    assert 16 in stream.pending and 13 not in stream.pending
    root = channels(LAYOUT.root)
    _, first = pin_at(stream, 13)  # frame 12's position is not known: height only
    assert torch.equal(first, channels(LAYOUT.root_height))
    for i in range(1, 6):
        values, mask = pin_at(stream, 13 + i)
        assert torch.equal(mask, root)
        raw = norm.denormalize(values)
        torch.testing.assert_close(raw[LAYOUT.root_xz], xz[i] - xz[i - 1])
        torch.testing.assert_close(raw[LAYOUT.root_height], height[i : i + 1])
    assert not bool(pin_at(stream, 19)[1].any())


def test_a_trajectory_from_frame_zero_starts_from_the_primer_end() -> None:
    sampler = RollingSampler(make_model(ConstantDenoiser(torch.zeros(C, K))))
    stream = sampler.start(seed=0, primer=torch.randn(8, C))
    ctl = Controller(sampler, stream, origin=torch.tensor([3.0, -1.0]))
    ctl.set_trajectory(Trajectory(0, torch.tensor([[3.5, -1.0], [4.0, -0.5]])))
    values, mask = pin_at(stream, 0)
    assert torch.equal(mask, channels(LAYOUT.root_xz))
    torch.testing.assert_close(values[LAYOUT.root_xz], torch.tensor([0.5, 0.0]))


def test_a_trajectory_sent_in_pieces_pins_what_the_whole_one_would() -> None:
    xz = torch.cumsum(torch.randn(12, 2), 0)
    whole, whole_stream = started()
    whole.set_trajectory(Trajectory(8, xz))
    pieces, piece_stream = started()
    pieces.set_trajectory(Trajectory(8, xz[:5]))
    pieces.set_trajectory(Trajectory(13, xz[5:]))
    for frame in range(8, 20):
        for a, b in zip(pin_at(whole_stream, frame), pin_at(piece_stream, frame), strict=True):
            assert torch.equal(a, b)


def test_a_new_trajectory_replaces_the_part_of_the_old_one_it_overlaps() -> None:
    ctl, stream = started()
    ctl.set_trajectory(Trajectory(10, torch.zeros(10, 2), torch.ones(10)))  # frames 10..19
    ctl.set_trajectory(Trajectory(12, torch.ones(4, 2)))  # frames 12..15, no height
    assert torch.equal(pin_at(stream, 11)[1], channels(LAYOUT.root))  # older, before it
    _, mask = pin_at(stream, 12)  # predicted from the older path's frame 11: a jump of (1, 1)
    assert torch.equal(mask, channels(LAYOUT.root_xz))
    torch.testing.assert_close(pin_at(stream, 12)[0][LAYOUT.root_xz], torch.ones(2))
    for frame in (13, 14, 15):
        values, mask = pin_at(stream, frame)
        assert torch.equal(mask, channels(LAYOUT.root_xz))  # the old heights are gone
        assert torch.equal(values[LAYOUT.root_xz], torch.zeros(2))
    assert torch.equal(pin_at(stream, 16)[1], channels(LAYOUT.root))  # older, after it


@pytest.mark.parametrize("guide_first", [True, False])
def test_guide_frames_keep_every_channel_of_the_guide_over_a_trajectory(guide_first: bool) -> None:
    ctl, stream = started()
    feats = torch.randn(4, C)
    calls = [
        lambda: ctl.schedule_guide(Guide(feats, 20)),
        lambda: ctl.set_trajectory(Trajectory(15, torch.randn(15, 2), torch.ones(15))),
    ]
    for call in calls if guide_first else calls[::-1]:
        call()
    for i in range(4):
        values, mask = pin_at(stream, 20 + i)
        assert bool(mask.all()) and torch.equal(values, feats[i])
    assert torch.equal(pin_at(stream, 24)[1], channels(LAYOUT.root))
    assert torch.equal(pin_at(stream, 19)[1], channels(LAYOUT.root))


def test_a_trajectory_inside_the_margin_is_refused_with_the_earliest_frame() -> None:
    ctl, stream = started(steps=K - 1 + 3)
    assert stream.head == 3
    with pytest.raises(ScheduleError, match=r"too late.*earliest start is 8") as e:
        ctl.set_trajectory(Trajectory(6, torch.zeros(4, 2)))
    assert e.value.earliest_frame == 8
    assert not stream.pending and not bool(stream.pin_mask.any())  # nothing was pinned


def test_bad_guides_and_trajectories_are_refused() -> None:
    ctl, _ = started()
    with pytest.raises(ValueError, match="channels"):
        ctl.schedule_guide(Guide(torch.zeros(4, C + 1), 20))
    with pytest.raises(ValueError, match="only used with turn"):
        Guide(torch.zeros(4, C), 20, heading=1.0)
    with pytest.raises(ValueError, match="NaN"):
        Guide(torch.full((4, C), math.nan), 20)
    with pytest.raises(ValueError, match=r"xz must be \(L, 2\)"):
        Trajectory(10, torch.zeros(4, 3))
    with pytest.raises(ValueError, match=r"height must be \(4,\)"):
        Trajectory(10, torch.zeros(4, 2), torch.zeros(3))


def test_a_trajectory_is_read_from_json() -> None:
    traj = trajectory_from_json({"start": 7, "xz": [[0, 0], [1, 2]], "height": [0.9, 1.0]})
    assert traj.start == 7 and traj.xz.shape == (2, 2) and traj.height is not None
    assert trajectory_from_json({"start": 7, "xz": [[0, 0]]}).height is None
    for bad, match in [
        ([1, 2], "is an object"),
        ({"start": "7", "xz": [[0, 0]]}, "integer frame"),
        ({"start": 7, "xz": [[0, "a"]]}, "lists of numbers"),
        ({"start": 7, "xz": [0, 1]}, r"\(L, 2\)"),
    ]:
        with pytest.raises(ValueError, match=match):
            trajectory_from_json(bad)


def test_generate_features_keeps_its_positional_signature() -> None:
    model = make_model(ConstantDenoiser(torch.zeros(C, K)))
    primer = Primer(torch.zeros(8, C), torch.zeros(2))
    seen: list[int] = []
    out = generate_features(model, 6, 0, primer, 2, seen.append)
    assert out.shape == (6, C) and sum(seen) == 6
