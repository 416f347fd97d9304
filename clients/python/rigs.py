"""A user's rig read from its file (BVH, glTF 2.0 .glb / .gltf, or JSON), for retargeting.

    load_rig("character.glb")   the first skin's joints, their bind pose from the node
                                transforms (translation, rotation, scale), any nodes above
                                the joints folded into the top joint
    load_rig("character.bvh")   the hierarchy: offsets, identity binds (BVH's zero pose is
                                its rest pose); the motion, if any, is ignored
    load_rig("character.json")  {"names", "parents", "offsets", and optional "rest" (w x y
                                z), "root", "units"}: what rig_to_json writes and the
                                server's PUT /sessions/{id}/rig takes

Offsets are kept in the file's units (a glTF file's metres, a BVH file's own), so the retarget
scales the root path by the ratio of leg lengths, units included. The root (the joint whose
world position a frame carries) is the shallowest joint named like a pelvis ("hips",
"pelvis"), else the top joint; retarget_for moves it to the joint the source's root maps to.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from tedi_client.retarget import TargetRig, matrix_to_quat, quat_normalize, topological_order

_PELVIS = ("hips", "pelvis")


def load_rig(path: str | os.PathLike[str]) -> TargetRig:
    """The rig in `path`, by its suffix (.bvh, .glb, .gltf, .json); ValueError says what is
    wrong with the file."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        return bvh_rig(path.read_text(encoding="utf-8", errors="replace"), str(path))
    if suffix in (".glb", ".gltf"):
        return gltf_rig(path)
    if suffix == ".json":
        return rig_from_json(json.loads(path.read_text(encoding="utf-8")))
    raise ValueError(f"{path}: a rig is a .bvh, .glb, .gltf or .json file")


def rig_to_json(rig: TargetRig) -> dict[str, Any]:
    """The rig as JSON (what PUT /sessions/{id}/rig takes)."""
    return {
        "names": list(rig.names),
        "parents": list(rig.parents),
        "offsets": np.asarray(rig.offsets, dtype=float).tolist(),
        "rest": rig.rest_rotations().tolist(),
        "root": rig.root,
        "units": rig.units,
    }


def rig_from_json(data: Any, max_joints: int = 512) -> TargetRig:
    """A rig from its JSON form; ValueError names the first thing wrong."""
    if not isinstance(data, dict):
        raise ValueError("a rig is a JSON object with names, parents and offsets")
    try:
        names = tuple(str(n) for n in data["names"])
        parents = tuple(int(p) for p in data["parents"])
        offsets = np.asarray(data["offsets"], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"a rig needs names, parents and offsets: {err}") from None
    count = len(names)
    if not 0 < count <= max_joints:
        raise ValueError(f"a rig has 1 to {max_joints} joints, this one {count}")
    if len(set(names)) != count:
        raise ValueError("the rig's joint names are not unique")
    if len(parents) != count or offsets.shape != (count, 3):
        raise ValueError(f"parents and offsets must list all {count} joints (offsets as x, y, z)")
    if any(not -1 <= p < count or p == j for j, p in enumerate(parents)):
        raise ValueError("each parent is -1 or the index of another joint")
    if not np.all(np.isfinite(offsets)):
        raise ValueError("the offsets must be finite")
    rest = data.get("rest")
    if rest is not None:
        rest = np.asarray(rest, dtype=np.float64)
        if rest.shape != (count, 4) or not np.all(np.isfinite(rest)):
            raise ValueError(f"rest must be {count} finite quaternions (w, x, y, z)")
        if np.any(np.linalg.norm(rest, axis=-1) < 1e-6):
            raise ValueError("a rest quaternion has no length")
        rest = quat_normalize(rest)
    root = data.get("root")
    root = _pelvis(names, parents) if root is None else int(root)
    if not 0 <= root < count:
        raise ValueError(f"root must be a joint index below {count}")
    units = data.get("units")
    if units is not None and not isinstance(units, str):
        raise ValueError("units is a string such as cm or m")
    rig = TargetRig(names, parents, offsets, root, rest, units)
    _check_tree(rig)
    return rig


def bvh_rig(text: str, where: str = "the BVH text") -> TargetRig:
    """The hierarchy of a BVH file: joint names, parents and offsets; identity binds."""
    tokens = text.split()
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    stack: list[int] = []  # the open joints; -2 marks an End Site
    i = 0
    try:
        while i < len(tokens):
            word = tokens[i]
            if word == "MOTION":
                break
            if word in ("ROOT", "JOINT"):
                names.append(tokens[i + 1])
                parents.append(next((j for j in reversed(stack) if j >= 0), -1))
                offsets.append([0.0, 0.0, 0.0])
                i += 2
            elif word == "End":
                stack.append(-2)  # its "{" follows after "Site"
                i += 3
                continue
            elif word == "{":
                stack.append(len(names) - 1)
                i += 1
            elif word == "}":
                stack.pop()
                i += 1
            elif word == "OFFSET":
                values = [float(v) for v in tokens[i + 1 : i + 4]]
                if stack and stack[-1] >= 0:
                    offsets[stack[-1]] = values
                i += 4
            elif word == "CHANNELS":
                i += 2 + int(tokens[i + 1])
            else:
                i += 1
    except (IndexError, ValueError) as err:
        raise ValueError(f"{where}: not a readable BVH hierarchy ({err})") from None
    if not names:
        raise ValueError(f"{where}: no ROOT joint found")
    return rig_from_json({"names": names, "parents": parents, "offsets": offsets})


def gltf_rig(path: str | os.PathLike[str]) -> TargetRig:
    """The first skin of a glTF file: its joints, nested as the nodes are, in their bind pose.

    World transforms come from the nodes' translation, rotation and scale (or matrix); each
    joint's offset is its bind position in its parent joint's frame, scale included, and its
    rest the rotation relative to its parent joint. Nodes between or above joints fold in.
    """
    import pygltflib as gl

    try:
        doc = gl.GLTF2().load(str(path))
    except Exception as err:  # pygltflib raises whatever its parser met
        raise ValueError(f"{path}: not a readable glTF file ({err})") from None
    if doc is None or not doc.skins:
        raise ValueError(f"{path}: the file has no skin (no rigged character)")
    joints = list(doc.skins[0].joints)
    parent_node = {c: n for n, node in enumerate(doc.nodes) for c in node.children or []}
    world = [_node_world(doc.nodes, parent_node, j) for j in joints]
    rot = [_rotation_part(m) for m in world]
    names, parents, offsets, rest = [], [], [], []
    for k, j in enumerate(joints):
        names.append(doc.nodes[j].name or f"joint{k}")
        a = parent_node.get(j)
        while a is not None and a not in joints:
            a = parent_node.get(a)
        p = -1 if a is None else joints.index(a)
        parents.append(p)
        if p < 0:
            offsets.append(world[k][:3, 3])
            rest.append(rot[k])
        else:
            offsets.append(rot[p].T @ (world[k][:3, 3] - world[p][:3, 3]))
            rest.append(rot[p].T @ rot[k])
    return rig_from_json(
        {
            "names": names,
            "parents": parents,
            "offsets": np.array(offsets).tolist(),
            "rest": matrix_to_quat(np.array(rest)).tolist(),
            "units": "m",
        }
    )


def _node_world(nodes: list[Any], parent_node: dict[int, int], n: int) -> np.ndarray:
    """(4, 4) the node's world matrix, from the scene's top down."""
    m = np.eye(4)
    at: int | None = n
    while at is not None:
        m = _node_matrix(nodes[at]) @ m
        at = parent_node.get(at)
    return m


def _node_matrix(node: Any) -> np.ndarray:
    """(4, 4) a node's local matrix: its `matrix` (column-major), else T R S."""
    if node.matrix is not None:
        return np.asarray(node.matrix, dtype=np.float64).reshape(4, 4).T
    x, y, z, w = node.rotation or (0.0, 0.0, 0.0, 1.0)
    q = np.array([w, x, y, z]) / np.linalg.norm([w, x, y, z])
    w, x, y, z = q
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    m = np.eye(4)
    m[:3, :3] = r * np.asarray(node.scale or (1.0, 1.0, 1.0))
    m[:3, 3] = node.translation or (0.0, 0.0, 0.0)
    return m


def _rotation_part(m: np.ndarray) -> np.ndarray:
    """(3, 3) the rotation of a (4, 4) transform with positive scale: its polar factor."""
    u, _, vt = np.linalg.svd(m[:3, :3])
    r = u @ vt
    if np.linalg.det(r) < 0:
        raise ValueError("a joint's transform mirrors (negative scale): not supported")
    return r


def _pelvis(names: tuple[str, ...], parents: tuple[int, ...]) -> int:
    def depth(j: int) -> int:
        d = 0
        while parents[j] >= 0 and d <= len(parents):
            j, d = parents[j], d + 1
        return d

    found = [j for j, n in enumerate(names) if any(k in n.lower() for k in _PELVIS)]
    if found:
        return min(found, key=depth)
    return next(j for j, p in enumerate(parents) if p < 0) if -1 in parents else 0


def _check_tree(rig: TargetRig) -> None:
    """ValueError if the parents hold a cycle."""
    topological_order(rig.parents)
