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


# The bundled model's joints (Bandai Namco names) under a joint_Root carrier, in a T-pose at
# identity rotations: facing +z, the left side at +x, centimetres.
_JOINTS: list[tuple[str, str | None, tuple[float, float, float]]] = [
    ("joint_Root", None, (0, 0, 0)),
    ("Hips", "joint_Root", (0, 95, 0)),
    ("Spine", "Hips", (0, 10, 0)),
    ("Chest", "Spine", (0, 15, 0)),
    ("Neck", "Chest", (0, 20, 0)),
    ("Head", "Neck", (0, 10, 0)),
]
for _s, _x in (("L", 1), ("R", -1)):
    _JOINTS += [
        (f"Shoulder_{_s}", "Chest", (3 * _x, 15, 0)),
        (f"UpperArm_{_s}", f"Shoulder_{_s}", (15 * _x, 0, 0)),
        (f"LowerArm_{_s}", f"UpperArm_{_s}", (28 * _x, 0, 0)),
        (f"Hand_{_s}", f"LowerArm_{_s}", (25 * _x, 0, 0)),
        (f"UpperLeg_{_s}", "Hips", (9 * _x, -5, 0)),
        (f"LowerLeg_{_s}", f"UpperLeg_{_s}", (0, -42, 0)),
        (f"Foot_{_s}", f"LowerLeg_{_s}", (0, -42, 0)),
        (f"Toes_{_s}", f"Foot_{_s}", (0, -6, 12)),
    ]
_NAMES = tuple(n for n, _, _ in _JOINTS)
_PARENTS = tuple(-1 if p is None else _NAMES.index(p) for _, p, _ in _JOINTS)
_OFFSETS = np.array([o for _, _, o in _JOINTS], dtype=np.float64)
HUMANOID = Skeleton(_NAMES, _PARENTS, _OFFSETS, 1, 30.0, (1,), (), units="cm")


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
