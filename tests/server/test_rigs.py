"""Frames on the user's rig: ?rig= on the stream (built-in rigs), PUT /sessions/{id}/rig and
?rig=session, each checked against the client's own retarget of the model's frames."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed

from tedi_client.records import Skeleton
from tedi_client.retarget import BUILTIN_MAPS, retarget_for
from tedi_client.rigs import rig_to_json
from tests.helpers.models import humanoid_model
from tests.helpers.server import LiveServer, connect, frames, hello, make_server

N = 10  # frames compared per stream


@pytest.fixture(scope="module")
def humanoid() -> Iterator[LiveServer]:
    """A tiny model on a skeleton with the bundled model's joint names."""
    yield from make_server(humanoid_model())


def _stream(live: LiveServer, session: dict[str, object], **query: object) -> tuple[dict, list]:
    url = live.stream_url(session, format="json", pace="fast", resume=-1, **query)
    with connect(url) as ws:
        return hello(ws), frames(ws, N)


def _skeleton(live: LiveServer) -> Skeleton:
    return Skeleton.from_json(live.http.get("/skeleton").json())


def _closed(live: LiveServer, session: dict[str, object], **query: object) -> tuple[int, str]:
    with connect(live.stream_url(session, **query)) as ws, pytest.raises(ConnectionClosed) as err:
        ws.recv(timeout=10)
    assert err.value.rcvd is not None
    return err.value.rcvd.code, err.value.rcvd.reason


def test_skeleton_lists_the_builtin_rigs_and_a_pose(humanoid: LiveServer) -> None:
    skel = humanoid.http.get("/skeleton").json()
    assert set(skel["rigs"]) == set(BUILTIN_MAPS)
    pose = np.array(skel["pose"])
    assert pose.shape == (len(skel["joints"]), 4)
    np.testing.assert_allclose(np.linalg.norm(pose, axis=-1), 1.0, atol=1e-6)


@pytest.mark.parametrize("rig", sorted(BUILTIN_MAPS))
def test_a_builtin_rig_streams_what_the_client_would_compute(
    humanoid: LiveServer, rig: str
) -> None:
    s = humanoid.create(seed=1)
    _, native = _stream(humanoid, s)
    greeting, on_rig = _stream(humanoid, s, rig=rig, positions="true", units="m")
    rt = retarget_for(_skeleton(humanoid), rig)
    assert greeting["rig"]["names"] == list(rt.target.names) and greeting["units"] == "m"
    assert greeting["rig"]["root"] == rt.target.root
    root = np.array([f["root"] for f in native], np.float64)
    rotations = np.array([f["rotations"] for f in native], np.float64)
    want_root, want_rot = rt.apply(root, rotations)
    np.testing.assert_allclose([f["root"] for f in on_rig], want_root * 0.01, atol=1e-5)
    np.testing.assert_allclose([f["rotations"] for f in on_rig], want_rot, atol=1e-5)
    assert [f["seq"] for f in on_rig] == [f["seq"] for f in native]
    assert np.array(on_rig[0]["positions"]).shape == (len(rt.target.names), 3)


def test_an_uploaded_rig_streams_on_session_in_its_own_units(humanoid: LiveServer) -> None:
    s = humanoid.create(seed=2)
    skeleton = _skeleton(humanoid)
    target = retarget_for(skeleton, "mixamo").target
    rig = rig_to_json(target)
    rig["offsets"] = (np.array(rig["offsets"]) * 0.01).tolist()  # the user's rig in metres
    r = humanoid.http.put(f"/sessions/{s['id']}/rig", json={"rig": rig}, headers=humanoid.auth(s))
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["joints"] == len(target.names) and body["root"] == "mixamorig:Hips"
    assert body["mapped"]["Hips"] == "mixamorig:Hips" and body["scale"] == pytest.approx(0.01)
    greeting, on_rig = _stream(humanoid, s, rig="session")
    _, builtin = _stream(humanoid, s, rig="mixamo")
    assert greeting["units"] == "rig" and greeting["rig"]["name"] == "session"
    np.testing.assert_allclose(
        [f["rotations"] for f in on_rig], [f["rotations"] for f in builtin], atol=1e-5
    )
    np.testing.assert_allclose(
        [f["root"] for f in on_rig], 0.01 * np.array([f["root"] for f in builtin]), atol=1e-5
    )
    assert _closed(humanoid, s, rig="session", units="m")[0] == 4422
    r = humanoid.http.delete(f"/sessions/{s['id']}/rig", headers=humanoid.auth(s))
    assert r.status_code == 204
    assert "no rig uploaded" in _closed(humanoid, s, rig="session")[1]


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ({"rig": {"names": ["a"]}}, "names, parents and offsets"),
        ({"rig": {"names": ["a", "a"], "parents": [-1, 0], "offsets": [[0, 0, 0]] * 2}}, "unique"),
        (
            {"rig": {"names": ["pelvis"], "parents": [-1], "offsets": [[0, 1, 0]]}, "map": "nope"},
            "map must be",
        ),
        (
            {"rig": {"names": ["x", "y"], "parents": [-1, 0], "offsets": [[0, 0, 0], [0, 1, 0]]}},
            "map",
        ),
    ],
)
def test_a_bad_rig_is_refused_with_the_reason(
    humanoid: LiveServer, body: dict[str, object], message: str
) -> None:
    s = humanoid.create(seed=3)
    r = humanoid.http.put(f"/sessions/{s['id']}/rig", json=body, headers=humanoid.auth(s))
    assert r.status_code == 422 and message in r.text, r.text


def test_an_unknown_rig_closes_with_4422_naming_the_rigs(humanoid: LiveServer) -> None:
    s = humanoid.create(seed=4)
    code, reason = _closed(humanoid, s, rig="bogus")
    assert code == 4422 and "mixamo" in reason and "session" in reason


def test_a_skeleton_without_the_bundled_names_has_no_builtin_rig(live: LiveServer) -> None:
    assert live.http.get("/skeleton").json()["rigs"] == []
    s = live.create(seed=5)
    code, reason = _closed(live, s, rig="vrm")
    assert code == 4422 and "upload" in reason


def test_an_uploaded_rig_moves_with_the_sessions_snapshot(humanoid: LiveServer) -> None:
    s = humanoid.create(seed=7)
    rig = rig_to_json(retarget_for(_skeleton(humanoid), "ue5").target)
    body = {"rig": rig, "map": "ue5"}
    r = humanoid.http.put(f"/sessions/{s['id']}/rig", json=body, headers=humanoid.auth(s))
    assert r.status_code == 200, r.text
    snap = humanoid.http.get(f"/sessions/{s['id']}/snapshot", headers=humanoid.auth(s)).json()
    assert snap["rig"] == body
    copy = humanoid.http.post("/sessions", json={"snapshot": snap})
    assert copy.status_code == 201, copy.text
    url = humanoid.stream_url(copy.json(), format="json", pace="fast", rig="session")
    with connect(url) as ws:  # the copy goes on from the snapshot's next frame
        greeting, on_rig = hello(ws), frames(ws, N)
    assert greeting["rig"]["names"] == rig["names"] and len(on_rig) == N
    assert on_rig[0]["seq"] == snap["next_seq"]
