"""Capacity-aware admission: the cost model, and a server that refuses (429, Retry-After) or
places ("auto") the sessions its measured step times cannot carry in real time."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tedi_server.capacity import Capacity, Group, Line, network_rows
from tests.helpers.models import tiny_conditioned_model
from tests.helpers.server import LiveServer, make_server

FPS = 30.0


def capacity(cores: int = 2, intercept: float = 0.010) -> Capacity:
    """Steps of `intercept` + 5 ms a row at every s; decoding 0.4 ms + 0.1 ms a frame."""
    cap = Capacity(FPS, cores=cores)
    rows = [(r, intercept + 0.005 * r) for r in (1, 4, 8, 16)]
    cap.fit({1: rows, 2: rows, 4: rows}, [(1, 0.0005), (8, 0.0012)])
    return cap


def test_a_line_fits_its_points_and_never_goes_below_zero() -> None:
    line = Line.fit([1, 4, 8, 16], [0.015, 0.030, 0.050, 0.090])
    assert line.intercept == pytest.approx(0.010) and line.slope == pytest.approx(0.005)
    assert Line.fit([3], [0.2])(10) == pytest.approx(0.2)  # one point: flat
    assert Line(-1.0, 0.1)(1) == 0.0
    with pytest.raises(ValueError, match="at least one"):
        Line.fit([], [])


def test_guided_labelled_streams_take_two_rows() -> None:
    assert network_rows(False, True, 3.0) == 1  # an unconditioned model: one pass always
    assert network_rows(True, False, 3.0) == 1  # no labels: the unlabelled row
    assert network_rows(True, True, 1.0) == 1  # the plain conditional model
    assert network_rows(True, True, 0.0) == 1  # labels ignored
    assert network_rows(True, True, 3.0) == 2  # both rows of classifier-free guidance


def test_the_bound_counts_steps_a_second_per_step_size() -> None:
    cap = capacity()
    # 4 sessions at s = 1: 30 steps/s of 4 rows (30 ms): 0.9 s of each second, over 0.8
    assert cap.busy({1: Group(4, 4)}) == pytest.approx(0.9)
    assert cap.sessions_at(1) == 3  # 3 rows: 25 ms x 30 = 0.75
    assert cap.sessions_at(2) == 8  # 15 steps/s: 8 rows, 50 ms x 15 = 0.75
    assert cap.sessions_at(1, rows=2) == 1  # two-row sessions: 6 rows would be 1.2 s
    assert cap.fits({1: Group(2, 2)}, 1, 1) and not cap.fits({1: Group(3, 3)}, 1, 1)
    # every s shares the engine thread: 2 at s = 1 (0.6 s) leave room for 2 rows only at s = 4
    assert cap.place({1: Group(2, 2)}, 2, [1, 2, 4]) == 4
    assert cap.place({1: Group(3, 3)}, 1, [1, 2, 4]) is None
    assert cap.headroom({}) == 1.0 and cap.headroom({1: Group(4, 4)}) < 0


def test_one_core_adds_the_decoder_to_the_engine() -> None:
    two, one = capacity(cores=2), capacity(cores=1)
    load = {1: Group(3, 3)}
    assert one.busy(load) > two.busy(load)
    assert one.busy(load) == pytest.approx(two.busy(load) + FPS * one.decode(3))


def test_observed_steps_move_the_fit_and_one_odd_step_cannot_swing_it() -> None:
    cap = capacity()
    assert cap.sessions_at(1) == 3
    cap.observe(1, 3, 100.0)  # one absurd step: clipped, and weighted 1/50
    assert cap.drift < 1.1
    for _ in range(200):  # a neighbour doubles every step's time
        cap.observe(1, 3, 2 * 0.025)
    assert cap.drift == pytest.approx(2.0, rel=0.02)
    assert cap.sessions_at(1) == 0  # 1 row: 2 x 15 ms x 30 = 0.9 s
    for _ in range(400):
        cap.observe(1, 3, 0.025)
    assert cap.sessions_at(1) == 3


def test_an_uncalibrated_capacity_admits_everything() -> None:
    cap = Capacity(FPS)
    assert not cap.calibrated and cap.fits({1: Group(100, 100)}, 1, 1) and cap.holds({})
    assert cap.sessions_at(1) == 0


# ------------------------------------------------------------------------------ the server
@pytest.fixture
def small() -> Iterator[LiveServer]:
    """A conditioned tiny model (guidance 3) whose capacity is set by hand: 5 ms a row, so 5
    one-row sessions at s = 1 (0.15 s of each second each), 10 at s = 2, 21 at s = 4."""
    for server in make_server(tiny_conditioned_model(guidance=3.0), warm_pool=0):
        server.app.state.tedi.engine.capacity = capacity(intercept=0.0)
        yield server


def test_the_server_calibrates_at_start_and_says_so(live: LiveServer) -> None:
    health = live.http.get("/healthz").json()
    assert health["backend"] in ("onnx", "torch") and health["precision"] == "float32"
    assert set(health["capacity"]) == {"1", "2", "4"}
    assert all(n >= 1 for n in health["capacity"].values())  # a tiny model: many sessions
    assert health["capacity"]["4"] >= health["capacity"]["1"]
    assert 0 < health["headroom"] <= 1
    metrics = live.http.get("/metrics").text
    assert 'tedi_capacity_sessions{frames_per_step="1"}' in metrics
    assert "tedi_capacity_headroom" in metrics


def test_a_session_beyond_capacity_gets_429_with_what_the_machine_holds(
    small: LiveServer,
) -> None:
    for _ in range(5):
        small.create(frames_per_step=1)
    r = small.http.post("/sessions", json={"frames_per_step": 1})
    assert r.status_code == 429 and r.headers["Retry-After"]
    body = r.json()
    assert body["error"] == "at_capacity"
    assert "5 at s = 1, 10 at s = 2, 21 at s = 4 sessions at 30 fps" in body["message"]
    assert body["capacity"] == {"1": 5, "2": 10, "4": 21}
    assert small.http.get("/healthz").json()["sessions"] == 5  # nothing half-made
    assert "tedi_sessions_refused_total 1.0" in small.http.get("/metrics").text


def test_auto_places_a_session_at_the_smallest_step_that_fits(small: LiveServer) -> None:
    placed = [small.create(frames_per_step="auto")["frames_per_step"] for _ in range(4)]
    assert placed == [1, 1, 1, 1]  # 0.6 s of each second
    labelled = small.create(frames_per_step="auto", action="walk")  # guidance 3: two rows
    assert labelled["frames_per_step"] == 2  # s = 1: 0.9 s; s = 2: 0.6 + 15 x 10 ms = 0.75
    assert small.create(frames_per_step="auto")["frames_per_step"] == 4  # 0.79
    r = small.http.post("/sessions", json={"frames_per_step": "auto"})
    assert r.status_code == 429
    r = small.http.post("/sessions", json={"frames_per_step": "fast"})
    assert r.status_code == 422


def test_a_label_change_that_adds_a_pass_beyond_capacity_is_refused_and_undone(
    small: LiveServer,
) -> None:
    sessions = [small.create(frames_per_step=1) for _ in range(5)]  # 5 rows: full
    s = sessions[0]
    r = small.http.put(f"/sessions/{s['id']}/labels", headers=small.auth(s), json={"action": "run"})
    assert r.status_code == 429, r.text  # with guidance 3, labels add the unlabelled pass
    status = small.http.get(f"/sessions/{s['id']}", headers=small.auth(s)).json()
    assert status["labels"] == {"action": None, "style": None}  # as it was
    r = small.http.put(
        f"/sessions/{s['id']}/labels",
        headers=small.auth(s),
        json={"action": "run", "guidance": 1.0},  # one labelled pass: fits
    )
    assert r.status_code == 200, r.text
