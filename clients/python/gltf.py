"""Frames to a binary glTF 2.0 file (.glb), with numpy and pygltflib alone (no torch).

The file holds one scene, in metres, Y up (the stream's axes already):

    nodes       one per joint, in skeleton order, nested as the skeleton's parents, each at its
                rest translation (its offset, in metres) with no rotation; then one mesh node
    skin        every joint, with inverse bind matrices of the rest pose (identity rotations,
                so each is a translation by minus the joint's rest world position)
    mesh        a tiny triangle at each joint's rest position, skinned to that joint alone:
                importers (Blender, three.js) build an armature only for a skin a mesh uses
    animation   one, keyframe k at k / fps seconds, LINEAR: a rotation channel per joint
                (glTF's quaternion order, x, y, z, w, sign-continuous from frame to frame) and
                a translation channel for the root joint

The root joint's animated translation is the frame's world `root` expressed in its parent's
frame, t = G_p^T (root - P_p), exactly as the BVH writer (bvh.py) computes it, so that forward
kinematics of the file puts the root joint at `root` whatever the carriers above it do (the
bundled model's joint_Root above Hips). Joints above the root keep their offsets.

Units: the skeleton's `units` when the server states them ("cm", "mm" or "m"), else
centimetres are assumed (the bundled models' units) and everything is scaled by 0.01.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pygltflib as gl

from tedi_client.bvh import quat_to_matrix, root_translation
from tedi_client.frames import Frame
from tedi_client.records import Rig, Skeleton

METRES_PER_UNIT = {"mm": 0.001, "cm": 0.01, "m": 1.0}
DEFAULT_UNITS = "cm"
MARKER_SIZE = 0.02  # the marker triangles' legs, in metres


def format_glb(skeleton: Skeleton, frames: Sequence[Frame]) -> bytes:
    """The .glb bytes of `frames` (in the order given) posed on `skeleton`."""
    if not frames:
        raise ValueError("no frames to write")
    quats = np.stack([f.rotations for f in frames]).astype(np.float64)  # (N, J, 4)
    root = np.stack([f.root for f in frames]).astype(np.float64)  # (N, 3)
    return motion_glb(skeleton, root, quats, skeleton.fps, skeleton.units or DEFAULT_UNITS)


def write_glb(path: str | os.PathLike[str], skeleton: Skeleton, frames: Sequence[Frame]) -> None:
    """Write `frames` as a binary glTF file."""
    Path(path).write_bytes(format_glb(skeleton, frames))


def motion_glb(
    rig: Rig, root: np.ndarray, quats: np.ndarray, fps: float, units: str = DEFAULT_UNITS
) -> bytes:
    """The .glb bytes of a motion: root (N, 3) world position of `rig.root`, quats (N, J, 4)
    local rotations (w, x, y, z), both in the rig's `units`, at `fps` frames per second."""
    j = len(rig.names)
    if quats.ndim != 3 or quats.shape[1:] != (j, 4) or len(quats) == 0:
        raise ValueError(f"rotations must be (N, {j}, 4) with N >= 1, got {quats.shape}")
    if root.shape != (len(quats), 3):
        raise ValueError(f"root positions must be ({len(quats)}, 3), got {root.shape}")
    if units not in METRES_PER_UNIT:
        raise ValueError(f"units must be one of {sorted(METRES_PER_UNIT)}, got {units!r}")
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    scale = METRES_PER_UNIT[units]
    quats = continuous(quats / np.linalg.norm(quats, axis=-1, keepdims=True))
    translation = root_translation(rig, quat_to_matrix(quats), root) * scale  # (N, 3)
    builder = _Builder()
    offsets = np.asarray(rig.offsets, dtype=np.float64) * scale  # (J, 3)
    rest = rest_positions(rig.parents, offsets)  # (J, 3)
    builder.gltf.nodes = _joint_nodes(rig, offsets)
    builder.add_skin(rest)
    builder.add_animation(rig.root, np.arange(len(quats)) / fps, quats, translation)
    tops = [i for i, p in enumerate(rig.parents) if p < 0]
    builder.gltf.scenes = [gl.Scene(nodes=[*tops, j])]
    builder.gltf.scene = 0
    return builder.to_bytes()


def continuous(quats: np.ndarray) -> np.ndarray:
    """(N, J, 4) unit quaternions with signs flipped so consecutive frames have dot >= 0:
    the same rotations, and LINEAR (slerp) keyframes then turn the short way."""
    dots = np.sum(quats[1:] * quats[:-1], axis=-1)  # (N - 1, J)
    flips = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
    signs = np.concatenate([np.ones_like(quats[:1, :, 0]), flips], axis=0)  # (N, J)
    return quats * signs[..., None]


def rest_positions(parents: Sequence[int], offsets: np.ndarray) -> np.ndarray:
    """(J, 3) world positions of the rest pose (identity rotations): the summed offsets."""
    rest = offsets.copy()
    for i, p in enumerate(parents):
        if p >= 0:
            rest[i] = rest[p] + offsets[i]
    return rest


def _joint_nodes(rig: Rig, offsets: np.ndarray) -> list[gl.Node]:
    nodes = [
        gl.Node(name=name, translation=[float(x) for x in offsets[i]], children=[])
        for i, name in enumerate(rig.names)
    ]
    for i, p in enumerate(rig.parents):
        if p >= 0:
            nodes[p].children.append(i)
    return nodes


class _Builder:
    """A glTF document and its one binary buffer, filled accessor by accessor."""

    def __init__(self) -> None:
        self.gltf = gl.GLTF2(asset=gl.Asset(generator="tedi-stream-client", version="2.0"))
        self.blob = bytearray()

    def accessor(self, data: np.ndarray, kind: str, target: int | None = None) -> int:
        """Append (count, ...) `data` (float32, or uint16 for joint indices) as an accessor."""
        component = gl.UNSIGNED_SHORT if data.dtype == np.uint16 else gl.FLOAT
        raw = np.ascontiguousarray(data).tobytes()
        self.gltf.bufferViews.append(
            gl.BufferView(buffer=0, byteOffset=len(self.blob), byteLength=len(raw), target=target)
        )
        self.blob += raw + b"\0" * (-len(raw) % 4)
        flat = data.reshape(len(data), -1)
        bounds = kind in (gl.SCALAR, gl.VEC3) and component == gl.FLOAT
        self.gltf.accessors.append(
            gl.Accessor(
                bufferView=len(self.gltf.bufferViews) - 1,
                componentType=component,
                count=len(data),
                type=kind,
                min=flat.min(axis=0).tolist() if bounds else None,
                max=flat.max(axis=0).tolist() if bounds else None,
            )
        )
        return len(self.gltf.accessors) - 1

    def add_skin(self, rest: np.ndarray) -> None:
        """The skin of every joint, and the marker mesh on a node of its own using it."""
        j = len(rest)
        corners = np.array([[0, 0, 0], [MARKER_SIZE, 0, 0], [0, MARKER_SIZE, 0]])
        positions = (rest[:, None] + corners).reshape(-1, 3).astype(np.float32)  # (3J, 3)
        joints = np.zeros((3 * j, 4), dtype=np.uint16)
        joints[:, 0] = np.repeat(np.arange(j), 3)
        weights = np.zeros((3 * j, 4), dtype=np.float32)
        weights[:, 0] = 1.0
        attributes = gl.Attributes(
            POSITION=self.accessor(positions, gl.VEC3, gl.ARRAY_BUFFER),
            JOINTS_0=self.accessor(joints, gl.VEC4, gl.ARRAY_BUFFER),
            WEIGHTS_0=self.accessor(weights, gl.VEC4, gl.ARRAY_BUFFER),
        )
        self.gltf.meshes = [
            gl.Mesh(name="joints", primitives=[gl.Primitive(attributes=attributes)])
        ]
        inverse_bind = np.broadcast_to(np.eye(4), (j, 4, 4)).copy()  # (J, 4, 4)
        inverse_bind[:, :3, 3] = -rest
        # glTF matrices are column-major: the transpose's rows are the columns
        ibm = self.accessor(inverse_bind.transpose(0, 2, 1).astype(np.float32), gl.MAT4)
        self.gltf.skins = [gl.Skin(name="skeleton", joints=list(range(j)), inverseBindMatrices=ibm)]
        self.gltf.nodes.append(gl.Node(name="joints", mesh=0, skin=0))

    def add_animation(
        self, root: int, times: np.ndarray, quats: np.ndarray, translation: np.ndarray
    ) -> None:
        """One animation: rotations (N, J, 4) w, x, y, z of every joint, translation (N, 3)
        of joint `root`, at keyframe `times` (N,) seconds."""
        clip = gl.Animation(name="motion")
        time = self.accessor(times.astype(np.float32), gl.SCALAR)
        xyzw = quats[..., [1, 2, 3, 0]].astype(np.float32)  # (N, J, 4)
        for joint in range(quats.shape[1]):
            self._channel(clip, time, xyzw[:, joint], gl.VEC4, joint, "rotation")
        self._channel(clip, time, translation.astype(np.float32), gl.VEC3, root, "translation")
        self.gltf.animations = [clip]

    def _channel(
        self, clip: gl.Animation, time: int, values: np.ndarray, kind: str, node: int, path: str
    ) -> None:
        output = self.accessor(values, kind)
        clip.samplers.append(gl.AnimationSampler(input=time, output=output, interpolation="LINEAR"))
        target = gl.AnimationChannelTarget(node=node, path=path)
        clip.channels.append(gl.AnimationChannel(sampler=len(clip.samplers) - 1, target=target))

    def to_bytes(self) -> bytes:
        self.gltf.buffers = [gl.Buffer(byteLength=len(self.blob))]
        self.gltf.set_binary_blob(bytes(self.blob))
        return b"".join(self.gltf.save_to_bytes())
