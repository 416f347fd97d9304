"""Live locomotion commands in the sampler (tedi_core/sampling/command.py): the root follows
the ramp exactly, the facing turns, commands during a ramp are continuous, guides win, quick
label switches pace the root, and every refusal."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from tedi_core.sampling.command import (
    MAX_SPEED,
    MIN_RAMP,
    Command,
    CommandError,
    ease,
    wrap,
)
from tedi_core.sampling.inpainting import Controller, Guide
from tedi_core.sampling.sampler import COMMAND_LEAD, RollingSampler, Stream
from tests.helpers.models import TINY_GAITS, tiny_conditioned_model, tiny_model
from tests.helpers.sampling import frames


def settled(sampler: RollingSampler, seed: int = 0, labels: torch.Tensor | None = None) -> Stream:
    """A stream past its warm-up that has emitted 20 frames."""
    stream = sampler.start(seed, labels=labels)
    frames(sampler, stream, 20)
    return stream


def velocities(sampler: RollingSampler, raw: torch.Tensor) -> torch.Tensor:
    """(N, 2) the root's ground velocity of raw feature frames, units/s."""
    return raw[:, sampler.model.layout.root_xz].double() * sampler.model.config.fps


def raw_frames(sampler: RollingSampler, stream: Stream, count: int) -> torch.Tensor:
    return sampler.model.normalizer.denormalize(frames(sampler, stream, count))


def test_the_root_follows_the_ramp_exactly_from_the_frame_returned() -> None:
    sampler = RollingSampler(tiny_model())
    stream = settled(sampler)
    size = sampler.model.skeleton.size()
    head = stream.head
    frame = sampler.steer(stream, (0.0, 2.0 * size))
    assert frame == head + COMMAND_LEAD
    command = stream.command
    assert command is not None and command.ramp >= round(MIN_RAMP * sampler.model.config.fps)
    got = velocities(sampler, raw_frames(sampler, stream, 40))  # frames head..
    speed, heading, _ = command.target(torch.arange(frame, head + 40))
    assert speed is not None and heading is not None
    want = torch.stack([speed * heading.sin(), speed * heading.cos()], dim=1)
    assert torch.allclose(got[COMMAND_LEAD:], want, atol=1e-3 * size)
    assert torch.allclose(got[-5:], torch.tensor([[0.0, 2.0 * size]] * 5).double(), atol=1e-3)


def test_a_command_during_a_ramp_starts_where_the_ramp_is() -> None:
    sampler = RollingSampler(tiny_model())
    stream = settled(sampler, seed=1)
    size = sampler.model.skeleton.size()
    sampler.steer(stream, (0.0, 2.0 * size))
    frames(sampler, stream, 3)
    first = stream.command
    assert first is not None
    sampler.steer(stream, (2.0 * size, 0.0))  # a turn, mid-ramp
    second = stream.command
    assert second is not None
    speed, heading, _ = first.target(torch.tensor([second.frame]))
    assert speed is not None and heading is not None
    assert second.start_speed == pytest.approx(float(speed[0]))
    assert second.start_heading == pytest.approx(float(heading[0]))
    got = velocities(sampler, raw_frames(sampler, stream, 30))
    steps = (got[1:] - got[:-1]).norm(dim=1)
    assert float(steps.max()) < 0.5 * size  # no jump: at most a few tens of ms of acceleration


def test_the_facing_is_turned_to_the_goal() -> None:
    sampler = RollingSampler(tiny_model(), margin=0)  # the facing written up to the last pass
    stream = settled(sampler, seed=2)
    size = sampler.model.skeleton.size()
    sampler.steer(stream, (size, 0.0), facing=(0.0, -1.0))  # go along +x, face -z
    command = stream.command
    assert command is not None and command.goal_facing == pytest.approx(math.pi)
    first = stream.head
    raw = raw_frames(sampler, stream, 40)
    _, _, facing = command.target(torch.arange(first, first + 40))
    assert facing is not None
    got = sampler.steering.facing(raw.double())
    assert wrap(got - facing).abs().max() < 1e-3
    assert wrap(got[-5:] - math.pi).abs().max() < 1e-3


def test_guides_keep_their_own_root() -> None:
    sampler = RollingSampler(tiny_model())
    stream = settled(sampler, seed=3)
    size = sampler.model.skeleton.size()
    clip = raw_frames(sampler, sampler.start(9), 12)
    start = stream.head + sampler.margin + 5
    Controller(sampler, stream).schedule_guide(Guide(clip, start))
    sampler.steer(stream, (0.0, 3.0 * size))
    raw = raw_frames(sampler, stream, start - stream.head + 12)
    offset = start - (stream.head - raw.shape[0])
    held = raw[offset + sampler.margin : offset + 12]  # past the guide's way in: exact
    assert torch.allclose(held, clip[sampler.margin :], atol=1e-4)


def test_a_command_before_the_warm_up_is_in_force_at_once() -> None:
    sampler = RollingSampler(tiny_model())
    stream = sampler.start(4)
    size = sampler.model.skeleton.size()
    sampler.steer(stream, (0.0, size))  # the buffer is noise: nothing to ramp from
    command = stream.command
    assert command is not None and command.start_speed == pytest.approx(size)
    got = velocities(sampler, raw_frames(sampler, stream, 10))
    assert torch.allclose(got[1:], torch.tensor([[0.0, size]] * 9).double(), atol=1e-3)


def test_release_hands_the_motion_back_and_save_restore_keep_the_command() -> None:
    sampler = RollingSampler(tiny_model())
    stream = settled(sampler, seed=5)
    sampler.steer(stream, (10.0, 0.0))
    saved = stream.save()
    sampler.steer(stream, None)
    assert stream.command is None
    stream.restore(saved)
    assert stream.command is not None and stream.command.velocity == (10.0, 0.0)
    copy = Stream.from_json(stream.to_json(), torch.device("cpu"))
    assert copy.command == stream.command
    assert torch.equal(frames(sampler, copy, 5), frames(sampler, stream, 5))


def test_every_refusal_names_its_reason() -> None:
    sampler = RollingSampler(tiny_model())
    stream = settled(sampler)
    limit = MAX_SPEED * sampler.model.skeleton.size()
    with pytest.raises(CommandError, match="more than the limit"):
        sampler.steer(stream, (limit * 1.01, 0.0))
    with pytest.raises(CommandError, match="finite"):
        sampler.steer(stream, (math.nan, 0.0))
    with pytest.raises(CommandError, match="two numbers"):
        sampler.steer(stream, (1.0, 2.0, 3.0))
    with pytest.raises(CommandError, match=r"not \[0, 0\]"):
        sampler.steer(stream, (1.0, 0.0), facing=(0.0, 0.0))
    with pytest.raises(CommandError, match="pace"):
        sampler.steer(stream, None, pace=-1.0)
    assert stream.command is None


def test_a_command_round_trips_through_json_and_refuses_bad_values() -> None:
    command = Command(7, (1.0, 2.0), None, None, 0.5, 0.1, -0.2, 2.2, 0.46, 0.46, 12)
    assert Command.from_json(command.to_json()) == command
    bad = {**command.to_json(), "ramp": 0}
    with pytest.raises(ValueError, match="ramp"):
        Command.from_json(bad)
    bad = {**command.to_json(), "goal_speed": math.inf}
    with pytest.raises(ValueError, match="finite"):
        Command.from_json(bad)


def test_ease_and_wrap() -> None:
    t = torch.tensor([-1.0, 0.0, 0.5, 1.0, 2.0])
    assert ease(t).tolist() == [0.0, 0.0, 0.5, 1.0, 1.0]
    assert wrap(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert float(wrap(torch.tensor(-3 * math.pi / 2))) == pytest.approx(math.pi / 2)


def test_a_quick_label_switch_paces_the_root_at_the_actions_speed() -> None:
    model = tiny_conditioned_model()
    sampler = RollingSampler(model)
    vocab = model.config.vocabulary
    stream = settled(sampler, seed=6, labels=vocab.encode("walk", None))
    size = model.skeleton.size()
    head = stream.head
    frame, pace = sampler.switch_labels(stream, vocab.encode("run", None))
    assert frame == head + COMMAND_LEAD and pace == pytest.approx(TINY_GAITS["run"] * size)
    assert int(sampler.labels_in_force(stream, frame)[0]) == vocab.id("action", "run")
    speeds = velocities(sampler, raw_frames(sampler, stream, 40)).norm(dim=1)
    assert speeds[-5:].tolist() == pytest.approx([pace] * 5, rel=1e-3)
    sampler.steer(stream, (0.0, size))  # a commanded velocity stands through a switch
    _, none = sampler.switch_labels(stream, vocab.encode("walk", None))
    assert none is None and stream.command is not None and stream.command.velocity == (0.0, size)
    far = stream.head + sampler.k + 5  # beyond the buffer: planned, the command kept
    assert sampler.switch_labels(stream, vocab.encode("run", None), far) == (far, None)
    assert stream.label_plan and stream.command.velocity == (0.0, size)


def test_a_skeleton_without_named_legs_steers_the_root_but_not_the_facing() -> None:
    model = tiny_model()
    names = tuple(f"j{i}" for i in range(model.skeleton.num_joints))
    skeleton = dataclasses.replace(model.skeleton, names=names)
    sampler = RollingSampler(dataclasses.replace(model, skeleton=skeleton))
    stream = settled(sampler)
    size = skeleton.size()
    sampler.steer(stream, (size, 0.0))
    got = velocities(sampler, raw_frames(sampler, stream, 30))
    assert torch.allclose(got[-5:], torch.tensor([[size, 0.0]] * 5).double(), atol=1e-3)
    with pytest.raises(CommandError, match="no hips"):
        sampler.steer(stream, (size, 0.0), facing=(1.0, 0.0))
