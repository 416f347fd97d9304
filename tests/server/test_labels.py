"""Action and style labels over the API (server/labels.py): GET /labels, sessions created with
labels, PUT labels mid-stream read back off the WebSocket, every refusal, snapshots."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from typing import Any

import pytest
import torch

from tedi_core.sampling.sampler import RollingSampler
from tests.helpers.models import TINY_GAITS, K, tiny_conditioned_model
from tests.helpers.server import LiveServer, connect, error, frames, hello, make_server
from tests.helpers.synthetic import clip_bvh


@pytest.fixture
def cond() -> Iterator[LiveServer]:
    yield from make_server(tiny_conditioned_model(guidance=1.5))


def labels_of(msgs: list[dict[str, Any]]) -> dict[int, tuple[str | None, str | None]]:
    return {m["seq"]: (m["action"], m["style"]) for m in msgs}


def first_frame_made(live: LiveServer, s: dict[str, Any]) -> dict[str, Any]:
    """The status once the session's first frame is made (it is idle then: no client)."""
    deadline = time.monotonic() + 20
    while (status := live.http.get(f"/sessions/{s['id']}", headers=live.auth(s)).json())[
        "next_seq"
    ] < 1:
        assert time.monotonic() < deadline, "the first frame was never made"
        time.sleep(0.02)
    return dict(status)


def put(live: LiveServer, s: dict[str, Any], body: dict[str, Any]) -> Any:
    return live.http.put(f"/sessions/{s['id']}/labels", headers=live.auth(s), json=body)


def test_labels_route_lists_what_the_model_knows(cond: LiveServer, live: LiveServer) -> None:
    assert cond.http.get("/labels").json() == {
        "conditioned": True,
        "actions": ["run", "walk", "wave"],
        "styles": ["happy", "tired"],
        "guidance": 1.5,
    }
    assert live.http.get("/labels").json() == {
        "conditioned": False,
        "actions": [],
        "styles": [],
        "guidance": 1.0,
    }


@pytest.mark.parametrize("wire", ["msgpack", "json"])
def test_a_session_created_with_labels_streams_frames_that_carry_them(
    cond: LiveServer, wire: str
) -> None:
    s = cond.create(seed=2, action="walk", style="happy", guidance=2.0)
    status = cond.http.get(f"/sessions/{s['id']}", headers=cond.auth(s)).json()
    assert status["labels"] == {"action": "walk", "style": "happy"}
    assert (status["planned"], status["guidance"]) == ([], 2.0)
    plain = cond.create(seed=2)
    with connect(cond.stream_url(s, format=wire, pace="fast")) as ws:
        hello(ws)
        got = frames(ws, 20)
    with connect(cond.stream_url(plain, format=wire, pace="fast")) as ws:
        hello(ws)
        unlabelled = frames(ws, 20)
    assert set(labels_of(got).values()) == {("walk", "happy")}
    assert set(labels_of(unlabelled).values()) == {(None, None)}
    assert [m["rotations"] for m in got] != [m["rotations"] for m in unlabelled]
    status = cond.http.get(f"/sessions/{plain['id']}", headers=cond.auth(plain)).json()
    assert status["labels"] == {"action": None, "style": None} and status["guidance"] == 1.5


def test_an_unconditioned_models_frames_and_status_carry_no_labels(live: LiveServer) -> None:
    s = live.create(seed=1)
    with connect(live.stream_url(s, format="json", pace="fast")) as ws:
        hello(ws)
        msg = frames(ws, 1)[0]
    assert set(msg) == {"type", "seq", "t", "root", "rotations", "contacts"}
    status = live.http.get(f"/sessions/{s['id']}", headers=live.auth(s)).json()
    assert (status["labels"], status["planned"], status["guidance"]) == (None, [], None)


def test_a_planned_switch_reaches_the_frames_exactly_from_the_frame_it_returns(
    cond: LiveServer,
) -> None:
    s = cond.create(seed=4, action="walk", style="tired")
    with connect(cond.stream_url(s, pace="fast")) as ws:
        hello(ws)
        got = frames(ws, 20)
        r = put(cond, s, {"action": "run", "transition": "planned"})
        assert r.status_code == 200, r.text
        out = r.json()
        n = out["frame"]
        assert (out["action"], out["style"], out["guidance"]) == ("run", "tired", 1.5)
        assert out["planned_from"] == n - K + 1 and n > 20 and out["pace"] is None
        got += frames(ws, n + 10 - 20)
    seen = labels_of(got)
    assert sorted(seen) == list(range(n + 10))
    assert all(seen[f] == ("walk", "tired") for f in range(n))
    assert all(seen[f] == ("run", "tired") for f in range(n, n + 10))


def test_a_quick_switch_relabels_from_the_next_frames_and_paces_the_root(
    cond: LiveServer,
) -> None:
    s = cond.create(seed=4, action="walk")
    assert first_frame_made(cond, s)["next_seq"] == 1
    out = put(cond, s, {"action": "run"}).json()  # quick by default: from next_seq + 1
    info = cond.http.get("/control").json()
    size, fps = info["size"], info["fps"]
    assert (out["frame"], out["planned_from"], out["transition"]) == (2, 2, "quick")
    assert out["pace"] == pytest.approx(TINY_GAITS["run"] * size)
    with connect(cond.stream_url(s, pace="fast")) as ws:
        hello(ws)
        got = frames(ws, 40)
    assert [m["action"] for m in got[:4]] == ["walk", "walk", "run", "run"]
    root = torch.tensor([m["root"] for m in got])
    speed = (root[1:, [0, 2]] - root[:-1, [0, 2]]).norm(dim=1) * fps
    assert speed[-10:].tolist() == pytest.approx([out["pace"]] * 10, rel=1e-3)  # ramped in
    past = put(cond, s, {"action": "walk", "frame": 0}).json()  # generated: moved, not refused
    assert (
        past["frame"]
        == cond.http.get(f"/sessions/{s['id']}", headers=cond.auth(s)).json()["next_seq"] + 1
    )


def test_an_earlier_frame_relabels_the_buffer_at_once(cond: LiveServer) -> None:
    s = cond.create(seed=4, action="walk")
    assert first_frame_made(cond, s)["next_seq"] == 1
    body = {"action": None, "style": "happy", "frame": 3, "transition": "planned"}
    out = put(cond, s, body).json()
    assert out == {
        "frame": 3,
        "planned_from": 1,
        "action": None,
        "style": "happy",
        "guidance": 1.5,
        "transition": "planned",
        "pace": None,
    }
    with connect(cond.stream_url(s, pace="fast")) as ws:
        hello(ws)
        seen = labels_of(frames(ws, 8))
    assert [seen[f] for f in range(8)] == [("walk", None)] * 3 + [(None, "happy")] * 5


def test_status_lists_planned_changes_and_a_change_drops_later_ones(cond: LiveServer) -> None:
    s = cond.create(seed=4, action="walk")
    first_frame_made(cond, s)
    assert put(cond, s, {"action": "wave", "frame": 100}).status_code == 200
    assert put(cond, s, {"style": "happy", "frame": 200}).status_code == 200
    status = cond.http.get(f"/sessions/{s['id']}", headers=cond.auth(s)).json()
    assert status["planned"] == [
        {"frame": 100, "action": "wave", "style": None},
        {"frame": 200, "action": "wave", "style": "happy"},  # the action in force there is kept
    ]
    put(cond, s, {"action": "run", "frame": 150})
    status = cond.http.get(f"/sessions/{s['id']}", headers=cond.auth(s)).json()
    assert [p["frame"] for p in status["planned"]] == [100, 150]
    put(cond, s, {"action": "walk", "frame": 5})  # inside the buffer: frames 5.. relabelled
    status = cond.http.get(f"/sessions/{s['id']}", headers=cond.auth(s)).json()
    assert status["planned"] == []
    assert status["labels"] == {"action": "walk", "style": None}
    assert "tedi_label_changes_total 4.0" in cond.http.get("/metrics").text


def test_a_guidance_change_applies_at_once_and_changes_the_frames(cond: LiveServer) -> None:
    s, same = (cond.create(seed=6, action="run") for _ in range(2))
    nxt = first_frame_made(cond, s)["next_seq"]
    out = put(cond, s, {"guidance": 4.0}).json()
    assert out == {
        "frame": nxt,
        "planned_from": nxt,
        "action": "run",
        "style": None,
        "guidance": 4.0,
        "transition": "quick",
        "pace": None,
    }
    assert cond.http.get(f"/sessions/{s['id']}", headers=cond.auth(s)).json()["guidance"] == 4.0
    streams = []
    for session in (s, same):
        with connect(cond.stream_url(session, pace="fast")) as ws:
            hello(ws)
            streams.append(frames(ws, 12))
    assert streams[0][0] == streams[1][0]  # made before the change
    assert [m["rotations"] for m in streams[0][4:]] != [m["rotations"] for m in streams[1][4:]]


def test_every_refusal_has_its_status_and_message(cond: LiveServer, live: LiveServer) -> None:
    s = cond.create(seed=1, action="walk")
    nxt = first_frame_made(cond, s)["next_seq"]
    unknown = error(put(cond, s, {"action": "fly"}), 422)
    assert unknown["message"] == "unknown action 'fly'; this model knows: run, walk, wave"
    assert "happy, tired" in str(error(put(cond, s, {"style": "grumpy"}), 422)["message"])
    created = error(cond.http.post("/sessions", json={"style": "grumpy"}), 422)
    assert "this model knows: happy, tired" in str(created["message"])
    past = put(cond, s, {"action": "walk", "frame": 0, "transition": "planned"}).json()
    assert past["frame"] == nxt  # a frame already generated is moved to the earliest
    error(put(cond, s, {"action": "run", "transition": "sudden"}), 422)
    for bad in (-1, 10.5, "x"):
        error(put(cond, s, {"guidance": bad}), 422)
    nan = json.dumps({"guidance": float("nan")})  # a NaN literal, as a sloppy client sends it
    headers = {**cond.auth(s), "content-type": "application/json"}
    error(cond.http.put(f"/sessions/{s['id']}/labels", headers=headers, content=nan), 422)
    error(cond.http.post("/sessions", json={"action": "run", "guidance": -1}), 422)
    error(put(cond, s, {"frame": 50}), 422)  # a frame alone changes nothing
    error(put(cond, s, {"mood": "sad"}), 422)  # unknown fields are refused
    url = f"/sessions/{s['id']}/labels"
    assert error(cond.http.put(url, json={"action": "run"}), 401)["error"] == "unauthorized"
    other = cond.create(seed=2)
    wrong = error(cond.http.put(url, headers=cond.auth(other), json={"action": "run"}), 403)
    assert wrong["message"] == "wrong token for this session"
    plain = live.create(seed=1)
    unconditioned = error(put(live, plain, {"action": "run"}), 409)
    assert "without action or style labels" in str(unconditioned["message"])
    error(put(live, plain, {"guidance": 2.0}), 409)
    error(live.http.post("/sessions", json={"action": "run"}), 409)
    error(live.http.post("/sessions", json={"guidance": 2.0}), 409)
    status = cond.http.get(f"/sessions/{s['id']}", headers=cond.auth(s)).json()
    assert status["labels"] == {"action": "walk", "style": None} and status["planned"] == []
    assert status["guidance"] == 1.5  # nothing refused changed anything


def test_planned_changes_are_bounded(cond: LiveServer) -> None:
    s = cond.create(seed=1)
    first_frame_made(cond, s)
    for i in range(32):
        assert put(cond, s, {"action": ("run", "walk")[i % 2], "frame": 100 + i}).status_code == 200
    assert error(put(cond, s, {"action": "wave", "frame": 500}), 429)["error"] == "at_capacity"
    assert put(cond, s, {"action": "wave", "frame": 110}).status_code == 200  # drops 110..131


def test_a_new_primer_keeps_the_labels_and_the_plan(cond: LiveServer) -> None:
    s = cond.create(seed=3, action="wave", style="happy", guidance=2.5)
    first_frame_made(cond, s)
    put(cond, s, {"action": "run", "frame": 80})
    r = cond.http.put(
        f"/sessions/{s['id']}/primer", headers=cond.auth(s), json={"bvh": clip_bvh(8)}
    )
    assert r.status_code == 200, r.text
    starts = r.json()["starts_at"]
    status = cond.http.get(f"/sessions/{s['id']}", headers=cond.auth(s)).json()
    assert status["labels"] == {"action": "wave", "style": "happy"}
    assert status["planned"] == [{"frame": 80, "action": "run", "style": "happy"}]
    assert status["guidance"] == 2.5
    with connect(cond.stream_url(s, pace="fast")) as ws:
        hello(ws)
        seen = labels_of(frames(ws, 85))
    assert all(seen[f] == ("wave", "happy") for f in range(starts, 80))
    assert all(seen[f] == ("run", "happy") for f in range(80, 85))


def test_snapshot_and_restore_continue_labels_and_a_pending_plan_bit_for_bit(
    cond: LiveServer,
) -> None:
    s = cond.create(seed=8, action="walk", style="happy", guidance=2.0)
    with connect(cond.stream_url(s, pace="fast")) as ws:
        hello(ws)
        early = frames(ws, 30)
    time.sleep(0.2)  # let the engine finish the lookahead: the stream is idle now
    nxt = cond.http.get(f"/sessions/{s['id']}", headers=cond.auth(s)).json()["next_seq"]
    assert put(cond, s, {"style": "tired", "frame": nxt + 3}).status_code == 200  # in the buffer
    assert put(cond, s, {"action": "run", "frame": nxt + K + 10}).status_code == 200
    assert put(cond, s, {"action": "wave", "frame": nxt + K + 30}).status_code == 200
    url = f"/sessions/{s['id']}/snapshot?history=true"
    data = cond.http.get(url, headers=cond.auth(s)).json()
    assert data["next_seq"] == nxt and data["stream"]["guidance"] == 2.0
    assert [f for f, _ in data["stream"]["label_plan"]] == [nxt + K + 10, nxt + K + 30]
    with connect(cond.stream_url(s, pace="fast", resume=19)) as ws:
        hello(ws)
        original = frames(ws, nxt - 20 + 60)  # 20.. from the history, then nxt.. generated
    assert original[:10] == early[20:]
    assert [(m["action"], m["style"]) for m in original[nxt - 20 :: 10]] == [
        ("walk", "happy"),
        ("walk", "tired"),
        ("walk", "tired"),
        ("run", "tired"),
        ("run", "tired"),
        ("wave", "tired"),
    ]
    for other in make_server(tiny_conditioned_model(guidance=1.5)):
        copy = other.create(snapshot=data)
        with connect(other.stream_url(copy, pace="fast", resume=19)) as ws:
            hello(ws)
            restored = frames(ws, nxt - 20 + 60)
        doctored = json.loads(json.dumps(data))
        doctored["stream"]["label_plan"][0][1] = [7, 0]
        refused = error(other.http.post("/sessions", json={"snapshot": doctored}), 422)
        assert "label_plan row 0 holds ids outside [0, 3]" in str(refused["message"])
        doctored = json.loads(json.dumps(data))
        doctored["stream"]["guidance"] = 99
        error(other.http.post("/sessions", json={"snapshot": doctored}), 422)
        doctored = json.loads(json.dumps(data))
        doctored["history"]["labels"][0] = ["fly", None]
        error(other.http.post("/sessions", json={"snapshot": doctored}), 422)
        error(other.http.post("/sessions", json={"snapshot": data, "action": "run"}), 422)
    assert restored == original


def test_a_failed_step_puts_the_labels_plan_and_guidance_back() -> None:
    """The engine rolls a stream back when a batched step raises (Stream.save and restore): the
    labels, the plan the step consumed and the guidance come back with the buffer."""
    sampler = RollingSampler(tiny_conditioned_model(), smoothing=0)
    vocab = sampler.model.config.vocabulary
    stream = sampler.start(seed=5, labels=vocab.encode("walk", "happy"), guidance=2.0)
    sampler.set_labels(stream, vocab.encode("run", None), frame=K + 1)  # planned
    saved = stream.save()
    first = [sampler.step([stream])[0] for _ in range(2 * K)]  # K - 1 of them warm up
    stream.guidance = 3.0
    assert stream.label_plan == {}  # consumed by the steps
    stream.restore(saved)
    assert (list(stream.label_plan), stream.guidance) == ([K + 1], 2.0)
    again = [sampler.step([stream])[0] for _ in range(2 * K)]
    pairs = [(a, b) for a, b in zip(first, again, strict=True) if a.emitted]
    assert len(pairs) > K
    for a, b in pairs:
        assert a.labels is not None and b.labels is not None
        assert torch.equal(a.frames, b.frames) and torch.equal(a.labels, b.labels)
