"""The traced network: the eager network's output, its errors, and streams bit for bit."""

from __future__ import annotations

import pytest
import torch

from tedi_core.model.traced import TracedNetwork
from tedi_core.sampling.sampler import RollingSampler
from tests.helpers.models import RUN, WALK, C, K, conditioned_model, make_model
from tests.helpers.sampling import frames


@pytest.mark.parametrize("batch", [1, 3, 8])
@torch.inference_mode()
def test_trace_equals_the_eager_network_for_any_batch(batch: int) -> None:
    net = make_model().network
    traced = TracedNetwork(net)
    levels = torch.randint(0, K, (batch, K))
    for cond in (net.embed_levels(levels), net.embed_levels(levels[:1])):  # per row, shared
        for _ in range(3):  # the trace is made once and reused across batch sizes
            x = torch.randn(batch, C, K)
            assert torch.equal(traced(x, cond=cond), net(x, cond=cond))
    assert len(traced._traces) == 1


@torch.inference_mode()
def test_trace_keeps_the_eager_checks() -> None:
    net = make_model().network
    traced = TracedNetwork(net)
    cond = net.embed_levels(torch.zeros(1, K, dtype=torch.long))
    with pytest.raises(ValueError, match="x must have shape"):
        traced(torch.randn(2, C + 1, K), cond=cond)
    wrong_batch = net.embed_levels(torch.zeros(3, K, dtype=torch.long))
    with pytest.raises(ValueError, match="cond was computed for batch 3"):
        traced(torch.randn(2, C, K), cond=wrong_batch)


def test_training_and_level_calls_run_the_eager_network() -> None:
    net = make_model().network
    traced = TracedNetwork(net)
    x = torch.randn(2, C, K, requires_grad=True)
    levels = torch.randint(0, K, (2, K))
    out = traced(x, cond=net.embed_levels(levels))  # gradients on: eager, differentiable
    out.sum().backward()
    assert x.grad is not None and not traced._traces
    with torch.inference_mode():
        assert torch.equal(traced(x.detach(), levels), net(x.detach(), levels))
    assert not traced._traces


def test_a_traced_sampler_gives_the_eager_streams() -> None:
    model = make_model()
    eager, traced = RollingSampler(model, 2), RollingSampler(model, 2, traced=True)
    traced.prepare()
    a = [eager.start(seed) for seed in range(3)]
    b = [traced.start(seed) for seed in range(3)]
    for _ in range(K):  # warm-up (eager levels) then steady steps (the trace)
        for x, y in zip(eager.step(a), traced.step(b), strict=True):
            assert torch.equal(x.frames, y.frames)
    assert traced.denoiser.network._traces


def test_a_traced_conditioned_sampler_gives_the_eager_guided_streams() -> None:
    model = conditioned_model()
    eager, traced = RollingSampler(model, 1), RollingSampler(model, 1, traced=True)
    for w in (0.0, 1.0, 2.5):
        one = frames(eager, eager.start(seed=4, labels=WALK, guidance=w), 30)
        stream = traced.start(seed=4, labels=WALK, guidance=w)
        assert torch.equal(frames(traced, stream, 30), one)
    switched = [s.start(seed=1, labels=WALK, guidance=2.0) for s in (eager, traced)]
    for sampler, stream in zip((eager, traced), switched, strict=True):
        frames(sampler, stream, 10)
        sampler.set_labels(stream, RUN)
    assert torch.equal(frames(eager, switched[0], 20), frames(traced, switched[1], 20))


def test_samplers_of_every_step_size_share_one_trace() -> None:
    """The engine traces its network once for all frames-per-step: the shared trace serves each
    sampler as its own trace would, and is made once."""
    model = make_model()
    shared = TracedNetwork(model.network)
    samplers = {s: RollingSampler(model, s, traced=shared) for s in (1, 2, 4)}
    for sampler in samplers.values():
        sampler.prepare()
    assert len(shared._traces) == 1
    for s, sampler in samplers.items():
        alone = RollingSampler(model, s, traced=True)
        assert torch.equal(frames(sampler, sampler.start(5), 24), frames(alone, alone.start(5), 24))
    assert len(shared._traces) == 1
    with pytest.raises(ValueError, match="must wrap this model's network"):
        RollingSampler(make_model(), 1, traced=shared)
