"""Independent reference implementations the tests compare against (scipy, plain numpy)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from tedi_core.data.bvh import Bvh


def bvh_positions_oracle(bvh: Bvh) -> np.ndarray:
    """(N, J, 3) world joint positions straight from the channels, with scipy's rotations."""
    n = bvh.num_frames
    glob_rot: list[Rotation] = []
    glob_pos: list[np.ndarray] = []
    for j, joint in enumerate(bvh.joints):
        values = bvh.joint_channels(j)
        trans = np.broadcast_to(np.asarray(joint.offset, dtype=np.float64), (n, 3)).copy()
        rot_cols = [i for i, c in enumerate(joint.channels) if c.endswith("rotation")]
        for i, c in enumerate(joint.channels):
            if c.endswith("position"):
                trans[:, "XYZ".index(c[0])] = values[:, i]
        if rot_cols:
            order = "".join(joint.channels[i][0] for i in rot_cols)
            local = Rotation.from_euler(order.upper(), values[:, rot_cols], degrees=True)
        else:
            local = Rotation.identity(n)
        if joint.parent < 0:
            glob_rot.append(local)
            glob_pos.append(trans)
        else:
            p = joint.parent
            glob_pos.append(glob_pos[p] + glob_rot[p].apply(trans))
            glob_rot.append(glob_rot[p] * local)
    return np.stack(glob_pos, axis=1)
