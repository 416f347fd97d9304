"""The model's conventions on the wire: GET /skeleton states them, a stream's `units` and
`quaternion` options convert its frames, and its hello echoes them with the model's hash."""

from __future__ import annotations

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed

from tests.helpers.server import LiveServer, connect, frames, hello

N = 12  # frames compared per stream


def _frames_of(live: LiveServer, session: dict[str, object], **query: object) -> tuple[dict, list]:
    """The hello and the first N frames (from seq 0) of `session` with these options, in JSON
    (full decimals of the float32 values)."""
    url = live.stream_url(session, format="json", pace="fast", positions="true", resume=-1, **query)
    with connect(url) as ws:
        return hello(ws), frames(ws, N)


def test_skeleton_states_units_axes_quaternion_order_and_model_hash(live: LiveServer) -> None:
    skel = live.http.get("/skeleton").json()
    assert {k: skel[k] for k in ("units", "up", "forward", "handedness", "quaternion_order")} == {
        "units": "cm",
        "up": "y",
        "forward": "z",
        "handedness": "right",
        "quaternion_order": "wxyz",
    }
    assert len(skel["model_hash"]) == 16


def test_the_default_hello_echoes_the_model_conventions_and_its_hash(live: LiveServer) -> None:
    s = live.create(seed=2)
    with connect(live.stream_url(s)) as ws:
        first = hello(ws)
    assert first["units"] == "cm" and first["quaternion"] == "wxyz"
    assert first["model_hash"] == live.http.get("/skeleton").json()["model_hash"]


def test_units_m_scales_root_and_positions_to_metres_exactly(live: LiveServer) -> None:
    s = live.create(seed=3)
    _, native = _frames_of(live, s)
    greeting, metres = _frames_of(live, s, units="m")
    assert greeting["units"] == "m"
    for cm, m in zip(native, metres, strict=True):
        for key in ("root", "positions"):
            expected = np.asarray(cm[key], np.float32) * np.float32(0.01)
            np.testing.assert_array_equal(np.asarray(m[key], np.float32), expected)
        assert m["rotations"] == cm["rotations"] and m["contacts"] == cm["contacts"]
    _, same = _frames_of(live, s, units="cm")
    assert same == native


def test_quaternion_xyzw_reorders_every_rotation(live: LiveServer) -> None:
    s = live.create(seed=4)
    _, native = _frames_of(live, s)
    greeting, reordered = _frames_of(live, s, quaternion="xyzw")
    assert greeting["quaternion"] == "xyzw" and greeting["units"] == "cm"
    for wxyz, xyzw in zip(native, reordered, strict=True):
        assert xyzw["rotations"] == [[x, y, z, w] for w, x, y, z in wxyz["rotations"]]
        assert xyzw["root"] == wxyz["root"] and xyzw["positions"] == wxyz["positions"]


@pytest.mark.parametrize(
    ("query", "reason"),
    [
        ({"units": "inch"}, "units must be cm or m"),
        ({"quaternion": "zyxw"}, "quaternion must be wxyz or xyzw"),
    ],
)
def test_a_bad_convention_option_closes_with_4422(
    live: LiveServer, query: dict[str, str], reason: str
) -> None:
    s = live.create(seed=5)
    with connect(live.stream_url(s, **query)) as ws, pytest.raises(ConnectionClosed) as closed:
        ws.recv(timeout=10)
    assert closed.value.rcvd is not None
    assert (closed.value.rcvd.code, closed.value.rcvd.reason) == (4422, reason)
