"""A recording's file format, from its path's suffix: `.glb` binary glTF, else BVH; on the
model's skeleton, or retargeted onto a rig (retarget.py)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from tedi_client.bvh import write_bvh
from tedi_client.frames import Frame
from tedi_client.gltf import write_glb
from tedi_client.records import Skeleton
from tedi_client.retarget import Retarget


def write_recording(
    path: str | os.PathLike[str],
    skeleton: Skeleton,
    frames: Sequence[Frame],
    retarget: Retarget | None = None,
) -> None:
    """Write `frames` to `path`: a .glb (any case) binary glTF (gltf.py), any other name a
    BVH file (bvh.py); with `retarget`, on its target rig instead of `skeleton`."""
    if retarget is not None:
        skeleton, frames = retargeted(retarget, skeleton, frames)
    if Path(path).suffix.lower() == ".glb":
        write_glb(path, skeleton, frames)
    else:
        write_bvh(path, skeleton, frames)


def retargeted(
    retarget: Retarget, skeleton: Skeleton, frames: Sequence[Frame]
) -> tuple[Skeleton, list[Frame]]:
    """The target rig as a Skeleton (the source's fps; the rig's units where it states them,
    else the source's) and the frames posed on it (positions dropped: forward kinematics of
    the rig gives them)."""
    target = retarget.target
    rig = Skeleton(
        names=target.names,
        parents=target.parents,
        offsets=np.asarray(target.offsets, dtype=np.float64),
        root=target.root,
        fps=skeleton.fps,
        frames_per_step=skeleton.frames_per_step,
        contacts=skeleton.contacts,
        units=target.units or skeleton.units,
    )
    if not frames:
        return rig, []
    root = np.stack([f.root for f in frames]).astype(np.float64)
    rotations = np.stack([f.rotations for f in frames]).astype(np.float64)
    root_t, local_t = retarget.apply(root, rotations)
    out = [
        replace(
            f,
            root=root_t[i].astype(np.float32),
            rotations=local_t[i].astype(np.float32),
            positions=None,
        )
        for i, f in enumerate(frames)
    ]
    return rig, out
