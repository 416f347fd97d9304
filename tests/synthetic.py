"""Synthetic motion for tests that must run without the shared data."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import torch

from tedi_core.data.bvh import write_bvh
from tedi_core.data.labels import Vocabulary
from tedi_core.data.motion import Motion
from tedi_core.data.rotations import euler_to_matrix
from tedi_core.data.skeleton import Skeleton
from tedi_core.model.checkpoint import TediModel
from tedi_core.model.unet import Unet1D

NAMES = ("Hips", "Leg_L", "Foot_L", "Toe_L", "Leg_R", "Foot_R", "Toe_R")
OFFSETS = [[0, 0, 0], [10, -5, 0], [0, -40, 0], [0, -5, 8], [-10, -5, 0], [0, -40, 0], [0, -5, 8]]


def synthetic_clip(frames: int, fps: float, seed: int) -> Motion:
    skel = Skeleton(
        NAMES, (-1, 0, 1, 2, 0, 4, 5), np.array(OFFSETS, dtype=np.float64), (None,) * 7, 0
    )
    gen = torch.Generator().manual_seed(seed)
    t = torch.arange(frames, dtype=torch.float64) / fps
    angles = 0.3 * torch.sin(
        t[:, None, None] * 2 + torch.rand(1, 7, 3, generator=gen, dtype=torch.float64) * 6
    )
    root = torch.stack([t * 50, 90 + torch.sin(t * 4), t * 10], dim=-1)
    return Motion(skel, euler_to_matrix(angles, "ZXY"), root, fps)


def write_corpus(folder: Path, clips: int, fps: float, base_frames: int = 40) -> Path:
    """`clips` BVH files (half in a subfolder) with .json labels; clip i has base + 10 i frames."""
    (folder / "sub").mkdir(parents=True)
    for i in range(clips):
        path = folder / ("sub" if i % 2 else "") / f"clip_{i:02d}.bvh"
        write_bvh(path, synthetic_clip(frames=base_frames + 10 * i, fps=fps, seed=i).to_bvh())
        path.with_suffix(".json").write_text(json.dumps({"content": "walk", "style": f"s{i % 3}"}))
    return folder


LEGGED_NAMES = ("Hips", "Spine", "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L")
LEGGED_NAMES += ("UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R")
LEGGED_OFFSETS = [[0, 0, 0], [0, 20, 0], [10, -5, 0], [0, -40, 0], [0, -40, 0], [0, -5, 10]]
LEGGED_OFFSETS += [[-10, -5, 0], [0, -40, 0], [0, -40, 0], [0, -5, 10]]


def legged_skeleton() -> Skeleton:
    """Hips with a spine and two hip-knee-ankle-toe legs (the foot lock's chains), centimetres."""
    parents = (-1, 0, 0, 2, 3, 4, 0, 6, 7, 8)
    offsets = np.array(LEGGED_OFFSETS, dtype=np.float64)
    return Skeleton(LEGGED_NAMES, parents, offsets, (None,) * len(LEGGED_NAMES), 0)


def conditioned(base: TediModel, vocabulary: Vocabulary) -> TediModel:
    """`base` with a conditioned network of the same shape, labelled by `vocabulary`, its label
    tables random (as if trained: a label changes the frames; row 0, no label, stays zero)."""
    unet = dataclasses.replace(
        base.config.unet,
        num_actions=len(vocabulary.actions),
        num_styles=len(vocabulary.styles),
    )
    config = dataclasses.replace(base.config, unet=unet, vocabulary=vocabulary)
    torch.manual_seed(1)
    network = Unet1D(unet).eval()
    with torch.no_grad():
        for table in network.label_embeds:
            table.weight[1:].normal_(0, 2)
    return dataclasses.replace(base, config=config, network=network)
