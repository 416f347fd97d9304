"""The network in ONNX Runtime: the eager network's output within float32 rounding, its errors,
its cache, and whole streams (plain, guided, every step size) within the stream tolerance."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from tedi_core.model.onnx import OnnxNetwork, network_digest
from tedi_core.sampling.sampler import RollingSampler
from tests.helpers.models import RUN, WALK, C, K, conditioned_model, make_model
from tests.helpers.sampling import frames
from tests.helpers.tolerances import ONE_PASS, STREAM_FEATURES


@pytest.fixture
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One folder of exported graphs for these tests (the tiny models are seeded: one export)."""
    return tmp_path_factory.getbasetemp() / "onnx-cache"


@pytest.mark.parametrize("batch", [1, 3, 8])
@torch.inference_mode()
def test_onnx_equals_the_eager_network_for_any_batch(batch: int, cache: Path) -> None:
    net = make_model().network
    onnx = OnnxNetwork(net, K, cache=cache)
    levels = torch.randint(0, K, (batch, K))
    for cond in (net.embed_levels(levels), net.embed_levels(levels[:1])):  # per row, shared
        for _ in range(3):
            x = torch.randn(batch, C, K)
            out = onnx(x, cond=cond)
            assert out.dtype == torch.float32 and out.shape == (batch, C, K)
            torch.testing.assert_close(out, net(x, cond=cond), **ONE_PASS)


@torch.inference_mode()
def test_onnx_keeps_the_eager_checks(cache: Path) -> None:
    net = make_model().network
    onnx = OnnxNetwork(net, K, cache=cache)
    cond = net.embed_levels(torch.zeros(1, K, dtype=torch.long))
    with pytest.raises(ValueError, match="x must have shape"):
        onnx(torch.randn(2, C + 1, K), cond=cond)
    wrong_batch = net.embed_levels(torch.zeros(3, K, dtype=torch.long))
    with pytest.raises(ValueError, match="cond was computed for batch 3"):
        onnx(torch.randn(2, C, K), cond=wrong_batch)


def test_training_level_and_bfloat16_calls_run_the_eager_network(cache: Path) -> None:
    net = make_model().network
    onnx = OnnxNetwork(net, K, cache=cache)
    x = torch.randn(2, C, K, requires_grad=True)
    levels = torch.randint(0, K, (2, K))
    out = onnx(x, cond=net.embed_levels(levels))  # gradients on: eager, differentiable
    out.sum().backward()
    assert x.grad is not None
    with torch.inference_mode():
        assert torch.equal(onnx(x.detach(), levels), net(x.detach(), levels))
        cond = net.embed_levels(levels)
        with torch.autocast("cpu", torch.bfloat16):
            assert torch.equal(onnx(x.detach(), cond=cond), net(x.detach(), cond=cond))


def test_the_graph_is_cached_by_the_weights(cache: Path) -> None:
    net = make_model().network
    first = OnnxNetwork(net, K, cache=cache)
    stamp = first.path.stat().st_mtime_ns
    assert OnnxNetwork(net, K, cache=cache).path == first.path  # the same weights: no export
    assert first.path.stat().st_mtime_ns == stamp
    other = make_model().network
    with torch.no_grad():
        next(other.parameters()).add_(1.0)
    assert network_digest(other, K) != network_digest(net, K)
    assert all(p.suffix == ".onnx" for p in cache.iterdir())  # one file each, no half file left


def test_an_onnx_sampler_gives_the_eager_streams(cache: Path) -> None:
    model = make_model()
    onnx = OnnxNetwork(model.network, K, cache=cache)
    eager, fast = RollingSampler(model, 2), RollingSampler(model, 2, backend=onnx)
    assert (eager.backend, fast.backend) == ("torch", "onnx")
    fast.prepare()
    a = [eager.start(seed) for seed in range(3)]
    b = [fast.start(seed) for seed in range(3)]
    for _ in range(K):  # warm-up (eager levels) then steady steps (ONNX Runtime)
        for x, y in zip(eager.step(a), fast.step(b), strict=True):
            torch.testing.assert_close(y.frames, x.frames, **STREAM_FEATURES)


def test_an_onnx_conditioned_sampler_gives_the_eager_guided_streams(cache: Path) -> None:
    model = conditioned_model()
    onnx = OnnxNetwork(model.network, K, cache=cache)
    eager, fast = RollingSampler(model, 1), RollingSampler(model, 1, backend=onnx)
    for w in (0.0, 1.0, 2.5):
        one = frames(eager, eager.start(seed=4, labels=WALK, guidance=w), 30)
        stream = fast.start(seed=4, labels=WALK, guidance=w)
        torch.testing.assert_close(frames(fast, stream, 30), one, **STREAM_FEATURES)
    switched = [s.start(seed=1, labels=WALK, guidance=2.0) for s in (eager, fast)]
    for sampler, stream in zip((eager, fast), switched, strict=True):
        frames(sampler, stream, 10)
        sampler.set_labels(stream, RUN)
    torch.testing.assert_close(
        frames(fast, switched[1], 20), frames(eager, switched[0], 20), **STREAM_FEATURES
    )


def test_samplers_of_every_step_size_share_one_session(cache: Path) -> None:
    """The engine exports its network once for all frames-per-step: the shared session serves
    each sampler as the eager network would, and a stream is the same run to run."""
    model = make_model()
    shared = OnnxNetwork(model.network, K, cache=cache)
    for s in (1, 2, 4):
        sampler = RollingSampler(model, s, backend=shared)
        sampler.prepare()
        eager = RollingSampler(model, s)
        got = frames(sampler, sampler.start(5), 24)
        torch.testing.assert_close(got, frames(eager, eager.start(5), 24), **STREAM_FEATURES)
        assert torch.equal(got, frames(sampler, sampler.start(5), 24))  # deterministic
    with pytest.raises(ValueError, match="must wrap this model's network"):
        RollingSampler(make_model(), 1, backend=shared)
    with pytest.raises(ValueError, match="backend must be one of"):
        RollingSampler(model, 1, backend="tensorrt")  # type: ignore[arg-type]
