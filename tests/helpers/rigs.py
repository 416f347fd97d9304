"""Client-side skeletons and frames for the recording tests (BVH, glTF, the viewer's loader)."""

from __future__ import annotations

import numpy as np

from tedi_client.frames import Frame
from tedi_client.records import Skeleton

# a carrier above the root, as the bundled model has, and 1.7 m of legs, spine and head
# standing on the ground (centimetres)
TALL = Skeleton(
    names=("joint_Root", "Hips", "Spine", "Head", "Leg", "Foot"),
    parents=(-1, 0, 1, 2, 1, 4),
    offsets=np.array([[3, 0, -7], [0, 90, 0], [0, 40, 0], [0, 40, 0], [10, -45, 0], [0, -45, 0]]),
    root=1,
    fps=30.0,
    frames_per_step=(1,),
    contacts=(),
)


def random_frames(skeleton: Skeleton, n: int, seed: int) -> list[Frame]:
    """`n` frames of random unit rotations and roots scattered around a standing height."""
    rng = np.random.default_rng(seed)
    quats = rng.normal(size=(n, skeleton.num_joints, 4))
    quats /= np.linalg.norm(quats, axis=-1, keepdims=True)
    roots = rng.normal(size=(n, 3)) * 50 + [0, 90, 0]
    contacts = np.zeros(len(skeleton.contacts), np.float32)
    return [
        Frame(
            i,
            i / skeleton.fps,
            roots[i].astype(np.float32),
            quats[i].astype(np.float32),
            contacts,
            None,
            0.0,
        )
        for i in range(n)
    ]
