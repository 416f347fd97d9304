"""The warm pool: sessions with no seed start from a stream already at the staircase."""

from __future__ import annotations

import time

import torch

from tests.helpers.models import tiny_conditioned_model
from tests.helpers.server import LiveServer, connect, frames, hello, make_server
from tests.helpers.tolerances import STREAM_ROTATIONS


def _pool_full(live: LiveServer, s: int, size: int) -> None:
    engine = live.app.state.tedi.engine
    deadline = time.monotonic() + 20
    while len(engine._pool[s]) < size:
        assert time.monotonic() < deadline, "the pool was not refilled"
        time.sleep(0.02)


def test_a_pooled_session_is_the_stream_its_seed_gives() -> None:
    for live in make_server(warm_pool=2):
        _pool_full(live, 1, 2)
        pooled = live.create()  # no seed, primer or labels: from the pool
        assert len(live.app.state.tedi.engine._pool[1]) == 1
        seed = live.http.get(f"/sessions/{pooled['id']}", headers=live.auth(pooled)).json()["seed"]
        again = live.create(seed=seed)  # warmed from scratch
        streams = []
        for session in (pooled, again):
            with connect(live.stream_url(session, pace="fast")) as ws:
                hello(ws)
                streams.append([m["rotations"] for m in frames(ws, 40)])
        # the same stream, up to float rounding: the pool warms streams in batches, and the
        # CPU kernels may round a batch of 2 differently from a batch of 1 (tolerances.py)
        torch.testing.assert_close(
            torch.tensor(streams[0]), torch.tensor(streams[1]), **STREAM_ROTATIONS
        )
        _pool_full(live, 1, 2)  # taken streams are replaced while the engine is idle


def test_sessions_with_a_seed_or_another_step_size_skip_or_use_their_own_pool() -> None:
    for live in make_server(warm_pool=1):
        for s in (1, 2, 4):
            _pool_full(live, s, 1)
        engine = live.app.state.tedi.engine
        live.create(seed=5)
        assert len(engine._pool[1]) == 1  # a seed is honoured: not from the pool
        live.create(frames_per_step=2)
        assert len(engine._pool[2]) == 0 and len(engine._pool[1]) == 1
        for s in (1, 2, 4):
            _pool_full(live, s, 1)


def test_no_pool_when_it_is_off() -> None:
    for live in make_server(warm_pool=0):
        session = live.create()
        with connect(live.stream_url(session, pace="fast")) as ws:
            hello(ws)
            assert [m["seq"] for m in frames(ws, 5)] == list(range(5))
        assert all(len(p) == 0 for p in live.app.state.tedi.engine._pool.values())


def test_a_labelled_session_from_the_pool_carries_its_labels_from_its_first_frame() -> None:
    for live in make_server(tiny_conditioned_model(), warm_pool=1):
        _pool_full(live, 1, 1)
        session = live.create(action="walk", guidance=2.0)
        assert len(live.app.state.tedi.engine._pool[1]) == 0  # taken from the pool
        status = live.http.get(f"/sessions/{session['id']}", headers=live.auth(session)).json()
        assert status["guidance"] == 2.0
        with connect(live.stream_url(session, pace="fast")) as ws:
            hello(ws)
            assert {m["action"] for m in frames(ws, 20)} == {"walk"}


def test_a_session_awaiting_its_first_client_holds_the_refill() -> None:
    """In a burst of creations the new sessions' first frames come before the pool's refill."""
    for live in make_server(warm_pool=2):
        for s in (1, 2, 4):
            _pool_full(live, s, 2)
        engine = live.app.state.tedi.engine
        session = live.create()
        time.sleep(0.5)  # the engine is idle, but a client is on its way
        assert len(engine._pool[1]) == 1 and not engine._warming
        with connect(live.stream_url(session, pace="fast")) as ws:
            hello(ws)
            frames(ws, 2)
        _pool_full(live, 1, 2)  # its client came: the pool refills
