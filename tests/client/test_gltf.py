"""Recording to binary glTF, re-read with pygltflib: forward kinematics of its nodes and keyframes
puts every joint where forward kinematics of the BVH recording of the same frames does."""

from __future__ import annotations

import asyncio
import json
import struct
from pathlib import Path

import numpy as np
import pygltflib as gl
import pytest

from tedi_client import AsyncClient, Client, Frame, write_bvh
from tedi_client.bvh import quat_to_matrix
from tedi_client.cli import main as client_main
from tedi_client.gltf import format_glb, motion_glb
from tedi_client.recording import write_recording
from tedi_client.records import Skeleton
from tedi_core.cli.generate import main as generate_main
from tedi_core.data.bvh import read_bvh
from tedi_core.data.motion import Motion
from tests.helpers.checkpoints import tiny_checkpoint
from tests.helpers.rigs import TALL, random_frames
from tests.helpers.server import LiveServer

POSITION_TOLERANCE_M = 1e-4


def _floats(doc: gl.GLTF2, blob: bytes, index: int) -> np.ndarray:
    """Accessor `index` as (count, components) float64 (float32 or uint16 stored)."""
    acc = doc.accessors[index]
    view = doc.bufferViews[acc.bufferView]
    dtype = np.float32 if acc.componentType == gl.FLOAT else np.uint16
    width = {gl.SCALAR: 1, gl.VEC3: 3, gl.VEC4: 4, gl.MAT4: 16}[acc.type]
    start = view.byteOffset + (acc.byteOffset or 0)
    data = np.frombuffer(blob, dtype, acc.count * width, start)
    return data.reshape(acc.count, width).astype(np.float64)


def gltf_world_positions(path: Path) -> tuple[gl.GLTF2, np.ndarray]:
    """The document and (N, J, 3) world positions of its skin's joints at every keyframe."""
    doc = gl.GLTF2.load(str(path))
    blob = doc.binary_blob()
    joints = doc.skins[0].joints
    count = doc.accessors[doc.animations[0].samplers[0].input].count
    rotations = np.broadcast_to(np.eye(3), (count, len(doc.nodes), 3, 3)).copy()
    translations = np.array([n.translation or [0, 0, 0] for n in doc.nodes], np.float64)
    translations = np.broadcast_to(translations, (count, len(doc.nodes), 3)).copy()
    for channel in doc.animations[0].channels:
        sampler = doc.animations[0].samplers[channel.sampler]
        assert sampler.interpolation == "LINEAR"
        values = _floats(doc, blob, sampler.output)
        if channel.target.path == "rotation":  # x, y, z, w
            rotations[:, channel.target.node] = quat_to_matrix(values[:, [3, 0, 1, 2]])
        else:
            translations[:, channel.target.node] = values
    parent = {c: i for i, n in enumerate(doc.nodes) for c in n.children}
    glob_rot, glob_pos = {}, {}
    for j in _top_down(doc, parent):
        p = parent.get(j)
        if p is None:
            glob_rot[j], glob_pos[j] = rotations[:, j], translations[:, j]
        else:
            glob_rot[j] = glob_rot[p] @ rotations[:, j]
            glob_pos[j] = glob_pos[p] + np.einsum("nij,nj->ni", glob_rot[p], translations[:, j])
    return doc, np.stack([glob_pos[j] for j in joints], axis=1)


def _top_down(doc: gl.GLTF2, parent: dict[int, int]) -> list[int]:
    order = [i for i in range(len(doc.nodes)) if i not in parent]
    for j in order:
        order.extend(doc.nodes[j].children)
    return order


def bvh_world_positions_m(skeleton: Skeleton, frames: list[Frame], path: Path) -> np.ndarray:
    """(N, J, 3) world positions, in metres, of the BVH recording of `frames` re-read."""
    write_bvh(path, skeleton, frames)
    return Motion.from_bvh(read_bvh(path)).global_positions().double().numpy() * 0.01


def assert_glb_is_the_bvh(skeleton: Skeleton, frames: list[Frame], tmp_path: Path) -> float:
    """Same joints, same frames, same world positions as the BVH path; the max error (m)."""
    path = tmp_path / "motion.glb"
    path.write_bytes(format_glb(skeleton, frames))
    doc, positions = gltf_world_positions(path)
    assert [doc.nodes[j].name for j in doc.skins[0].joints] == list(skeleton.names)
    assert positions.shape == (len(frames), skeleton.num_joints, 3)
    want = bvh_world_positions_m(skeleton, frames, tmp_path / "motion.bvh")
    error = float(np.abs(positions - want).max())
    assert error < POSITION_TOLERANCE_M
    return error


def test_fk_of_the_glb_matches_the_bvh_on_a_carrier_skeleton(tmp_path: Path) -> None:
    error = assert_glb_is_the_bvh(TALL, random_frames(TALL, 40, seed=1), tmp_path)
    assert error < POSITION_TOLERANCE_M


def test_keyframes_are_at_k_over_fps_with_one_channel_per_joint_and_the_root_translation(
    tmp_path: Path,
) -> None:
    path = tmp_path / "m.glb"
    path.write_bytes(format_glb(TALL, random_frames(TALL, 12, seed=2)))
    doc = gl.GLTF2.load(str(path))
    (clip,) = doc.animations
    times = _floats(doc, doc.binary_blob(), clip.samplers[0].input)[:, 0]
    np.testing.assert_allclose(times, np.arange(12) / 30.0, rtol=1e-6)
    targets = sorted((c.target.node, c.target.path) for c in clip.channels)
    assert targets == sorted([(j, "rotation") for j in range(6)] + [(TALL.root, "translation")])


def test_inverse_bind_matrices_undo_the_rest_pose_in_metres(tmp_path: Path) -> None:
    path = tmp_path / "m.glb"
    path.write_bytes(format_glb(TALL, random_frames(TALL, 2, seed=3)))
    doc = gl.GLTF2.load(str(path))
    skin = doc.skins[0]
    ibm = _floats(doc, doc.binary_blob(), skin.inverseBindMatrices).reshape(-1, 4, 4)
    ibm = ibm.transpose(0, 2, 1)  # column-major on file
    rest = np.zeros((len(skin.joints), 3))
    for j in skin.joints:  # rest pose: no rotations, offsets summed
        p = TALL.parents[j]
        rest[j] = np.asarray(doc.nodes[j].translation) + (rest[p] if p >= 0 else 0)
    bind = np.broadcast_to(np.eye(4), ibm.shape).copy()
    bind[:, :3, 3] = rest
    np.testing.assert_allclose(ibm @ bind, np.broadcast_to(np.eye(4), ibm.shape), atol=1e-6)
    height = rest[TALL.names.index("Head"), 1] - rest[TALL.names.index("Foot"), 1]
    assert height == pytest.approx(1.7, abs=1e-6)  # 170 cm is 1.7 m
    (mesh_node,) = [n for n in doc.nodes if n.mesh is not None]
    assert mesh_node.skin == 0 and doc.nodes.index(mesh_node) in doc.scenes[0].nodes
    (primitive,) = doc.meshes[mesh_node.mesh].primitives  # the skinned attributes, where
    attributes = primitive.attributes  # glTF puts them (not in `extensions`)
    assert attributes.POSITION is not None and not primitive.extensions
    assert attributes.JOINTS_0 is not None and attributes.WEIGHTS_0 is not None
    positions = _floats(doc, doc.binary_blob(), attributes.POSITION)
    assert positions.size and positions.size % 3 == 0


def test_the_file_is_a_glb_container(tmp_path: Path) -> None:
    data = format_glb(TALL, random_frames(TALL, 3, seed=4))
    magic, version, length = struct.unpack_from("<4sII", data)
    assert (magic, version, length) == (b"glTF", 2, len(data))
    size, kind = struct.unpack_from("<I4s", data, 12)
    assert kind == b"JSON" and json.loads(data[20 : 20 + size])["asset"]["version"] == "2.0"


def test_units_in_metres_are_not_scaled_and_unknown_units_raise() -> None:
    frames = random_frames(TALL, 2, seed=5)
    quats = np.stack([f.rotations for f in frames]).astype(np.float64)
    root = np.stack([f.root for f in frames]).astype(np.float64)
    doc = gl.GLTF2.load_from_bytes(motion_glb(TALL, root, quats, 30.0, "m"))
    assert doc.nodes[2].translation == pytest.approx([0.0, 40.0, 0.0])
    with pytest.raises(ValueError, match="units"):
        motion_glb(TALL, root, quats, 30.0, "ft")
    with pytest.raises(ValueError, match="no frames"):
        format_glb(TALL, [])


def test_on_a_carrier_skeleton_the_glb_poses_every_joint_where_the_server_does(
    carrier: LiveServer, tmp_path: Path
) -> None:
    """joint_Root carries Hips: forward kinematics of the file puts every joint where the
    server's own forward kinematics does, and where the BVH recording does."""
    path = tmp_path / "carrier.glb"
    with Client(carrier.url) as client:
        skeleton = client.skeleton()
        session = client.create_session(seed=4)
        frames = list(session.frames(pace="fast", positions=True, count=60))
    write_recording(path, skeleton, frames)
    doc, positions = gltf_world_positions(path)
    assert positions.shape == (60, skeleton.num_joints, 3) == (60, 8, 3)
    assert len(doc.skins[0].joints) == skeleton.num_joints
    want = bvh_world_positions_m(skeleton, frames, tmp_path / "carrier.bvh")
    assert float(np.abs(positions - want).max()) < POSITION_TOLERANCE_M
    server = np.stack([f.positions for f in frames if f.positions is not None]) * 0.01
    np.testing.assert_allclose(positions, server, atol=POSITION_TOLERANCE_M)


def test_session_record_writes_a_glb_by_its_suffix(live: LiveServer, tmp_path: Path) -> None:
    with Client(live.url) as client:
        skeleton = client.skeleton()
        session = client.create_session(seed=21)
        frames = list(session.record(tmp_path / "walk.glb", count=30))
    assert [f.seq for f in frames] == list(range(30))
    assert (tmp_path / "walk.glb").read_bytes() == format_glb(skeleton, frames)


def test_async_session_record_writes_a_glb_by_its_suffix(live: LiveServer, tmp_path: Path) -> None:
    async def scenario() -> tuple[Skeleton, list[Frame]]:
        async with AsyncClient(live.url) as client:
            skeleton = await client.skeleton()
            session = await client.create_session(seed=21)
            return skeleton, list(await session.record(tmp_path / "walk.glb", count=10))

    skeleton, frames = asyncio.run(scenario())
    assert len(frames) == 10
    assert (tmp_path / "walk.glb").read_bytes() == format_glb(skeleton, frames)


def test_tedi_client_record_writes_a_glb_by_its_suffix(live: LiveServer, tmp_path: Path) -> None:
    out = tmp_path / "walk.GLB"
    argv = ["--url", live.url, "record", "--seconds", "1", "--out", str(out), "--fast"]
    assert client_main([*argv, "--quiet"]) == 0
    doc = gl.GLTF2.load_from_bytes(out.read_bytes())
    assert doc.accessors[doc.animations[0].samplers[0].input].count == 30
    bvh = tmp_path / "walk.bvh"
    assert client_main(["--url", live.url, "record", "--seconds", "1", "--out", str(bvh)]) == 0
    assert bvh.read_text().startswith("HIERARCHY")


def test_tedi_generate_writes_a_glb(tmp_path: Path) -> None:
    tiny_checkpoint(tmp_path / "m.pt")
    out = tmp_path / "gen.glb"
    argv = ["--checkpoint", str(tmp_path / "m.pt"), "--frames", "20", "--out", str(out)]
    assert generate_main(argv) == 0
    doc, positions = gltf_world_positions(out)
    assert positions.shape[0] == 20 and np.isfinite(positions).all()
    assert len(doc.animations) == 1 and len(doc.skins) == 1
