"""Synthetic motion for tests that must run without the shared data."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from tedi_core.data.bvh import format_bvh, write_bvh
from tedi_core.data.dataset import ClipInfo, Corpus
from tedi_core.data.features import encode
from tedi_core.data.motion import Motion
from tedi_core.data.rotations import euler_to_matrix
from tedi_core.data.skeleton import Skeleton

NAMES = ("Hips", "Leg_L", "Foot_L", "Toe_L", "Leg_R", "Foot_R", "Toe_R")
OFFSETS = [[0, 0, 0], [10, -5, 0], [0, -40, 0], [0, -5, 8], [-10, -5, 0], [0, -40, 0], [0, -5, 8]]


def synthetic_skeleton() -> Skeleton:
    """Hips and two three-joint legs (7 joints, centimetres): the tiny models' skeleton."""
    offsets = np.array(OFFSETS, dtype=np.float64)
    return Skeleton(NAMES, (-1, 0, 1, 2, 0, 4, 5), offsets, (None,) * 7, 0)


def synthetic_clip(frames: int, fps: float, seed: int) -> Motion:
    """`frames` of smooth random joint angles on synthetic_skeleton(), the root walking."""
    skel = synthetic_skeleton()
    gen = torch.Generator().manual_seed(seed)
    t = torch.arange(frames, dtype=torch.float64) / fps
    angles = 0.3 * torch.sin(
        t[:, None, None] * 2 + torch.rand(1, 7, 3, generator=gen, dtype=torch.float64) * 6
    )
    root = torch.stack([t * 50, 90 + torch.sin(t * 4), t * 10], dim=-1)
    return Motion(skel, euler_to_matrix(angles, "ZXY"), root, fps)


def clip_bvh(frames: int = 10, seed: int = 0, fps: float = 30.0) -> str:
    """synthetic_clip() as BVH text: a clip of the tiny models' skeleton, to upload."""
    return format_bvh(synthetic_clip(frames, fps, seed).to_bvh())


def write_corpus(folder: Path, clips: int, fps: float, base_frames: int = 40) -> Path:
    """`clips` BVH files (half in a subfolder) with .json labels; clip i has base + 10 i frames."""
    (folder / "sub").mkdir(parents=True)
    for i in range(clips):
        path = folder / ("sub" if i % 2 else "") / f"clip_{i:02d}.bvh"
        write_bvh(path, synthetic_clip(frames=base_frames + 10 * i, fps=fps, seed=i).to_bvh())
        path.with_suffix(".json").write_text(json.dumps({"content": "walk", "style": f"s{i % 3}"}))
    return folder


def memory_corpus(clips: Sequence[tuple[Motion, dict[str, str]]], fps: float) -> Corpus:
    """The (motion, labels) clips as a loaded corpus would hold them, with no files: features
    (contacts zero) at `fps`, labels, clip_<i>.bvh names, the first clip's skeleton."""
    features = tuple(encode(m, torch.zeros(m.num_frames, 4)).float() for m, _ in clips)
    infos = tuple(
        ClipInfo(f"clip_{i}.bvh", fps, m.num_frames, labels) for i, (m, labels) in enumerate(clips)
    )
    return Corpus("memory", fps, clips[0][0].skeleton, infos, features, ())


LEGGED_NAMES = ("Hips", "Spine", "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L")
LEGGED_NAMES += ("UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R")
LEGGED_OFFSETS = [[0, 0, 0], [0, 20, 0], [10, -5, 0], [0, -40, 0], [0, -40, 0], [0, -5, 10]]
LEGGED_OFFSETS += [[-10, -5, 0], [0, -40, 0], [0, -40, 0], [0, -5, 10]]


def legged_skeleton() -> Skeleton:
    """Hips with a spine and two hip-knee-ankle-toe legs (the foot lock's chains), centimetres."""
    parents = (-1, 0, 0, 2, 3, 4, 0, 6, 7, 8)
    offsets = np.array(LEGGED_OFFSETS, dtype=np.float64)
    return Skeleton(LEGGED_NAMES, parents, offsets, (None,) * len(LEGGED_NAMES), 0)
