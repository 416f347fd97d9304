"""Live locomotion commands over the API (server/steering.py): PUT control, the WebSocket's
control message, the gait a speed picks, refusals, the status and snapshots."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from typing import Any

import pytest
import torch

from tests.helpers.models import TINY_GAITS, tiny_conditioned_model
from tests.helpers.server import LiveServer, connect, error, frames, hello, make_server


@pytest.fixture
def cond() -> Iterator[LiveServer]:
    yield from make_server(tiny_conditioned_model(guidance=1.5))


def control(live: LiveServer, s: dict[str, Any], body: dict[str, Any]) -> Any:
    return live.http.put(f"/sessions/{s['id']}/control", headers=live.auth(s), json=body)


def status(live: LiveServer, s: dict[str, Any]) -> dict[str, Any]:
    return dict(live.http.get(f"/sessions/{s['id']}", headers=live.auth(s)).json())


def ground_velocity(msgs: list[dict[str, Any]], fps: float) -> torch.Tensor:
    """(N - 1, 2) the root's xz velocity between consecutive frames, units/s."""
    root = torch.tensor([m["root"] for m in msgs], dtype=torch.float64)
    return (root[1:, [0, 2]] - root[:-1, [0, 2]]) * fps


def settle(live: LiveServer, s: dict[str, Any]) -> int:
    """next_seq once the session is idle (its first frame made, no client)."""
    deadline = time.monotonic() + 20
    while (nxt := status(live, s)["next_seq"]) < 1:
        assert time.monotonic() < deadline, "the first frame was never made"
        time.sleep(0.02)
    return int(nxt)


def test_control_info_names_the_limit_and_the_gaits(cond: LiveServer) -> None:
    info = cond.http.get("/control").json()
    assert info["max_speed"] == pytest.approx(10 * info["size"])
    assert info["gaits"] == pytest.approx(
        {a: TINY_GAITS[a] * info["size"] for a in ("walk", "run")}
    )


def test_a_command_is_followed_from_the_frame_it_returns(cond: LiveServer) -> None:
    info = cond.http.get("/control").json()
    s = cond.create(seed=3)
    nxt = settle(cond, s)
    wanted = [0.0, 2.0 * info["size"]]  # between walk and run: the tiny table picks run
    out = control(cond, s, {"velocity": wanted}).json()
    assert out["frame"] == nxt + 1 and out["action"] == "run" and out["ramp_frames"] >= 1
    assert status(cond, s)["control"] == {"velocity": wanted, "facing": None, "frame": nxt + 1}
    with connect(cond.stream_url(s, pace="fast")) as ws:
        hello(ws)
        got = frames(ws, out["frame"] + out["ramp_frames"] + 10)
    assert [m["action"] for m in got[out["frame"] - 1 : out["frame"] + 1]] == [None, "run"]
    steady = ground_velocity(got, info["fps"])[-8:]
    target = torch.tensor([wanted] * 8, dtype=torch.float64)
    assert torch.allclose(steady, target, atol=1e-2 * info["size"])
    released = control(cond, s, {"velocity": None}).json()
    assert released["velocity"] is None and status(cond, s)["control"] is None


def test_websocket_commands_are_coalesced_and_the_newest_wins(cond: LiveServer) -> None:
    info = cond.http.get("/control").json()
    s = cond.create(seed=5)
    fps, size = info["fps"], info["size"]
    with connect(cond.stream_url(s, pace="fast")) as ws:
        hello(ws)
        frames(ws, 10)
        for i in range(30):  # a burst, as a game loop sends at 30 Hz and more
            angle = math.pi / 2 * i / 29
            velocity = [1.2 * size * math.sin(angle), 1.2 * size * math.cos(angle)]
            ws.send(json.dumps({"type": "control", "velocity": velocity, "facing": None}))
        got = frames(ws, 150)
    steady = ground_velocity(got, fps)[-10:]
    target = torch.tensor([[1.2 * size, 0.0]] * 10, dtype=torch.float64)
    assert torch.allclose(steady, target, atol=1e-2 * size)
    metrics = cond.http.get("/metrics").text
    applied = [ln for ln in metrics.splitlines() if ln.startswith("tedi_controls_applied_total")]
    assert 1 <= float(applied[0].split()[-1]) < 30  # a burst costs fewer commands than sent


def test_a_refused_websocket_command_is_answered_and_the_stream_goes_on(
    cond: LiveServer,
) -> None:
    s = cond.create(seed=6)
    with connect(cond.stream_url(s, pace="fast", format="json")) as ws:
        hello(ws)
        first = frames(ws, 5)
        ws.send(json.dumps({"type": "control", "velocity": [1e9, 0.0]}))
        ws.send("not json at all")  # ignored, as any message that is not a command
        answer = None
        seen = []
        while answer is None:
            msg = json.loads(ws.recv(timeout=10))
            if msg["type"] == "error":
                answer = msg
            else:
                seen.append(msg)
        later = frames(ws, 5)
    assert answer["for"] == "control" and "more than the limit" in answer["message"]
    seqs = [m["seq"] for m in first + seen + later]
    assert seqs == list(range(len(seqs)))


def test_every_refusal_has_its_status_and_message(cond: LiveServer) -> None:
    s = cond.create(seed=1)
    limit = cond.http.get("/control").json()["max_speed"]
    too_fast = error(control(cond, s, {"velocity": [limit * 2, 0.0]}), 422)
    assert f"{limit:.4g}" in str(too_fast["message"])
    nan = json.dumps({"velocity": [float("nan"), 0.0]})  # a NaN literal, as sloppy JSON has
    headers = {**cond.auth(s), "content-type": "application/json"}
    error(cond.http.put(f"/sessions/{s['id']}/control", headers=headers, content=nan), 422)
    error(control(cond, s, {"velocity": [1.0]}), 422)
    error(control(cond, s, {"velocity": [1.0, 0.0], "facing": [0.0, 0.0]}), 422)
    error(control(cond, s, {"speed": 3}), 422)  # unknown fields are refused
    url = f"/sessions/{s['id']}/control"
    assert error(cond.http.put(url, json={"velocity": None}), 401)["error"] == "unauthorized"
    assert status(cond, s)["control"] is None


def test_a_client_action_wins_over_the_gait_until_it_is_cleared(cond: LiveServer) -> None:
    size = cond.http.get("/control").json()["size"]
    s = cond.create(seed=2, action="wave")
    settle(cond, s)
    run = [0.0, TINY_GAITS["run"] * size]
    assert control(cond, s, {"velocity": run}).json()["action"] == "wave"
    labels = f"/sessions/{s['id']}/labels"
    cond.http.put(labels, headers=cond.auth(s), json={"action": None})
    assert control(cond, s, {"velocity": run}).json()["action"] == "run"
    assert control(cond, s, {"velocity": [0.0, 0.0]}).json()["action"] is None  # standing


def test_a_snapshot_carries_the_command_and_the_stream_goes_on_bit_for_bit(
    cond: LiveServer,
) -> None:
    size = cond.http.get("/control").json()["size"]
    s = cond.create(seed=9)
    nxt = settle(cond, s)
    control(cond, s, {"velocity": [size, 0.0], "facing": [0.0, 1.0]})
    data = cond.http.get(f"/sessions/{s['id']}/snapshot", headers=cond.auth(s)).json()
    assert data["stream"]["command"]["goal_facing"] == 0.0
    assert data["control"]["frame"] == nxt + 1 and data["auto_gait"] is True
    with connect(cond.stream_url(s, pace="fast")) as ws:
        hello(ws)
        original = frames(ws, 40)
    for other in make_server(tiny_conditioned_model(guidance=1.5)):
        copy = other.create(snapshot=data)
        assert status(other, copy)["control"] == status(cond, s)["control"]
        with connect(other.stream_url(copy, pace="fast")) as ws:
            hello(ws)
            restored = frames(ws, 40)
        doctored = json.loads(json.dumps(data))
        doctored["stream"]["command"]["ramp"] = 0
        error(other.http.post("/sessions", json={"snapshot": doctored}), 422)
    later = [m for m in original if m["seq"] >= nxt]  # the original's client got frame 0 too
    assert restored[: len(later)] == later and len(later) >= 39
