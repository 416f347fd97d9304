"""REST routes and every error status of the contract, against a live server."""

from __future__ import annotations

import json
import time

import pytest

from tests.helpers.server import LiveServer, connect, error, frames, hello, make_server
from tests.helpers.synthetic import clip_bvh


def test_model_routes_describe_the_skeleton_and_clips(live: LiveServer) -> None:
    skel = live.http.get("/skeleton").json()
    assert [j["name"] for j in skel["joints"]][:2] == ["Hips", "Leg_L"]
    assert skel["joints"][1]["parent"] == 0 and skel["root"] == 0 and skel["fps"] == 30.0
    assert skel["frames_per_step"] == [1, 2, 4]
    assert live.http.get("/healthz").json()["status"] == "ok"
    assert isinstance(live.http.get("/clips").json(), list)
    text = live.http.get("/metrics").text
    for name in (
        "tedi_sessions",
        "tedi_step_seconds_bucket",
        "tedi_batch_size_bucket",
        "tedi_lookahead_frames",
        "tedi_client_lag_frames",
    ):
        assert name in text


def test_openapi_schema_lists_every_route_with_its_bodies(live: LiveServer) -> None:
    schema = live.http.get("/openapi.json").json()
    paths = schema["paths"]
    for path, methods in {
        "/sessions": {"post"},
        "/sessions/{session_id}": {"get", "delete"},
        "/sessions/{session_id}/primer": {"put"},
        "/sessions/{session_id}/guides": {"get", "post"},
        "/sessions/{session_id}/guides/{guide_id}": {"delete"},
        "/sessions/{session_id}/trajectory": {"post"},
        "/sessions/{session_id}/snapshot": {"get"},
        "/sessions/{session_id}/labels": {"put"},
        "/skeleton": {"get"},
        "/labels": {"get"},
        "/clips": {"get"},
        "/healthz": {"get"},
        "/metrics": {"get"},
    }.items():
        assert methods <= set(paths[path]), path
    assert "requestBody" in paths["/sessions/{session_id}/guides"]["post"]
    assert {"GuideInput", "TrajectoryInput", "SessionStatus"} <= set(
        schema["components"]["schemas"]
    )


def test_openapi_schema_declares_the_token_and_keys_as_security_schemes(
    live: LiveServer,
) -> None:
    schema = live.http.get("/openapi.json").json()
    schemes = schema["components"]["securitySchemes"]
    assert schemes["SessionToken"]["type"] == "http"
    assert schemes["SessionToken"]["scheme"] == "bearer"
    assert {k: schemes["SessionTokenQuery"][k] for k in ("type", "in", "name")} == {
        "type": "apiKey",
        "in": "query",
        "name": "token",
    }
    for scheme, header in (("ApiKey", "X-API-Key"), ("AdminKey", "X-Admin-Key")):
        assert {k: schemes[scheme][k] for k in ("type", "in", "name")} == {
            "type": "apiKey",
            "in": "header",
            "name": header,
        }
    paths = schema["paths"]
    token = [{"SessionToken": []}, {"SessionTokenQuery": []}]  # either one
    assert paths["/sessions"]["post"]["security"] == [{"ApiKey": []}]
    assert paths["/sessions/{session_id}"]["get"]["security"] == token
    assert paths["/sessions/{session_id}/labels"]["put"]["security"] == token
    assert paths["/admin/drain"]["post"]["security"] == [{"AdminKey": []}]
    assert "security" not in paths["/skeleton"]["get"]
    parameters = paths["/sessions/{session_id}"]["get"].get("parameters", [])
    assert {p["name"] for p in parameters} == {"session_id"}  # the token is no parameter now


def test_session_status_guides_list_and_cancel(live: LiveServer) -> None:
    s = live.create(seed=4)
    auth, sid = live.auth(s), s["id"]
    g = live.http.post(
        f"/sessions/{sid}/guides", headers=auth, json={"frame": 30, "bvh": clip_bvh()}
    )
    assert g.status_code == 201
    status = live.http.get(f"/sessions/{sid}", headers=auth).json()
    assert status["guides"][0]["start"] == 30 and status["earliest_schedulable"] in (
        5,
        6,
    )  # 6 once frame 0 is made
    assert live.http.get(f"/sessions/{sid}/guides", headers=auth).json()[0]["state"] == "scheduled"
    c = live.http.delete(f"/sessions/{sid}/guides/{g.json()['id']}", headers=auth)
    assert c.status_code == 200 and c.json()["state"] == "cancelled"
    error(live.http.delete(f"/sessions/{sid}/guides/99", headers=auth), 404)
    # the cancelled slot is free again
    again = live.http.post(
        f"/sessions/{sid}/guides", headers=auth, json={"frame": 30, "bvh": clip_bvh()}
    )
    assert again.status_code == 201


def test_every_error_of_the_contract_and_the_stream_goes_on(live: LiveServer) -> None:
    s = live.create(seed=2)
    auth, sid = live.auth(s), s["id"]
    # realtime: a fast stream that is not read runs hundreds of frames ahead into the socket
    # buffers, past the frames the guides below are scheduled at
    with connect(live.stream_url(s, pace="realtime")) as ws:
        hello(ws)
        seen = frames(ws, 40)
        assert error(live.http.get("/sessions/nope", headers=auth), 404)["error"] == "not_found"
        error(live.http.get(f"/sessions/{sid}"), 401)
        error(live.http.get(f"/sessions/{sid}", headers={"Authorization": "Bearer nope"}), 403)
        other = live.create(seed=3)
        error(live.http.get(f"/sessions/{sid}", headers=live.auth(other)), 403)
        url = f"/sessions/{sid}/guides"
        late = error(live.http.post(url, headers=auth, json={"frame": 3, "bvh": clip_bvh()}), 409)
        assert isinstance(late["earliest_frame"], int) and late["earliest_frame"] > 3
        ok = live.http.post(url, headers=auth, json={"frame": 400, "bvh": clip_bvh()})
        assert ok.status_code == 201
        clash = error(
            live.http.post(url, headers=auth, json={"frame": 405, "bvh": clip_bvh()}), 409
        )
        assert clash["earliest_frame"] == 410
        bad = error(
            live.http.post(url, headers=auth, json={"frame": 500, "bvh": "HIERARCHY\nROOT"}), 422
        )
        assert "BVH" in str(bad["message"])
        cmu_like = clip_bvh().replace("Leg_L", "LeftUpLeg")
        assert "skeleton" in str(
            error(live.http.post(url, headers=auth, json={"frame": 500, "bvh": cmu_like}), 422)[
                "message"
            ]
        )
        error(live.http.post(url, headers=auth, json={"frame": 500, "clip": "no-such-clip"}), 404)
        error(live.http.post(url, headers=auth, json={"frame": 500}), 422)
        error(live.http.post(url, headers=auth, json={"frame": 500, "bvh": clip_bvh(1000)}), 413)
        nan_frames = {"fps": 30, "root": [[0, float("nan"), 0]], "rotations": [[[1, 0, 0, 0]] * 7]}
        body = json.dumps({"frame": 500, "frames": nan_frames})  # NaN literal, as JS would not
        error(
            live.http.post(url, headers={**auth, "content-type": "application/json"}, content=body),
            422,
        )
        short = {"fps": 30, "root": [[0, 90, 0]], "rotations": [[[1, 0, 0, 0]] * 3]}
        error(live.http.post(url, headers=auth, json={"frame": 500, "frames": short}), 422)
        traj = f"/sessions/{sid}/trajectory"
        error(live.http.post(traj, headers=auth, json={"start": 0, "xz": [[0, 0]]}), 409)
        error(
            live.http.post(
                traj, headers=auth, json={"start": 900, "xz": [[0, 0]], "height": [1, 2]}
            ),
            422,
        )
        inf = json.dumps({"start": 900, "xz": [[0, float("inf")]]})
        as_json = {**auth, "content-type": "application/json"}
        error(live.http.post(traj, headers=as_json, content=inf), 422)
        huge = "x" * (live.app.state.tedi.settings.max_upload_bytes + 10)
        error(live.http.put(f"/sessions/{sid}/primer", headers=auth, json={"bvh": huge}), 413)
        error(live.http.post("/sessions", json={"frames_per_step": 3}), 422)
        error(live.http.post("/sessions", json={"fps": 60}), 422)
        two = {"bvh": clip_bvh(2)}  # shorter than one step of 4 frames
        assert "primer" in str(
            error(live.http.post("/sessions", json={"frames_per_step": 4, "primer": two}), 422)[
                "message"
            ]
        )
        error(live.http.post("/sessions", json={"snapshot": {"format": "nope"}}), 422)
        more = frames(ws, 40)
    seqs = [m["seq"] for m in seen + more]
    assert seqs == list(range(80))  # nothing above broke or paused the stream


def test_a_primer_upload_continues_from_it_without_a_gap(live: LiveServer) -> None:
    primer = clip_bvh(20, 7, fps=60.0)  # another fps: resampled to the model's 30
    s = live.create(seed=1, primer={"bvh": primer})
    with connect(live.stream_url(s, pace="fast")) as ws:
        hello(ws)
        got = frames(ws, 20)
        r = live.http.put(
            f"/sessions/{s['id']}/primer", headers=live.auth(s), json={"bvh": clip_bvh(24, 3)}
        )
        assert r.status_code == 200, r.text
        starts = r.json()["starts_at"]
        assert r.json()["primer_frames"] == 24
        got += frames(ws, starts + 10 - 20)
    assert [m["seq"] for m in got] == list(range(starts + 10))
    status = live.http.get(f"/sessions/{s['id']}", headers=live.auth(s)).json()
    assert status["primer"] == "upload.bvh"


def test_api_key_and_capacity_limits() -> None:
    for live in make_server(api_key="k3y", max_sessions=2):
        error(live.http.post("/sessions", json={}), 401)
        error(live.http.post("/sessions", json={}, headers={"X-API-Key": "nope"}), 403)
        for _ in range(2):
            assert (
                live.http.post("/sessions", json={}, headers={"X-API-Key": "k3y"}).status_code
                == 201
            )
        full = live.http.post("/sessions", json={}, headers={"X-API-Key": "k3y"})
        error(full, 429)
        assert full.headers["retry-after"]


def test_idle_sessions_expire_after_their_ttl() -> None:
    for live in make_server(session_ttl_s=0.3):
        s = live.create(seed=1)
        deadline = time.monotonic() + 10
        while live.http.get("/healthz").json()["sessions"]:  # a session request would touch it
            assert time.monotonic() < deadline
            time.sleep(0.1)
        error(live.http.get(f"/sessions/{s['id']}", headers=live.auth(s)), 404)


@pytest.mark.parametrize("s", [2, 4])
def test_frames_per_step_sessions_stream_too(live: LiveServer, s: int) -> None:
    session = live.create(seed=1, frames_per_step=s)
    with connect(live.stream_url(session, pace="fast")) as ws:
        assert hello(ws)["frames_per_step"] == s
        assert [m["seq"] for m in frames(ws, 33)] == list(range(33))
