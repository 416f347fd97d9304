"""The frame stream against a real uvicorn server and real WebSocket clients."""

from __future__ import annotations

import dataclasses
import threading
import time
from typing import Any

import httpx
import pytest
import torch
from websockets.exceptions import ConnectionClosed

from tedi_core.data.bvh import format_bvh
from tedi_core.data.motion import Motion
from tedi_core.data.primer import primer_from_bvh, primer_from_motion
from tedi_core.data.rotations import quat_to_matrix
from tedi_core.sampling.generate import generate_features
from tedi_core.sampling.inpainting import Guide, Trajectory
from tedi_server.app import create_app
from tedi_server.frames import decode_frames, decode_message
from tedi_server.settings import Settings
from tests.helpers.models import SnapDenoiser, tiny_model
from tests.helpers.server import LiveServer, connect, frames, hello, make_server, run_server
from tests.helpers.synthetic import legged_skeleton, synthetic_clip


@pytest.mark.parametrize("wire", ["msgpack", "json"])
def test_frames_arrive_in_order_with_no_gap(live: LiveServer, wire: str) -> None:
    s = live.create(seed=3)
    with connect(live.stream_url(s, format=wire, pace="fast", positions="true")) as ws:
        assert hello(ws)["next_seq"] == 0
        got = frames(ws, 120)
    assert [m["seq"] for m in got] == list(range(120))
    assert got[30]["t"] == pytest.approx(1.0)
    first = got[0]
    assert len(first["rotations"]) == 7 and len(first["rotations"][0]) == 4
    assert len(first["positions"]) == 7 and len(first["contacts"]) == 4
    assert all(abs(sum(v * v for v in q) - 1) < 1e-4 for q in first["rotations"])


def test_realtime_pace_never_runs_ahead_of_the_clock(live: LiveServer) -> None:
    s = live.create(seed=3)
    with connect(live.stream_url(s)) as ws:
        hello(ws)
        frames(ws, 1)
        start = time.monotonic()
        frames(ws, 30)
        assert time.monotonic() - start > 0.9  # 30 frames at 30 fps: a second at least


def test_the_stream_is_the_offline_generation_with_its_guide_and_trajectory(
    live: LiveServer,
) -> None:
    """Server and tedi-generate give the same frames for the same seed and schedule."""
    model = live.app.state.tedi.model
    clip = synthetic_clip(12, 30.0, 4)
    guide_bvh = format_bvh(clip.to_bvh())
    s = live.create(seed=11, frames_per_step=2)
    auth = live.auth(s)
    r = live.http.post(
        f"/sessions/{s['id']}/guides", headers=auth, json={"frame": 40, "bvh": guide_bvh}
    )
    assert r.status_code == 201, r.text
    assert r.json() | {"id": 0} == {
        "id": 0,
        "name": "upload.bvh",
        "start": 40,
        "last": 51,
        "state": "scheduled",
    }
    xz = [[0.5 * i, 0.2 * i] for i in range(30)]
    r = live.http.post(
        f"/sessions/{s['id']}/trajectory", headers=auth, json={"start": 60, "xz": xz}
    )
    assert r.status_code == 200 and r.json() == {"start": 60, "last": 89}
    with connect(live.stream_url(s, pace="fast")) as ws:
        hello(ws)
        got = frames(ws, 100)

    engine = live.app.state.tedi.engine
    guide = primer_from_bvh(clip.to_bvh(), model.skeleton, 30.0).features
    offline = generate_features(
        model,
        100,
        seed=11,
        frames_per_step=2,
        guides=[Guide(guide, 40)],
        trajectory=Trajectory(60, torch.tensor(xz, dtype=torch.float64)),
        warmup_stride=engine.warmup_stride[2],
    )
    normalised = model.normalizer.normalize(offline)[None]
    expect, _ = decode_frames(model, normalised, torch.zeros(1, 2), [0], [30.0])
    for msg, want in zip(got, expect[0], strict=True):
        assert msg["seq"] == want.seq
        torch.testing.assert_close(torch.tensor(msg["root"]), torch.from_numpy(want.root))
        torch.testing.assert_close(torch.tensor(msg["rotations"]), torch.from_numpy(want.rotations))


def test_reconnect_with_resume_gives_no_gap_and_no_duplicate(live: LiveServer) -> None:
    s = live.create(seed=5)
    with connect(live.stream_url(s, pace="fast")) as ws:
        hello(ws)
        before = frames(ws, 25)
    last = before[-1]["seq"]
    with connect(live.stream_url(s, pace="fast", resume=last)) as ws:
        assert hello(ws)["next_seq"] == last + 1
        after = frames(ws, 25)
    assert [m["seq"] for m in before + after] == list(range(50))
    # a second watcher of the same session sees the same frames
    with connect(live.stream_url(s, pace="fast", resume=9)) as ws:
        hello(ws)
        again = frames(ws, 5)
    assert again == before[10:15]


def test_a_client_connects_while_the_engine_holds_its_lock(live: LiveServer) -> None:
    """Connecting never waits for the engine's lock (held for a whole tick): the event loop
    would wait with it, and every other request and stream too."""
    s = live.create(seed=5)
    with connect(live.stream_url(s, pace="fast")) as ws:
        hello(ws)
        before = frames(ws, 3)
    last = before[-1]["seq"]
    engine = live.app.state.tedi.engine
    with engine.lock:  # as a tick does
        with connect(live.stream_url(s, pace="fast", resume=last)) as ws:
            msg = decode_message(ws.recv(timeout=5))  # TimeoutError if the loop waits
            assert msg["type"] == "hello" and msg["next_seq"] == last + 1
            assert live.http.get("/healthz").status_code == 200  # and the loop is free
        with connect(live.stream_url(s, pace="fast")) as ws:
            assert decode_message(ws.recv(timeout=5))["next_seq"] >= last + 1
    with connect(live.stream_url(s, pace="fast", resume=last)) as ws:
        hello(ws)
        assert [m["seq"] for m in frames(ws, 3)] == list(range(last + 1, last + 4))


def test_a_slow_reader_loses_nothing_and_does_not_hold_up_another_session(
    live: LiveServer,
) -> None:
    slow, fast = live.create(seed=1), live.create(seed=2)
    with connect(live.stream_url(slow, pace="fast")) as ws_slow:
        hello(ws_slow)
        first = frames(ws_slow, 3)
        result: dict[str, Any] = {}

        def other() -> None:
            with connect(live.stream_url(fast, pace="fast")) as ws:
                hello(ws)
                result["frames"] = frames(ws, 300)

        t = threading.Thread(target=other)
        t.start()
        t.join(timeout=60)
        assert not t.is_alive() and [m["seq"] for m in result["frames"]] == list(range(300))
        rest = frames(ws_slow, 40)  # the slow one was waiting, not skipped
    assert [m["seq"] for m in first + rest] == list(range(43))


def test_a_client_far_behind_the_leader_is_closed_and_can_resume() -> None:
    for live in make_server(history_s=10.0, max_lag_s=0.5):
        s = live.create(seed=1)
        with (
            connect(live.stream_url(s, pace="realtime")) as lagging,
            connect(live.stream_url(s, pace="fast")) as leader,
        ):
            hello(lagging), hello(leader)
            frames(leader, 200)
            with pytest.raises(ConnectionClosed) as closed:
                frames(lagging, 200)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 4008
        resume = int(closed.value.rcvd.reason.rsplit("resume=", 1)[1])
        with connect(live.stream_url(s, pace="fast", resume=resume)) as ws:
            assert hello(ws)["next_seq"] == resume + 1


def test_snapshot_and_restore_continue_the_same_frames_bit_for_bit(live: LiveServer) -> None:
    s = live.create(seed=8)
    xz = [[float(i), 0.0] for i in range(40)]
    live.http.post(
        f"/sessions/{s['id']}/trajectory", headers=live.auth(s), json={"start": 50, "xz": xz}
    )
    with connect(live.stream_url(s, pace="fast")) as ws:
        hello(ws)
        frames(ws, 30)
    time.sleep(0.2)  # let the engine finish the lookahead: the stream is idle now
    snap = live.http.get(f"/sessions/{s['id']}/snapshot", headers=live.auth(s))
    assert snap.status_code == 200
    data = snap.json()
    nxt = data["next_seq"]
    with connect(live.stream_url(s, pace="fast", resume=nxt - 1)) as ws:
        hello(ws)
        original = frames(ws, 60)
    for other in make_server():  # a second server with the same model
        copy = other.create(snapshot=data)
        assert copy["next_seq"] == nxt and copy["id"] != s["id"]
        with connect(other.stream_url(copy, pace="fast")) as ws:
            assert hello(ws)["next_seq"] == nxt
            restored = frames(ws, 60)
    assert restored == original


def test_snapshot_and_restore_continue_the_foot_lock_and_smoothing_bit_for_bit() -> None:
    """With legs to lock and output smoothing on, the lock's state and the smoothing history
    travel in the snapshot and the copy's frames are the original's; the frames carry the
    corrected legs (they differ from the raw decode)."""
    model = tiny_model(skeleton=legged_skeleton(), smoothing=3)
    for live in make_server(model):
        s = live.create(seed=8)
        with connect(live.stream_url(s, pace="fast")) as ws:
            hello(ws)
            frames(ws, 30)
        time.sleep(0.2)  # let the engine finish the lookahead: the stream is idle now
        data = live.http.get(f"/sessions/{s['id']}/snapshot", headers=live.auth(s)).json()
        with connect(live.stream_url(s, pace="fast", resume=data["next_seq"] - 1)) as ws:
            hello(ws)
            original = frames(ws, 60)
    assert data["foot_lock"] is not None
    assert data["stream"]["recent"] is not None
    for other in make_server(tiny_model(skeleton=legged_skeleton(), smoothing=3)):
        copy = other.create(snapshot=data)
        with connect(other.stream_url(copy, pace="fast")) as ws:
            hello(ws)
            restored = frames(ws, 60)
    assert restored == original
    for other in make_server(tiny_model(skeleton=legged_skeleton(), smoothing=3), foot_lock=False):
        copy = other.create(snapshot=data)
        with connect(other.stream_url(copy, pace="fast")) as ws:
            hello(ws)
            raw = frames(ws, 60)
    assert [m["rotations"] for m in raw] != [m["rotations"] for m in original]
    assert [m["contacts"] for m in raw] == [m["contacts"] for m in original]


def test_websocket_refusals_have_their_close_codes(live: LiveServer) -> None:
    s = live.create(seed=1)
    cases = {
        f"{live.ws_url}/sessions/nope/stream?token=x": 4404,
        f"{live.ws_url}{s['stream']}": 4401,
        f"{live.ws_url}{s['stream']}?token=wrong": 4403,
        live.stream_url(s, resume=10_000): 4410,
        live.stream_url(s, format="xml"): 4422,
        live.stream_url(s, resume="abc"): 4422,
        live.stream_url(s, positions="maybe"): 4422,
    }
    for url, code in cases.items():
        with connect(url) as ws, pytest.raises(ConnectionClosed) as closed:
            ws.recv(timeout=10)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == code, url


@pytest.mark.parametrize("pace", ["fast", "realtime"])
def test_a_deleted_session_closes_its_stream(live: LiveServer, pace: str) -> None:
    s = live.create(seed=1)
    with connect(live.stream_url(s, pace=pace)) as ws:
        hello(ws)
        frames(ws, 5)
        assert live.http.delete(f"/sessions/{s['id']}", headers=live.auth(s)).status_code == 204
        with pytest.raises(ConnectionClosed) as closed:
            frames(ws, 10_000)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 1001


def test_a_guide_arrives_exactly_at_its_promised_frames() -> None:
    """With a denoiser that reads back what the buffer holds (SnapDenoiser, see
    tests/helpers/models.py), every frame of a guide sent as JSON frames reaches
    the client exactly, placed where the stream is: same rotations, per-frame root displacement,
    height."""
    gen = torch.Generator().manual_seed(0)
    quats = torch.nn.functional.normalize(torch.randn(8, 7, 4, generator=gen), dim=-1)
    root = torch.randn(8, 3, generator=gen) * 30 + torch.tensor([0.0, 90.0, 0.0])
    model = tiny_model()
    guide = primer_from_motion(
        Motion(model.skeleton, quat_to_matrix(quats.double()), root.double(), 30.0)
    ).features
    poses = torch.cat([torch.zeros(1, guide.shape[1]), model.normalizer.normalize(guide)])
    x0_target = dataclasses.replace(model.config, target="x0")  # the snap predicts x0 itself
    snap = dataclasses.replace(model, config=x0_target, network=SnapDenoiser(poses))
    app = create_app(Settings(), snap)
    for url in run_server(app):
        with httpx.Client(base_url=url, timeout=10) as http:
            live = LiveServer(url, app, http)
            s = live.create(seed=0)
            clip = {"fps": 30, "root": root.tolist(), "rotations": quats.tolist()}
            r = http.post(
                f"/sessions/{s['id']}/guides",
                headers=live.auth(s),
                json={"frame": 20, "frames": clip},
            )
            assert r.status_code == 201 and (r.json()["start"], r.json()["last"]) == (20, 27)
            with connect(live.stream_url(s, pace="fast")) as ws:
                hello(ws)
                got = frames(ws, 32)
    before = torch.tensor([got[19]["root"][0], got[19]["root"][2]])  # where the stream is
    placed, _ = decode_frames(
        snap, model.normalizer.normalize(guide)[None], before[None], [20], [30.0]
    )
    for msg, want in zip(got[20:28], placed[0], strict=True):
        assert msg["seq"] == want.seq
        torch.testing.assert_close(torch.tensor(msg["rotations"]), torch.from_numpy(want.rotations))
        torch.testing.assert_close(torch.tensor(msg["root"]), torch.from_numpy(want.root))
