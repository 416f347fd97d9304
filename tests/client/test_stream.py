"""The frame stream: numpy frames, and transparent resume when the connection drops."""

from __future__ import annotations

import _thread
import asyncio
import random
import signal
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from websockets.sync.server import ServerConnection, serve

from tedi_client import (
    AsyncClient,
    Client,
    Frame,
    FrameStream,
    StreamClosed,
    StreamLost,
    StreamOptions,
    write_bvh,
)
from tedi_client.stream import retry_delay
from tedi_core.data.bvh import read_bvh
from tedi_server.frames import decode_message
from tests.helpers.proxy import DropProxy
from tests.helpers.server import LiveServer, connect, make_server


def seqs(frames: list[Frame]) -> list[int]:
    return [f.seq for f in frames]


def same_frames(a: list[Frame], b: list[Frame]) -> bool:
    return seqs(a) == seqs(b) and all(
        np.array_equal(x.root, y.root) and np.array_equal(x.rotations, y.rotations)
        for x, y in zip(a, b, strict=True)
    )


@pytest.mark.parametrize("wire", ["msgpack", "json"])
def test_frames_arrive_in_order_as_numpy_arrays(live: LiveServer, wire: Any) -> None:
    with Client(live.url) as client:
        session = client.create_session(seed=3)
        with session.frames(pace="fast", positions=True, format=wire, count=40) as stream:
            frames = list(stream)
            assert stream.hello is not None and stream.hello.format == wire
            assert stream.hello.next_seq == 0 and stream.next_seq == 40
    assert seqs(frames) == list(range(40))
    first = frames[0]
    assert first.t == 0.0 and frames[30].t == pytest.approx(1.0)
    assert first.root.shape == (3,) and first.rotations.shape == (7, 4)
    assert first.contacts.shape == (4,) and first.positions is not None
    assert first.positions.shape == (7, 3) and first.rotations.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(first.rotations, axis=-1), 1.0, atol=1e-4)
    np.testing.assert_allclose(first.positions[0], first.root, atol=1e-4)  # root is joint 0


def test_a_dropped_connection_resumes_with_no_gap_and_no_duplicate(
    live: LiveServer, proxy: DropProxy, tmp_path: Path
) -> None:
    with Client(proxy.url) as client:
        session = client.create_session(seed=5)
        frames = []
        with session.frames(pace="fast", count=300, retry_delay_s=0.01) as stream:
            for frame in stream:
                frames.append(frame)
                if frame.seq in (100, 200):
                    proxy.cut()  # every connection drops, without a close frame
            assert stream.reconnects == 2
        assert seqs(frames) == list(range(300))
        write_bvh(tmp_path / "cut.bvh", client.skeleton(), frames)
    assert read_bvh(tmp_path / "cut.bvh").num_frames == 300
    # they are the session's own frames, not a regenerated stream: read them again directly
    # (from the history, which keeps the last 10 s)
    with Client(live.url) as direct:
        again = list(direct.session(session.id, session.token).frames(resume=49, count=250))
    assert same_frames(frames[50:], again)


def test_async_iteration_resumes_across_drops_too(live: LiveServer, proxy: DropProxy) -> None:
    async def scenario() -> list[Frame]:
        async with AsyncClient(proxy.url) as client:
            session = await client.create_session(seed=6)
            got = []
            async with session.frames(pace="fast", count=120, retry_delay_s=0.01) as stream:
                async for frame in stream:
                    got.append(frame)
                    if frame.seq % 40 == 39:
                        proxy.cut()
            assert stream.reconnects == 2  # after 39 and 79; 119 was the last one asked for
            return got

    assert seqs(asyncio.run(scenario())) == list(range(120))


def test_the_stream_gives_up_after_max_retries_with_a_clear_error(
    live: LiveServer, proxy: DropProxy
) -> None:
    with Client(proxy.url) as client:
        session = client.create_session(seed=7)
        frames = []
        with (
            pytest.raises(StreamLost) as lost,
            session.frames(pace="fast", max_retries=3, retry_delay_s=0.01) as stream,
        ):
            for frame in stream:
                frames.append(frame)
                if frame.seq == 50:
                    proxy.stop()  # gone for good: reconnecting is refused
    assert seqs(frames) == list(range(len(frames))) and len(frames) >= 51
    assert lost.value.attempts == 3 and lost.value.next_seq == len(frames)
    assert "3 reconnection attempts failed" in str(lost.value)
    assert "ConnectionRefusedError" in lost.value.cause


def read_fast(url: str, count: int, done: threading.Event) -> None:
    """A plain WebSocket watcher that reads `count` frames as fast as they come."""
    with connect(url) as ws:
        got = 0
        while got < count:
            got += decode_message(ws.recv(timeout=20))["type"] == "frame"
    done.set()


def test_a_watcher_closed_for_lagging_resumes_where_it_was() -> None:
    """4008: a realtime watcher falls behind a fast one; it resumes from its last frame."""
    for live in make_server(history_s=10.0, max_lag_s=0.5):
        with Client(live.url) as client:
            session = client.create_session(seed=1)
            url = f"{live.ws_url}{session.aio.path}/stream?token={session.token}&pace=fast"
            done = threading.Event()
            with session.frames(pace="realtime", count=45, retry_delay_s=0.01) as stream:
                first = next(stream)
                thread = threading.Thread(target=read_fast, args=(url, 240, done))
                thread.start()
                frames = [first, *stream]
                thread.join(timeout=30)
            assert done.is_set()
            assert stream.reconnects >= 1
            assert seqs(frames) == list(range(45))


def test_a_deleted_session_ends_the_iteration(live: LiveServer) -> None:
    with Client(live.url) as client:
        session = client.create_session(seed=8)
        frames = []
        with session.frames(pace="fast") as stream:
            for frame in stream:
                frames.append(frame)
                if frame.seq == 20:
                    session.delete()  # 1001 after the frames already made
    assert seqs(frames) == list(range(len(frames))) and len(frames) > 20
    assert stream.reconnects == 0


def test_refusals_raise_stream_closed_with_their_code_and_are_not_retried(
    live: LiveServer,
) -> None:
    with Client(live.url) as client:
        session = client.create_session(seed=9)
        stranger = client.session(session.id, "not-the-token")
        with pytest.raises(StreamClosed) as wrong, stranger.frames(count=1) as stream:
            list(stream)
        assert wrong.value.code == 4403 and stream.reconnects == 0
        with pytest.raises(StreamClosed) as unknown:
            list(client.session("nope", "x").frames(count=1))
        assert unknown.value.code == 4404
        with pytest.raises(StreamClosed) as never:
            list(session.frames(resume=10_000, count=1))
        assert never.value.code == 4410 and "never generated" in never.value.reason


def test_a_resume_starts_after_the_given_seq(live: LiveServer) -> None:
    with Client(live.url) as client:
        session = client.create_session(seed=10)
        before = list(session.frames(pace="fast", count=30))
        after = list(session.frames(pace="fast", resume=before[-1].seq, count=10))
        replay = list(session.frames(pace="fast", resume=9, count=5))
    assert seqs(before + after) == list(range(40))
    assert same_frames(replay, before[10:15])


def test_a_timed_out_wait_for_a_frame_loses_nothing(live: LiveServer) -> None:
    async def scenario() -> tuple[list[Frame], int]:
        async with AsyncClient(live.url) as client:
            session = await client.create_session(seed=11)
            got, timeouts = [], 0
            async with session.frames(pace="realtime", count=20) as stream:
                while len(got) < 20:
                    try:  # a game loop polling once per 10 ms, frames every 33 ms
                        got.append(await asyncio.wait_for(stream.__anext__(), timeout=0.01))
                    except TimeoutError:
                        timeouts += 1
            return got, timeouts

    frames, timeouts = asyncio.run(scenario())
    assert timeouts > 10 and seqs(frames) == list(range(20))


def test_ctrl_c_while_waiting_for_a_frame_leaves_the_stream_closable(live: LiveServer) -> None:
    # A shell starts background jobs with SIGINT ignored, and interrupt_main() does nothing
    # then: give the test Python's own handler whatever started it.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        _ctrl_c_scenario(live)
    finally:
        signal.signal(signal.SIGINT, previous)


def _ctrl_c_scenario(live: LiveServer) -> None:
    with Client(live.url) as client:
        session = client.create_session(seed=12)
        stream = session.frames(pace="realtime")
        # The clock starts at the first frame: a busy machine may take a while to connect.
        timer = threading.Timer(0.5, _thread.interrupt_main)
        frames = []
        with pytest.raises(KeyboardInterrupt):
            for frame in stream:  # 30 frames a second: interrupted while waiting, mostly
                if len(frames) > 300:
                    break  # the interrupt never came: fail below instead of hanging
                frames.append(frame)
                if len(frames) == 1:
                    timer.start()
        timer.join()
        stream.close()
        assert 5 < len(frames) < 30 and seqs(frames) == list(range(len(frames)))
        assert stream.next_seq == frames[-1].seq + 1  # a frame in flight is not counted seen
        assert stream.next_seq is not None
        abandoned = session.frames(pace="fast", resume=stream.next_seq - 1)
        assert next(abandoned).seq == frames[-1].seq + 1
        # left open on purpose: closing the client closes it
    assert live.http.get("/healthz").json()["sessions"] == 1


class Closer:
    """A WebSocket server on loopback that closes every connection at once with `code`."""

    def __init__(self, code: int, reason: str) -> None:
        self.connections = 0

        def handler(ws: ServerConnection) -> None:
            self.connections += 1
            ws.close(code, reason)

        self.server = serve(handler, "127.0.0.1", 0)
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()
        self.url = f"ws://127.0.0.1:{self.server.socket.getsockname()[1]}/sessions/x/stream"

    def __enter__(self) -> Closer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.shutdown()
        self.thread.join(timeout=5)


class Draws(random.Random):
    """A generator that records the bounds of every uniform draw and returns their middle."""

    def __init__(self) -> None:
        super().__init__(0)
        self.bounds: list[tuple[float, float]] = []

    def uniform(self, a: float, b: float) -> float:
        self.bounds.append((a, b))
        return (a + b) / 2


def read_all(url: str, options: StreamOptions) -> FrameStream:
    """Iterate a FrameStream of `url` to its end (or its exception); the stream, closed."""

    async def scenario() -> FrameStream:
        stream = FrameStream(url, "t", options)
        try:
            async for _ in stream:
                pass
        finally:
            await stream.aclose()
        return stream

    return asyncio.run(scenario())


@pytest.mark.parametrize("code", [1011, 4403, 4410, 1009])
def test_a_final_close_code_raises_at_once_with_its_code_and_reason(code: int) -> None:
    with Closer(code, "engine failure: boom") as server, pytest.raises(StreamClosed) as closed:
        read_all(server.url, StreamOptions(retry_delay_s=0.001))
    assert (closed.value.code, closed.value.reason) == (code, "engine failure: boom")
    assert server.connections == 1  # never retried


@pytest.mark.parametrize("code", [1012, 1013, 1014, 4008])
def test_transient_codes_are_retried_with_full_jitter_then_lost_with_the_last_reason(
    code: int,
) -> None:
    draws = Draws()
    options = StreamOptions(max_retries=4, retry_delay_s=0.002, max_delay_s=0.01, rng=draws)
    with Closer(code, "try again") as server, pytest.raises(StreamLost) as lost:
        read_all(server.url, options)
    assert server.connections == 5 and lost.value.attempts == 4
    assert (lost.value.code, lost.value.reason) == (code, "try again")
    assert f"closed with {code} try again" in lost.value.cause
    # retry n waits uniform(0, min(cap, base * 2 ** n)): 2, 4, 8 ms, then the 10 ms cap
    assert draws.bounds == [(0.0, 0.002), (0.0, 0.004), (0.0, 0.008), (0.0, 0.01)]


def test_the_waits_are_random_below_the_bound_and_repeatable_with_a_seed() -> None:
    options = StreamOptions(retry_delay_s=0.25, max_delay_s=5.0)
    waits = [retry_delay(n, options, random.Random(7)) for n in range(12)]
    assert waits == [retry_delay(n, options, random.Random(7)) for n in range(12)]
    assert all(0 <= w <= min(5.0, 0.25 * 2**n) for n, w in enumerate(waits))
    spread = [retry_delay(3, options, random.Random(seed)) for seed in range(200)]
    assert min(spread) < 0.5 and max(spread) > 1.5  # drawn over [0, 2 s], not a fixed wait
    assert retry_delay(10_000, options, random.Random(1)) <= 5.0  # no overflow far out
