"""A recording's file format, from its path's suffix: `.glb` binary glTF, else BVH."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from tedi_client.bvh import write_bvh
from tedi_client.frames import Frame
from tedi_client.gltf import write_glb
from tedi_client.records import Skeleton


def write_recording(
    path: str | os.PathLike[str], skeleton: Skeleton, frames: Sequence[Frame]
) -> None:
    """Write `frames` to `path`: a .glb (any case) binary glTF (gltf.py), any other name a
    BVH file (bvh.py)."""
    if Path(path).suffix.lower() == ".glb":
        write_glb(path, skeleton, frames)
    else:
        write_bvh(path, skeleton, frames)
