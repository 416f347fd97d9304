"""Tests for tedi_core.sampling.stream: a stream's save and put back, and its JSON round trip."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from tedi_core.sampling.sampler import RollingSampler
from tedi_core.sampling.stream import Stream
from tests.helpers.models import tiny_conditioned_model

RUN = torch.tensor([1, 2])  # action, style ids of the tiny conditioned model


def labelled_stream(sampler: RollingSampler) -> Stream:
    """A stream with every kind of state: warmed, a smoothing history, a pin inside the buffer
    and one pending beyond it, labels and a planned change."""
    stream = sampler.start(seed=4, labels=torch.tensor([2, 0]), guidance=2.0)
    for _ in range(sampler.warmup_steps(stream) + 3):
        sampler.step([stream])
    values = torch.randn(sampler.channels, generator=torch.Generator().manual_seed(1))
    sampler.pin(stream, stream.head + 10, values)
    sampler.pin(stream, stream.head + sampler.k + 5, values, strict=True)
    sampler.set_labels(stream, RUN, stream.head + sampler.k + 3)
    return stream


def frames(sampler: RollingSampler, stream: Stream, steps: int) -> torch.Tensor:
    return torch.cat([sampler.step([stream])[0].frames for _ in range(steps)])


@pytest.fixture
def sampler() -> RollingSampler:
    return RollingSampler(tiny_conditioned_model(), 1, smoothing=2)


def test_a_restored_save_steps_as_if_nothing_had_happened(sampler: RollingSampler) -> None:
    stream = labelled_stream(sampler)
    twin = labelled_stream(sampler)
    saved = stream.save()
    frames(sampler, stream, 5)  # steps that are then undone, as after a failed batch
    sampler.set_labels(stream, torch.tensor([3, 1]))
    stream.restore(saved)
    assert torch.equal(frames(sampler, stream, 20), frames(sampler, twin, 20))
    assert stream.label_plan.keys() == twin.label_plan.keys()


def test_restore_and_the_json_cover_every_field(sampler: RollingSampler) -> None:
    stream = labelled_stream(sampler)
    assert set(stream.to_json()) == {f.name for f in dataclasses.fields(Stream)}
    saved = stream.save()
    before = stream.to_json()
    frames(sampler, stream, 5)
    assert stream.to_json() != before
    stream.restore(saved)
    assert stream.to_json() == before


def test_the_json_of_a_stream_continues_it_bit_for_bit(sampler: RollingSampler) -> None:
    stream = labelled_stream(sampler)
    data = json.loads(json.dumps(stream.to_json()))  # plain JSON, as a snapshot travels
    copy = sampler.check(Stream.from_json(data, sampler.device))
    assert copy.to_json() == stream.to_json()
    assert torch.equal(frames(sampler, copy, 40), frames(sampler, stream, 40))


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("buffer", torch.zeros(3, 3), "stream buffer has shape"),
        ("buffer", None, "not finite"),
        ("levels", None, r"levels must lie in \[0, "),
        ("warmup_stride", 0, "warmup_stride must lie"),
        ("head", -(10**6), "head -1000000 is below"),
        ("recent", torch.zeros(3, 1), "stream recent has shape"),
        ("labels", torch.zeros(3, 16, dtype=torch.long), "labels must be"),
        ("label_base", torch.tensor([0, 9]), "label_base row 1 holds ids outside"),
        ("label_plan", {10**6: torch.tensor([7, 0])}, "label_plan row 0 holds ids outside"),
        ("label_plan", {0: RUN}, "label_plan frames must lie beyond the buffer"),
        ("guidance", 99.0, "guidance must lie"),
    ],
)
def test_check_refuses_a_stream_the_sampler_cannot_step(
    sampler: RollingSampler, field: str, value: object, message: str
) -> None:
    stream = labelled_stream(sampler)
    if field == "buffer" and value is None:
        value = stream.buffer.clone()
        value[0, 0] = float("nan")
    if field == "levels" and value is None:
        value = stream.levels.clone()
        value[0] = sampler.k
    setattr(stream, field, value)
    with pytest.raises(ValueError, match=message):
        sampler.check(stream)


def test_from_json_refuses_a_tensor_of_another_dtype(sampler: RollingSampler) -> None:
    data = labelled_stream(sampler).to_json()
    data["levels"] = data["buffer"]  # float32 where int64 belongs
    with pytest.raises(ValueError, match="expected a tensor of dtype"):
        Stream.from_json(data, sampler.device)
