"""The browser viewer (clients/web) in headless Chromium, against a live server on loopback.

The server runs the tiny 7-joint model of tests/server (the rig test: the bundled model, whose
root has a joint above it); the page is the one tedi-serve mounts at /viewer/. The tests read
the page's `window.tediStats` over the DevTools protocol and compare screenshots where the
character is.
"""

from __future__ import annotations

import base64
import io
import json
import math
import time
from collections.abc import Iterator
from pathlib import Path
from unittest.mock import ANY

import httpx
import numpy as np
import pytest
from PIL import Image, ImageChops

from tedi_client.frames import Frame
from tedi_client.gltf import format_glb
from tedi_client.records import Skeleton
from tedi_core.data.bvh import write_bvh
from tedi_core.model.checkpoint import load_model
from tedi_server.frames import decode_message
from tests.helpers.browser import Chromium, Page, find_chromium
from tests.helpers.models import tiny_conditioned_model
from tests.helpers.rigs import TALL
from tests.helpers.server import LiveServer, connect, make_server
from tests.helpers.synthetic import synthetic_clip

CHROMIUM = find_chromium()
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="the viewer tests need Chromium (Debian: apt-get install chromium)"
)
STATS = "window.tediStats"
PAD = 24  # CSS pixels around the character's joints: bones and joint spheres have a size


@pytest.fixture(scope="module")
def live() -> Iterator[LiveServer]:
    yield from make_server()


@pytest.fixture(scope="module")
def conditioned() -> Iterator[LiveServer]:
    yield from make_server(tiny_conditioned_model(guidance=1.5))


@pytest.fixture(scope="module")
def bundled() -> Iterator[str]:
    """The URL of a server on the bundled default model."""
    for live in make_server(load_model()):
        yield live.url


@pytest.fixture(scope="module")
def browser() -> Iterator[Chromium]:
    assert CHROMIUM is not None
    chromium = Chromium(CHROMIUM)
    yield chromium
    chromium.close()


def open_viewer(browser: Chromium, url: str) -> Page:
    tab = browser.new_page()
    tab.goto(f"{url}/viewer/")
    tab.wait_for(f"{STATS} && {STATS}.ready", timeout=30)
    return tab


@pytest.fixture
def page(browser: Chromium, live: LiveServer) -> Iterator[Page]:
    """The viewer, loaded, with a session started from its Start button."""
    tab = open_viewer(browser, live.url)
    tab.click("#start")
    tab.wait_for(f"{STATS}.frames >= 10", timeout=30)
    yield tab
    tab.click("#end")
    tab.close()


@pytest.fixture
def clip_bvh(tmp_path: Path) -> Path:
    """Two seconds of motion of the tiny model's skeleton, as BVH."""
    path = tmp_path / "clip.bvh"
    write_bvh(path, synthetic_clip(frames=60, fps=30.0, seed=1).to_bvh())
    return path


def changed_fraction(a: bytes, b: bytes, threshold: int = 16) -> float:
    """Share of pixels whose difference (as luminance, of 255) exceeds `threshold`."""
    first, second = (Image.open(io.BytesIO(png)).convert("RGB") for png in (a, b))
    counts = ImageChops.difference(first, second).convert("L").histogram()
    return sum(counts[threshold + 1 :]) / max(1, sum(counts))


def bright_fraction(png: bytes, level: int = 110) -> float:
    """Share of pixels brighter than `level`: the lit bones against the dark ground."""
    counts = Image.open(io.BytesIO(png)).convert("L").histogram()
    return sum(counts[level + 1 :]) / max(1, sum(counts))


def character_clip(page: Page) -> dict[str, float]:
    box = page.evaluate(f"{STATS}.characterBox")
    assert box is not None, "the character is not drawn"
    width, height = page.browser.width, page.browser.height
    x0, y0 = max(0.0, box["x"] - PAD), max(0.0, box["y"] - PAD)
    x1, y1 = min(width, box["x"] + box["w"] + PAD), min(height, box["y"] + box["h"] + PAD)
    assert x1 - x0 > PAD and y1 - y0 > PAD, f"the character is off screen: {box}"
    return {"x": x0, "y": y0, "width": x1 - x0, "height": y1 - y0}


def test_viewer_streams_frames_and_draws_a_moving_character(page: Page, live: LiveServer) -> None:
    stats = page.wait_for(f"{STATS}.frames >= 45 && {STATS}", timeout=30)
    assert stats["state"] == "open"
    assert stats["session"] is not None
    assert (stats["connections"], stats["gaps"], stats["repeats"]) == (1, 0, 0)
    assert stats["seq"] >= 44
    assert 10 < stats["fps"] < 60  # pace=realtime: 30 frames per second
    clip = character_clip(page)
    before = page.screenshot(clip)
    time.sleep(1.0)
    after = page.screenshot(clip)
    assert bright_fraction(before) > 0.005, "no character pixels where its joints project"
    assert changed_fraction(before, after) > 0.01, "the character did not move in 1 s"
    hud = page.evaluate("document.getElementById('hud').innerText")
    assert "open" in hud and str(stats["session"]) in hud
    assert page.console_errors() == []
    assert page.evaluate(f"{STATS}.errors") == []
    local = [u for u in page.requested_urls() if not u.startswith((live.url, "data:"))]
    assert local == [], "the viewer must load nothing from outside the server"


def test_viewer_resumes_without_a_gap_when_the_socket_drops(page: Page) -> None:
    before = page.evaluate(f"{STATS}.seq")
    page.evaluate("window.tediViewer.stream.socket.close(4000, 'test: dropped')")
    stats = page.wait_for(
        f"{STATS}.connections >= 2 && {STATS}.seq >= {before + 30} && {STATS}", timeout=30
    )
    assert (stats["gaps"], stats["repeats"]) == (0, 0)
    assert stats["lastClose"]["code"] == 4000
    assert stats["state"] == "open"
    assert page.console_errors() == []
    assert stats["errors"] == []


def test_viewer_schedules_a_guide_a_path_and_a_primer(page: Page, clip_bvh: Path) -> None:
    page.set_file("#guide-file", clip_bvh)
    page.wait_for("!document.getElementById('guide-send').disabled", timeout=5)
    seq = page.evaluate(f"{STATS}.seq")
    page.click("#guide-send")
    guide = page.wait_for(f"{STATS}.guides[0]", timeout=10)
    assert guide["name"] == "upload.bvh"
    assert guide["start"] >= seq + 90  # 3 s at 30 fps
    assert guide["last"] == guide["start"] + 59
    page.wait_for("document.getElementById('stat-guide').innerText.includes('starts in')", 5)

    page.click("#path-draw")
    width, height = page.browser.width, page.browser.height
    for x, y in [(width * 0.55, height * 0.8), (width * 0.35, height * 0.85)]:
        page.click_at(x, y)  # below the horizon: on the ground
    page.wait_for("window.tediViewer.draft.length === 3", timeout=5)
    page.click("#path-send")
    trajectory = page.wait_for(f"{STATS}.trajectory", timeout=10)
    assert trajectory["last"] > trajectory["start"] > seq

    page.set_file("#primer-file", clip_bvh)
    page.click("#primer-send")
    page.wait_for(f"{STATS}.guides[0].state === 'cancelled'", timeout=20)
    assert page.evaluate(f"{STATS}.trajectory") is None
    resumed = page.evaluate(f"{STATS}.seq")
    page.wait_for(f"{STATS}.seq >= {resumed + 30}", timeout=30)
    assert page.console_errors() == []
    assert page.evaluate(f"{STATS}.errors") == []


def test_rig_puts_every_joint_where_the_server_fk_puts_it(browser: Chromium, bundled: str) -> None:
    """The viewer drives its bone hierarchy from the local quaternions and the root position
    alone; the joints land on the global positions the server computes (positions=true)."""
    with httpx.Client(base_url=bundled, timeout=30) as http:
        session = http.post("/sessions", json={"seed": 3}).json()
        url = f"ws{bundled[4:]}{session['stream']}?token={session['token']}"
        with connect(f"{url}&positions=true&pace=fast") as ws:
            messages = [decode_message(ws.recv(timeout=30)) for _ in range(31)]
        http.delete(f"/sessions/{session['id']}", params={"token": session["token"]})
    frames = [m for m in messages if m["type"] == "frame"]
    tab = open_viewer(browser, bundled)
    try:
        for frame in frames[::10]:
            wire = {k: frame[k] for k in ("seq", "t", "root", "rotations", "contacts")}
            drawn = tab.evaluate(
                f"""(() => {{
                    const rig = window.tediViewer.rig;
                    rig.pose({json.dumps(wire)});
                    return rig.nodes.map((n) => n.getWorldPosition(n.position.clone()).toArray());
                }})()"""
            )
            pairs = zip(drawn, frame["positions"], strict=True)
            error = max(abs(a - b) for p, q in pairs for a, b in zip(p, q, strict=True))
            assert error < 1e-3, f"frame {frame['seq']}: joints {error:.2g} cm off"
        assert tab.console_errors() == []
    finally:
        tab.close()


def choose(page: Page, select: str, value: str) -> None:
    page.evaluate(
        f"""(() => {{
            const el = document.querySelector({json.dumps(select)});
            el.value = {json.dumps(value)};
            el.dispatchEvent(new Event("change"));
        }})()"""
    )


def test_viewer_switches_labels_with_its_two_drop_downs(
    browser: Chromium, conditioned: LiveServer
) -> None:
    tab = open_viewer(browser, conditioned.url)
    try:
        options = "(id) => [...document.getElementById(id).options].map((o) => o.value)"
        assert tab.evaluate(f"({options})('label-action')") == ["", "run", "walk", "wave"]
        assert tab.evaluate(f"({options})('label-style')") == ["", "happy", "tired"]
        assert tab.evaluate("document.getElementById('label-guidance').value") == "1.5"
        assert tab.evaluate("document.getElementById('labels-note').hidden") is True
        choose(tab, "#label-action", "walk")
        tab.click("#start")
        stats = tab.wait_for(f"{STATS}.frames >= 10 && {STATS}", timeout=30)
        assert stats["labels"] == {"action": "walk", "style": None}
        sid = stats["session"]
        choose(tab, "#label-action", "run")
        choose(tab, "#label-style", "tired")
        tab.evaluate("document.getElementById('label-guidance').value = '2'")
        tab.click("#labels-send")
        switched = tab.wait_for(f"{STATS}.switched", timeout=10)
        assert (switched["action"], switched["style"], switched["guidance"]) == ("run", "tired", 2)
        assert switched["frame"] > stats["seq"]
        tab.wait_for(f"{STATS}.seq >= {switched['frame']}", timeout=30)
        assert tab.evaluate(f"{STATS}.labels") == {"action": "run", "style": "tired"}
        hud = "document.getElementById('stat-labels').innerText"
        tab.wait_for(f"{hud} === 'run / tired'", timeout=5)  # the HUD shows it within 0.1 s
        messages = tab.evaluate("document.getElementById('messages').innerText")
        assert f"from seq {switched['frame']}" in messages
        token = tab.evaluate("window.tediViewer.api.token")
        status = conditioned.http.get(f"/sessions/{sid}", params={"token": token}).json()
        assert status["guidance"] == 2.0
        assert tab.console_errors() == [] and tab.evaluate(f"{STATS}.errors") == []
        tab.click("#end")
    finally:
        tab.close()


def test_viewer_disables_the_label_controls_for_an_unconditioned_model(page: Page) -> None:
    for id_ in ("label-action", "label-style", "label-guidance", "labels-send"):
        assert page.evaluate(f"document.getElementById('{id_}').disabled") is True, id_
    assert page.evaluate("document.getElementById('labels-note').hidden") is False
    assert page.evaluate(f"{STATS}.labels") is None
    page.wait_for("document.getElementById('stat-labels').innerText.includes('no labels')", 5)


# -- live steering (clients/web/steer.js) ----------------------------------------------------
KEYS = {"KeyD": ("d", 68), "KeyW": ("w", 87), "KeyR": ("r", 82)}


def key(page: Page, kind: str, code: str) -> None:
    """A real key event (kind: keyDown or keyUp) of the key at `code`, as the keyboard sends it
    (no auto-repeat: a key held down sends one keyDown)."""
    name, vk = KEYS[code]
    page.send(
        "Input.dispatchKeyEvent",
        {"type": kind, "code": code, "key": name, "windowsVirtualKeyCode": vk},
    )


def root_at(page: Page) -> tuple[int, float, float]:
    """The newest frame's seq and root ground position (x, z)."""
    seq, root = page.evaluate("[window.tediViewer.latest.seq, window.tediViewer.latest.root]")
    return seq, root[0], root[2]


def unit(v: list[float]) -> list[float]:
    n = math.hypot(*v)
    assert n > 0, v
    return [c / n for c in v]


def server_control(live: LiveServer, page: Page, sid: str) -> object:
    token = page.evaluate("window.tediViewer.api.token")
    return live.http.get(f"/sessions/{sid}", params={"token": token}).json()["control"]


def test_viewer_steers_with_a_held_key_then_stops_and_releases(
    page: Page, live: LiveServer
) -> None:
    """D held: one control message to the camera's right at walk speed, and the root goes that
    way at about that speed; let go: a stop; R: velocity null, the model's motion again."""
    stats = page.evaluate(STATS)
    walk = stats["speeds"]["walk"]
    assert walk == 120  # the tiny model has no speed table: the fallback
    assert stats["commanded"] is None and stats["controls"] == 0
    fx, fz = page.evaluate("window.tediViewer.stage.groundForward()")
    right = [-fz, fx]  # D: the camera's right on the ground
    key(page, "keyDown", "KeyD")
    commanded = page.wait_for(f"{STATS}.commanded", timeout=10)
    assert abs(math.hypot(*commanded) - walk) < 1
    assert sum(a * b for a, b in zip(unit(commanded), right, strict=True)) > 0.999
    start = root_at(page)
    # Past the ramp (at most 0.8 s) and the command's lead, measure 1.5 s of stream frames.
    page.wait_for(f"{STATS}.seq >= {start[0] + 30}", timeout=30)
    a = root_at(page)
    page.wait_for(f"{STATS}.seq >= {a[0] + 45}", timeout=30)
    b = root_at(page)
    stats = page.evaluate(STATS)
    key(page, "keyUp", "KeyD")
    seconds = (b[0] - a[0]) / 30
    moved = [(b[1] - a[1]) / seconds, (b[2] - a[2]) / seconds]
    along = sum(m * r for m, r in zip(moved, right, strict=True))
    assert along > 0.9 * math.hypot(*moved), f"went {moved}, told {commanded}"
    assert 0.5 * walk < along < 1.5 * walk, f"{along:.0f} units/s along, walk {walk}"
    assert sum(m * r for m, r in zip(stats["actual"], right, strict=True)) > 0.5 * walk
    assert stats["controls"] == 1, "a held key sends once"
    hud = page.evaluate("document.getElementById('stat-steer').innerText")
    assert hud.startswith(f"cmd {round(math.hypot(*commanded))} ") and "actual" in hud

    stop = page.wait_for(f"{STATS}.commanded && {STATS}.commanded[0] === 0 && {STATS}", 10)
    assert stop["commanded"] == [0, 0] and stop["lastControl"]["velocity"] == [0, 0]
    assert stop["controls"] == 2
    sid = stop["session"]
    deadline = time.monotonic() + 10  # the server applies it before its next step
    while server_control(live, page, sid) != {"velocity": [0, 0], "facing": None, "frame": ANY}:
        assert time.monotonic() < deadline, server_control(live, page, sid)
        time.sleep(0.1)

    key(page, "keyDown", "KeyR")
    key(page, "keyUp", "KeyR")
    released = page.wait_for(f"{STATS}.controls === 3 && {STATS}", timeout=10)
    assert released["commanded"] is None and released["lastControl"]["velocity"] is None
    deadline = time.monotonic() + 10
    while server_control(live, page, sid) is not None:
        assert time.monotonic() < deadline, server_control(live, page, sid)
        time.sleep(0.1)
    assert page.console_errors() == [] and page.evaluate(f"{STATS}.errors") == []


FAKE_PAD = """(() => {
    window.fakePad = {connected: true, mapping: "standard", axes: [0, 0, 0, 0],
                      buttons: Array.from({length: 17}, () => ({pressed: false, value: 0}))};
    Object.defineProperty(navigator, "getGamepads", {value: () => [window.fakePad],
                                                     configurable: true});
})()"""


def test_viewer_steers_with_a_gamepad_and_not_from_an_input_field(page: Page) -> None:
    """The left stick pushed away at full tilt with A held: run speed away from the camera;
    centred (inside the dead zone): a stop; B: released. A key typed into a field steers not,
    and a control message the server refuses is reported while the stream goes on."""
    page.evaluate(FAKE_PAD)
    run = page.evaluate(f"{STATS}.speeds.run")
    forward = page.evaluate("window.tediViewer.stage.groundForward()")
    page.evaluate("window.fakePad.axes = [0, -1, 0, 0]; window.fakePad.buttons[0].pressed = true")
    commanded = page.wait_for(f"{STATS}.commanded", timeout=10)
    assert abs(math.hypot(*commanded) - run) < 1
    assert sum(a * b for a, b in zip(unit(commanded), forward, strict=True)) > 0.999
    page.evaluate("window.fakePad.axes = [0.1, 0.05, 0, 0]")  # inside the dead zone
    page.wait_for(f"{STATS}.commanded && {STATS}.commanded[0] === 0", timeout=10)
    assert page.evaluate(f"{STATS}.commanded") == [0, 0]
    page.evaluate("window.fakePad.buttons[1].pressed = true")  # B: release
    page.wait_for(f"{STATS}.lastControl && {STATS}.lastControl.velocity === null", timeout=10)
    page.evaluate("window.fakePad.buttons[1].pressed = false")
    sent = page.evaluate(f"{STATS}.controls")

    page.evaluate("document.getElementById('seed').focus()")
    key(page, "keyDown", "KeyW")
    time.sleep(0.5)
    key(page, "keyUp", "KeyW")
    assert page.evaluate(f"{STATS}.controls") == sent, "a key typed into a field steered"
    page.evaluate("document.activeElement.blur()")

    seq = page.evaluate(f"{STATS}.seq")
    page.evaluate(
        "window.tediViewer.stream.send({type: 'control', velocity: [1e9, 0], facing: null})"
    )
    errors = page.wait_for(f"{STATS}.errors.length && {STATS}.errors", timeout=10)
    assert errors[0].startswith("control refused: "), errors
    page.wait_for(f"{STATS}.seq >= {seq + 30} && {STATS}.state === 'open'", timeout=30)
    messages = page.evaluate("document.getElementById('messages').innerText")
    assert "control refused" in messages
    assert page.console_errors() == []


# -- the Python client's .glb in three.js (clients/python/gltf.py, vendored GLTFLoader) -------
# a carrier above the root, as the bundled model has, then legs, spine and head; centimetres
GLB_FRAMES = 20
GLB_CHECKED = (0, 7, 13)  # keyframes the mixer is set to (t = k / fps)
GLB_TOLERANCE_M = 1e-4

# Parses window.tediGlb (base64) with GLTFLoader, imported through the page's import map, and
# leaves what it found in window.tediGlbCheck: bones' world positions at each of `times`.
GLB_SCRIPT = """
import * as THREE from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
const fail = (e) => { window.tediGlbCheck = {error: String(e && e.stack || e)}; };
try {
  const bytes = Uint8Array.from(atob(window.tediGlb), (c) => c.charCodeAt(0));
  new GLTFLoader().parse(bytes.buffer, "", (gltf) => {
    try {
      const skinned = [];
      gltf.scene.traverse((o) => { if (o.isSkinnedMesh) skinned.push(o); });
      const bones = skinned.length ? skinned[0].skeleton.bones : [];
      const clip = gltf.animations[0];
      const mixer = new THREE.AnimationMixer(gltf.scene);
      if (clip) mixer.clipAction(clip).setLoop(THREE.LoopOnce, 1).play();
      const poses = window.tediGlbTimes.map((t) => {
        mixer.setTime(t);
        gltf.scene.updateMatrixWorld(true);
        return bones.map((b) => b.getWorldPosition(new THREE.Vector3()).toArray());
      });
      window.tediGlbCheck = {
        error: null,
        skinnedMeshes: skinned.length,
        bones: bones.map((b) => b.name),
        allBones: bones.every((b) => b.isBone),
        animations: gltf.animations.length,
        duration: clip ? clip.duration : null,
        tracks: clip ? clip.tracks.length : 0,
        poses,
      };
    } catch (e) { fail(e); }
  }, fail);
} catch (e) { fail(e); }
"""


def glb_frames(skeleton: Skeleton, n: int, seed: int) -> list[Frame]:
    """`n` frames of smooth random motion: rotations up to about 1 rad, the root wandering."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)[:, None, None] / skeleton.fps
    axes = rng.normal(size=(1, skeleton.num_joints, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    angle = 0.3 + 0.7 * np.sin(2 * np.pi * 0.8 * t + rng.uniform(0, 6, (1, skeleton.num_joints, 1)))
    quats = np.concatenate([np.cos(angle / 2), np.sin(angle / 2) * axes], axis=-1)
    roots = np.stack([40 * t[:, 0, 0], 90 + 5 * np.sin(6 * t[:, 0, 0]), -20 * t[:, 0, 0]], axis=1)
    return [
        Frame(
            i,
            i / skeleton.fps,
            roots[i].astype(np.float32),
            quats[i].astype(np.float32),
            np.zeros(0, np.float32),
            None,
            0.0,
        )
        for i in range(n)
    ]


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """(J, 3, 3) rotation matrices of (J, 4) quaternions w, x, y, z (normalised here)."""
    w, x, y, z = (q / np.linalg.norm(q, axis=-1, keepdims=True)).T
    return np.stack(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    ).transpose(2, 0, 1)


def fk_metres(skeleton: Skeleton, frame: Frame) -> np.ndarray:
    """(J, 3) world positions in metres: joints above the root at their offsets, the root at
    the frame's root, the rest at offset rotated by the parent's global rotation."""
    local = quat_matrix(frame.rotations.astype(np.float64))
    offsets = np.asarray(skeleton.offsets, np.float64)
    glob_rot = np.zeros_like(local)
    glob_pos = np.zeros((skeleton.num_joints, 3))
    for j, p in enumerate(skeleton.parents):  # parents come before their children
        parent_rot = glob_rot[p] if p >= 0 else np.eye(3)
        glob_rot[j] = parent_rot @ local[j]
        if j == skeleton.root:
            glob_pos[j] = frame.root
        else:
            glob_pos[j] = (glob_pos[p] if p >= 0 else 0) + parent_rot @ offsets[j]
    return glob_pos * 0.01  # the skeleton states no units: centimetres


def test_gltf_loader_loads_the_python_clients_glb(browser: Chromium, live: LiveServer) -> None:
    """The .glb of tedi_client.gltf parsed by three.js's GLTFLoader in the viewer's page: one
    skinned mesh over every joint, one clip of (N - 1) / fps seconds, and the mixer puts the
    bones where forward kinematics of the frames does."""
    skeleton = TALL
    frames = glb_frames(skeleton, GLB_FRAMES, seed=4)
    glb = base64.b64encode(format_glb(skeleton, frames)).decode("ascii")
    times = [k / skeleton.fps for k in GLB_CHECKED]
    tab = open_viewer(browser, live.url)
    try:
        tab.evaluate(f"window.tediGlb = {json.dumps(glb)}; window.tediGlbTimes = {times}; 0")
        tab.evaluate(
            f"""(() => {{
                const script = document.createElement("script");
                script.type = "module";
                script.textContent = {json.dumps(GLB_SCRIPT)};
                document.head.appendChild(script);
            }})()"""
        )
        found = tab.wait_for("window.tediGlbCheck", timeout=10)
        assert found["error"] is None, found["error"]
        assert found["skinnedMeshes"] == 1
        assert found["bones"] == list(skeleton.names) and found["allBones"]
        assert found["animations"] == 1
        assert found["tracks"] == skeleton.num_joints + 1  # rotations, and the root's translation
        assert abs(found["duration"] - (GLB_FRAMES - 1) / skeleton.fps) < 1e-6
        for k, pose in zip(GLB_CHECKED, found["poses"], strict=True):
            error = float(np.abs(np.array(pose) - fk_metres(skeleton, frames[k])).max())
            assert error < GLB_TOLERANCE_M, f"frame {k}: bones {error:.2g} m off"
        assert tab.console_errors() == []
        local = [u for u in tab.requested_urls() if not u.startswith((live.url, "data:"))]
        assert local == [], "GLTFLoader must load nothing from outside the server"
    finally:
        tab.close()
