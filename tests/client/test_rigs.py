"""A user's rig read from its file (BVH, glTF with nodes above the joints, JSON), and
`tedi-client record --rig` writing recordings on a built-in rig and on a user's."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pygltflib as gl
import pytest

from tedi_client import Client
from tedi_client.bvh import format_bvh
from tedi_client.cli import main
from tedi_client.gltf import write_glb
from tedi_client.records import Skeleton
from tedi_client.retarget import (
    VRM,
    TargetRig,
    quat_mul,
    quat_rotate,
    retarget_for,
    topological_order,
)
from tedi_client.rigs import load_rig, rig_from_json, rig_to_json
from tests.helpers.models import humanoid_model
from tests.helpers.rigs import HUMANOID, TALL, random_frames
from tests.helpers.server import LiveServer, make_server

METRES = TALL.offsets * 0.01  # the glTF writer's metres


def bind_positions(rig: TargetRig) -> np.ndarray:
    """(J, 3) every joint's world position in the rig's bind pose, the root at its offset."""
    rest = rig.rest_rotations()
    world, pos = np.zeros((len(rig.names), 4)), np.zeros((len(rig.names), 3))
    for j in topological_order(rig.parents):
        p = rig.parents[j]
        world[j] = rest[j] if p < 0 else quat_mul(world[p], rest[j])
        pos[j] = rig.offsets[j] if p < 0 else pos[p] + quat_rotate(world[p], rig.offsets[j])
    return pos


def test_a_bvh_hierarchy_gives_names_parents_and_offsets(tmp_path: Path) -> None:
    path = tmp_path / "rig.bvh"
    path.write_text(format_bvh(TALL, random_frames(TALL, 3, seed=0)), encoding="utf-8")
    rig = load_rig(path)
    assert rig.names == TALL.names and rig.parents == TALL.parents
    np.testing.assert_allclose(rig.offsets, TALL.offsets, atol=1e-6)
    assert rig.rest is None and rig.root == TALL.names.index("Hips")


def test_a_glb_skin_gives_its_joints_in_metres(tmp_path: Path) -> None:
    path = tmp_path / "rig.glb"
    write_glb(path, TALL, random_frames(TALL, 3, seed=1))
    rig = load_rig(path)
    assert rig.names == TALL.names and rig.parents == TALL.parents
    np.testing.assert_allclose(rig.offsets, METRES, atol=1e-7)
    np.testing.assert_allclose(np.abs(rig.rest_rotations()[:, 0]), 1.0, atol=1e-7)


def test_nodes_above_the_joints_fold_into_the_top_joint(tmp_path: Path) -> None:
    """A Mixamo-style file: the skin under an 'Armature' node turned a quarter about x and
    scaled by 0.01, with the joints in centimetres and turned frames of their own."""
    plain = tmp_path / "plain.glb"
    write_glb(plain, TALL, random_frames(TALL, 2, seed=2))
    doc = gl.GLTF2().load(str(plain))
    tops = [i for i in doc.scenes[0].nodes if i in doc.skins[0].joints]
    s = np.sqrt(0.5)
    doc.nodes.append(
        gl.Node(name="Armature", children=tops, rotation=[-s, 0, 0, s], scale=[0.01] * 3)
    )
    doc.scenes[0].nodes = [n for n in doc.scenes[0].nodes if n not in tops] + [len(doc.nodes) - 1]
    for j in doc.skins[0].joints:
        doc.nodes[j].translation = [100 * v for v in doc.nodes[j].translation or [0, 0, 0]]
    # the Armature's quarter turn undone by the top joint, so the world pose stays upright
    top = doc.nodes[tops[0]]
    top.rotation = [s, 0, 0, s]
    top.translation = quat_rotate(np.array([s, s, 0, 0]), np.array(top.translation)).tolist()
    path = tmp_path / "armature.glb"
    doc.save(str(path))
    rig = load_rig(path)
    np.testing.assert_allclose(bind_positions(rig), bind_positions(load_rig(plain)), atol=1e-7)


def test_json_round_trips_and_bad_rigs_say_why() -> None:
    rest = np.tile([np.cos(0.2), 0, np.sin(0.2), 0], (TALL.num_joints, 1))
    rig = TargetRig(TALL.names, TALL.parents, TALL.offsets.astype(float), TALL.root, rest)
    back = rig_from_json(rig_to_json(rig))
    assert back.names == rig.names and back.parents == rig.parents and back.root == rig.root
    np.testing.assert_allclose(back.rest_rotations(), rest)
    good = rig_to_json(rig)
    for change, message in [
        ({"names": ["a"] * TALL.num_joints}, "unique"),
        ({"parents": [-1, 0, 1, 2, 1, 9]}, "parent"),
        ({"parents": [1, 0, 1, 2, 1, 4]}, "cycle"),
        ({"offsets": [[0, 0]] * TALL.num_joints}, "offsets"),
        ({"rest": [[0, 0, 0, 0]] * TALL.num_joints}, "length"),
        ({"root": 99}, "root"),
    ]:
        with pytest.raises(ValueError, match=message):
            rig_from_json({**good, **change})
    with pytest.raises(ValueError, match="names, parents and offsets"):
        rig_from_json({"names": ["a"]})


def test_files_that_are_no_rig_are_refused(tmp_path: Path) -> None:
    (tmp_path / "x.txt").write_text("hello", encoding="utf-8")
    (tmp_path / "x.bvh").write_text("HIERARCHY\nMOTION\n", encoding="utf-8")
    (tmp_path / "x.glb").write_bytes(b"not a gltf")
    for name, message in [("x.txt", "a rig is"), ("x.bvh", "no ROOT"), ("x.glb", "glTF")]:
        with pytest.raises(ValueError, match=message):
            load_rig(tmp_path / name)


@pytest.fixture(scope="module")
def humanoid() -> Iterator[LiveServer]:
    """A server of a tiny model on a skeleton with the bundled model's joint names."""
    yield from make_server(humanoid_model())


def test_record_writes_the_recording_on_a_builtin_rig_and_on_a_users_rig(
    humanoid: LiveServer, tmp_path: Path
) -> None:
    base = ["--url", humanoid.url, "record", "--seconds", "1", "--fast", "--quiet"]
    assert main([*base, "--out", str(tmp_path / "vrm.glb"), "--rig", "vrm"]) == 0
    on_vrm = load_rig(tmp_path / "vrm.glb")
    assert set(on_vrm.names) == set(VRM.values())
    users = rig_to_json(load_rig(tmp_path / "vrm.glb"))
    users["names"] = [f"my_{n}" for n in users["names"]]  # names no built-in map knows
    (tmp_path / "mine.json").write_text(json.dumps(users), encoding="utf-8")
    rename = {source: f"my_{target}" for source, target in VRM.items()}
    (tmp_path / "map.json").write_text(json.dumps(rename), encoding="utf-8")
    rig = ["--rig", str(tmp_path / "mine.json"), "--rig-map", str(tmp_path / "map.json")]
    assert main([*base, "--out", str(tmp_path / "mine.bvh"), *rig]) == 0
    written = load_rig(tmp_path / "mine.bvh")
    assert set(written.names) == set(users["names"])
    text = (tmp_path / "mine.bvh").read_text(encoding="utf-8")
    assert "Frames: 30" in text


def test_record_refuses_a_rig_it_cannot_use(humanoid: LiveServer, tmp_path: Path) -> None:
    base = ["--url", humanoid.url, "record", "--seconds", "1", "--fast", "--quiet"]
    out = str(tmp_path / "x.bvh")
    assert main([*base, "--out", out, "--rig", str(tmp_path / "missing.glb")]) == 2
    assert main([*base, "--out", out, "--rig-map", str(tmp_path / "map.json")]) == 2
    assert not (tmp_path / "x.bvh").exists()


def test_the_client_streams_on_a_rig_uploads_one_and_records_on_it(
    humanoid: LiveServer, tmp_path: Path
) -> None:
    with Client(humanoid.url) as client:
        session = client.create_session(seed=6)
        with session.frames(pace="fast", count=5, rig="vrm", resume=-1) as stream:
            on_vrm = list(stream)
            assert stream.hello is not None and stream.hello.rig is not None
            assert set(stream.hello.rig["names"]) == set(VRM.values())
        assert on_vrm[0].rotations.shape == (len(VRM), 4)
        users = load_rig_json(humanoid)
        answer = session.upload_rig(users)
        assert answer["joints"] == len(users.names) and answer["scale"] == pytest.approx(1.0)
        with session.frames(pace="fast", count=5, rig="session", resume=-1) as stream:
            on_users = list(stream)
            assert stream.hello is not None and stream.hello.units == "rig"
        np.testing.assert_allclose(
            [f.rotations for f in on_users], [f.rotations for f in on_vrm], atol=1e-5
        )
        frames = session.record(tmp_path / "vrm.bvh", count=30, rig="vrm")
        assert len(frames) == 30 and frames[0].rotations.shape[0] == len(HUMANOID.names)
        assert set(load_rig(tmp_path / "vrm.bvh").names) == set(VRM.values())
        session.delete()


def load_rig_json(live: LiveServer) -> TargetRig:
    """The built-in VRM rig of the live server's skeleton, as a user would upload it."""
    skeleton = Skeleton.from_json(live.http.get("/skeleton").json())
    return rig_from_json(rig_to_json(retarget_for(skeleton, "vrm").target))
