"""tedi-client vmc: frames as VMC bundles (OSC over UDP) in Unity's axes, received on loopback."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass, field

import numpy as np
import pytest
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_server import BlockingOSCUDPServer

from tedi_client import Client, Frame
from tedi_client.cli import main
from tedi_client.retarget import VRM, quat_rotate
from tedi_client.vmc import (
    VmcPoser,
    VmcSender,
    humanoid_name,
    relay,
    to_unity_position,
    to_unity_rotation,
)
from tests.helpers.models import humanoid_model
from tests.helpers.rigs import HUMANOID
from tests.helpers.server import LiveServer, make_server

NAMES, PARENTS, OFFSETS = HUMANOID.names, HUMANOID.parents, HUMANOID.offsets
SKELETON = HUMANOID
BONES = {humanoid_name(v) for v in VRM.values()}  # every VRM bone: the skeleton has them all
HALF = np.sqrt(0.5)


@pytest.fixture
def humanoid() -> Iterator[LiveServer]:
    """A server of a tiny untrained model on the humanoid skeleton."""
    yield from make_server(humanoid_model())


@dataclass
class Bundle:
    """One received bundle: its messages by address (bones by name) and when T arrived."""

    root: tuple[object, ...] = ()
    bones: dict[str, tuple[float, ...]] = field(default_factory=dict)
    order: list[str] = field(default_factory=list)  # the addresses, as they came
    ok: tuple[object, ...] = ()
    t: float | None = None
    received: float = 0.0


class Receiver:
    """A VMC receiver on a free loopback port, collecting bundles (T closes each).

    Blocking, not threading: one thread handles the datagrams in order, so the messages of
    two bundles never interleave.
    """

    def __init__(self) -> None:
        dispatcher = Dispatcher()
        dispatcher.set_default_handler(self._on_message)
        self.server = BlockingOSCUDPServer(("127.0.0.1", 0), dispatcher)
        self.port = int(self.server.server_address[1])
        self.bundles: list[Bundle] = []
        self._open = Bundle()
        self._thread = threading.Thread(target=self.server.serve_forever, args=(0.05,))
        self._thread.start()

    def _on_message(self, address: str, *args: object) -> None:
        b = self._open
        b.order.append(address)
        if address == "/VMC/Ext/Root/Pos":
            b.root = args
        elif address == "/VMC/Ext/Bone/Pos":
            b.bones[str(args[0])] = tuple(float(a) for a in args[1:])  # type: ignore[arg-type]
        elif address == "/VMC/Ext/OK":
            b.ok = args
        elif address == "/VMC/Ext/T":
            b.t, b.received = float(args[0]), time.monotonic()  # type: ignore[arg-type]
            self.bundles.append(b)
            self._open = Bundle()

    def wait_for(self, count: int, timeout_s: float = 5.0) -> list[Bundle]:
        deadline = time.monotonic() + timeout_s
        while len(self.bundles) < count and time.monotonic() < deadline:
            time.sleep(0.01)
        return list(self.bundles)

    def close(self) -> None:
        self.server.shutdown()
        self._thread.join()
        self.server.server_close()


@pytest.fixture
def receiver() -> Iterator[Receiver]:
    r = Receiver()
    yield r
    r.close()


def quarter_turn_about_y() -> np.ndarray:
    return np.array([HALF, 0.0, HALF, 0.0])  # (w, x, y, z): +90° about +y


def test_a_quarter_turn_about_y_turns_the_other_way_in_unitys_mirrored_axes() -> None:
    """+90° about y takes the stream's forward (+z) to its left (+x); in Unity, whose x is
    mirrored, the same turn to the left takes +z to -x and is -90° about y."""
    q = quarter_turn_about_y()
    np.testing.assert_allclose(to_unity_rotation(q), [0.0, -HALF, 0.0, HALF])  # qx qy qz qw
    np.testing.assert_allclose(quat_rotate(q, np.array([0.0, 0, 1])), [1, 0, 0], atol=1e-12)
    qx, qy, qz, qw = to_unity_rotation(q)
    unity = np.array([qw, qx, qy, qz])
    np.testing.assert_allclose(quat_rotate(unity, np.array([0.0, 0, 1])), [-1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(to_unity_position(np.array([1.0, 2.0, 3.0])), [-1.0, 2.0, 3.0])
    # any rotation: rotating then mirroring is mirroring then rotating by the converted one
    rng = np.random.default_rng(0)
    qs = rng.normal(size=(100, 4))
    qs /= np.linalg.norm(qs, axis=-1, keepdims=True)
    vs = rng.normal(size=(100, 3))
    u = to_unity_rotation(qs)[:, [3, 0, 1, 2]]  # back to (w, x, y, z)
    np.testing.assert_allclose(
        to_unity_position(quat_rotate(qs, vs)), quat_rotate(u, to_unity_position(vs)), atol=1e-12
    )


def frame(root: tuple[float, float, float], hips: np.ndarray | None = None, seq: int = 0) -> Frame:
    """A frame of SKELETON in its rest T-pose, the Hips turned by `hips` (w, x, y, z)."""
    rotations = np.tile(np.array([1.0, 0, 0, 0], np.float32), (len(NAMES), 1))
    if hips is not None:
        rotations[NAMES.index("Hips")] = hips
    contacts = np.zeros(4, np.float32)
    return Frame(seq, seq / 30, np.array(root, np.float32), rotations, contacts, None, 0.0)


def test_a_frame_is_root_every_vrm_bone_ok_and_time_in_metres_and_unity_axes() -> None:
    poser = VmcPoser.for_skeleton(SKELETON)
    assert set(poser.bones) == BONES and len(poser.bones) == len(VRM)
    messages = poser.messages(frame((30.0, 95.0, -40.0), quarter_turn_about_y()), t=1.5)
    addresses = [m.address for m in messages]
    assert addresses == ["/VMC/Ext/Root/Pos"] + ["/VMC/Ext/Bone/Pos"] * len(VRM) + [
        "/VMC/Ext/OK",
        "/VMC/Ext/T",
    ]
    root = messages[0].params
    assert root[0] == "root"
    np.testing.assert_allclose(root[1:], [-0.3, 0, -0.4, 0, 0, 0, 1], atol=1e-6)  # ground point
    bones = {str(m.params[0]): np.array(m.params[1:], float) for m in messages[1:-2]}
    np.testing.assert_allclose(bones["Hips"][:3], [0, 0.95, 0], atol=1e-6)  # over the root
    np.testing.assert_allclose(bones["Hips"][3:], [0, -HALF, 0, HALF], atol=1e-6)
    for name in BONES - {"Hips"}:  # the T-pose is the normalized humanoid's identity rest
        np.testing.assert_allclose(bones[name][3:], [0, 0, 0, 1], atol=1e-6, err_msg=name)
    np.testing.assert_allclose(bones["LeftUpperArm"][:3], [-0.15, 0, 0], atol=1e-6)  # left: -x
    np.testing.assert_allclose(bones["RightLowerLeg"][:3], [0, -0.42, 0], atol=1e-6)
    assert messages[-2].params == [1] and messages[-1].params == [pytest.approx(1.5)]


def test_relay_sends_each_frame_as_one_bundle_timed_from_the_first(receiver: Receiver) -> None:
    async def frames() -> AsyncIterator[Frame]:
        for seq in range(100, 110):
            yield frame((seq, 90.0, 0.0), seq=seq)

    sender = VmcSender(VmcPoser.for_skeleton(SKELETON), port=receiver.port)
    try:
        assert asyncio.run(relay(frames(), sender)) == 10 and sender.sent == 10
    finally:
        sender.close()
    bundles = receiver.wait_for(10)
    assert [b.t for b in bundles] == pytest.approx([i / 30 for i in range(10)])
    assert [b.root[1] for b in bundles] == pytest.approx([-s / 100 for s in range(100, 110)])


def test_vmc_relays_a_live_session_at_the_streams_rate(
    humanoid: LiveServer, receiver: Receiver, capsys: pytest.CaptureFixture[str]
) -> None:
    with Client(humanoid.url) as client:
        session = client.create_session(seed=5)
        argv = ["--url", humanoid.url, "vmc", "--session", session.id, f"--token={session.token}"]
        assert main([*argv, "--port", str(receiver.port), "--seconds", "2"]) == 0
        assert session.status().id == session.id  # not deleted: it was not ours
    out = capsys.readouterr()
    assert out.out.startswith(f"relayed 60 frames (2.0 s) of session {session.id} to 127.0.0.1:")
    assert "VMC to 127.0.0.1:" in out.err and "LeftUpperArm" in out.err
    bundles = receiver.wait_for(60)
    assert len(bundles) == 60
    span = bundles[-1].received - bundles[0].received
    assert 20 < (len(bundles) - 1) / span < 40  # the stream's 30 a second, on a noisy machine
    assert [b.t for b in bundles] == pytest.approx([i / 30 for i in range(60)], abs=1e-6)
    for b in bundles:
        assert b.order[0] == "/VMC/Ext/Root/Pos" and b.order[-2:] == ["/VMC/Ext/OK", "/VMC/Ext/T"]
        assert b.root[0] == "root" and b.ok == (1,)
        assert set(b.bones) == BONES
        values = np.array(list(b.bones.values()))  # (bones, 7): px py pz qx qy qz qw
        assert np.isfinite(values).all()
        np.testing.assert_allclose(np.linalg.norm(values[:, 3:], axis=-1), 1.0, atol=1e-5)
    hips = np.array([b.bones["Hips"][3:] for b in bundles])
    assert np.ptp(hips, axis=0).max() > 1e-3  # the model moves it: not a rest pose sent 60 times


def test_vmc_on_a_skeleton_the_vrm_humanoid_does_not_fit_exits_2(
    live: LiveServer, receiver: Receiver, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--url", live.url, "vmc", "--port", str(receiver.port), "--seconds", "1"]
    assert main(argv) == 2
    assert "does not fit the VRM humanoid" in capsys.readouterr().err
    assert live.http.get("/healthz").json()["sessions"] == 0  # checked before any session
    with pytest.raises(SystemExit) as done:
        main(["vmc", "--port", "70000"])
    assert done.value.code == 2


def test_vmc_help_documents_its_options(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        main(["vmc", "--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    for option in ("--session", "--token", "--host", "--port", "--seconds", "39539"):
        assert option in text, option
