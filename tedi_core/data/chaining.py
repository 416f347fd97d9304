"""Training windows that run from the end of one clip into the start of another.

Short clips that start and end standing (as in the bundled model's data) never show the
network what comes after an action ends: no window reaches past a clip's last frame, so "stand
still" is only ever followed by more standing or by the clip's end, and a rolling buffer that
reaches a still pose stays there. A chained window is the tail of clip A followed by the head
of clip B, with B turned to continue A's heading (its root path continues A's by construction,
since the root channels are per-frame displacements) and its first `blend` frames eased from
A's last pose into B's own, so that standing at the end of one action leads into another.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

from tedi_core.data.augment import turn
from tedi_core.data.features import FeatureLayout, decode_motion
from tedi_core.data.motion import root_relative_speed
from tedi_core.data.rotations import sixd_to_matrix
from tedi_core.data.skeleton import Skeleton

SMOOTH_FRAMES = 15  # speed is averaged over this many frames before it is called still


def smoothed_speed(clip: Tensor, skeleton: Skeleton, fps: float) -> Tensor:
    """(N,) the body's mean root-relative joint speed per frame (root_relative_speed), sizes/s,
    averaged over SMOOTH_FRAMES (frame i takes the speed between frames i - 1 and i)."""
    if clip.shape[0] < 2:
        return torch.zeros(clip.shape[0])
    per_frame = root_relative_speed(decode_motion(clip.double(), skeleton, fps)).float()
    per_frame = torch.cat([per_frame[:1], per_frame])
    return torch.nn.functional.avg_pool1d(
        per_frame[None, None], SMOOTH_FRAMES, 1, SMOOTH_FRAMES // 2, count_include_pad=False
    )[0, 0]


def trim_still_ends(clip: Tensor, speed: Tensor, still: float, keep: int) -> Tensor:
    """(N', C) the clip without its still ends, except `keep` frames of each.

    `speed` (N,) is smoothed_speed(clip); a frame is still below `still` sizes/s. Clips that
    start and end standing teach a rolling buffer that standing lasts; with the ends trimmed,
    a chained window shows a short pause between two actions instead.
    """
    moving = (speed >= still).nonzero()
    if moving.numel() == 0:
        return clip  # a clip that never moves is kept whole
    first, last = int(moving[0]), int(moving[-1])
    return clip[max(0, first - keep) : min(clip.shape[0], last + 1 + keep)]


class ClipChainer:
    """Draws chained (K, C) windows from raw per-clip features (N_i, C)."""

    def __init__(
        self, clips: Sequence[Tensor], skeleton: Skeleton, window: int, blend: int = 8
    ) -> None:
        if window < 2:
            raise ValueError(f"a chained window needs at least 2 frames, got {window}")
        if not 0 <= blend < window:
            raise ValueError(f"blend must lie in [0, window), got {blend}")
        self.ids = [i for i, c in enumerate(clips) if c.shape[0] >= 1]  # into `clips`
        self.clips = [clips[i] for i in self.ids]
        if len(self.clips) < 2:
            raise ValueError("chaining needs at least two clips")
        self.window = window
        self.blend = blend
        self.layout = FeatureLayout(skeleton.num_joints)
        self.top_joints = [j for j, p in enumerate(skeleton.parents) if p < 0]
        self.root_chain = skeleton.root_chain()
        pose = torch.zeros(self.layout.channels, dtype=torch.bool)
        pose[self.layout.root_height] = True
        pose[self.layout.rotations] = True
        self.pose = pose  # channels eased across the seam (not root displacement or contacts)

    def heading(self, frame: Tensor) -> Tensor:
        """() yaw of the root joint's world rotation in one (C,) frame, radians about +Y.

        Measured on the world rotation's horizontal axis (its x column projected on the ground):
        turning the features by `a` (augment.turn) adds `a` to it.
        """
        world = torch.eye(3, dtype=frame.dtype)
        for j in self.root_chain:
            world = world @ sixd_to_matrix(frame[self.layout.joint(j)])
        axis = world[:, 0]
        return torch.atan2(axis[0], axis[2]) if bool(axis[[0, 2]].norm() > 1e-6) else axis[1] * 0

    def sample(self, generator: torch.Generator) -> Tensor:
        """(K, C) one chained window: A's last a frames, then B's first K - a, 1 <= a < K."""
        return self.draw(generator)[0]

    def draw(self, generator: torch.Generator) -> tuple[Tensor, int, int, int]:
        """(window, A, B, a): a chained window as sample() gives it, with the indices of its two
        clips in the `clips` given to the chainer and the number a of A's frames in it."""
        k = self.window
        while True:
            ia, ib = torch.randint(0, len(self.clips), (2,), generator=generator).tolist()
            a_clip, b_clip = self.clips[ia], self.clips[ib]
            lo, hi = max(1, k - int(b_clip.shape[0])), min(k - 1, int(a_clip.shape[0]))
            if ia != ib and lo <= hi:
                break
        a = int(torch.randint(lo, hi + 1, (), generator=generator))
        return self.join(a_clip[-a:], b_clip[: k - a]), self.ids[ia], self.ids[ib], a

    def join(self, tail: Tensor, head: Tensor) -> Tensor:
        """(Na + Nb, C): `tail` then `head` turned to its heading and eased from its last pose."""
        angle = self.heading(tail[-1]) - self.heading(head[0])
        head = turn(head, angle.to(torch.float64), self.top_joints)
        n = min(self.blend, int(head.shape[0]))
        if n:
            t = torch.arange(1, n + 1, dtype=head.dtype)
            ease = 0.5 * (1 + torch.cos(math.pi * t / (n + 1)))  # near 1 at the seam, to 0
            jump = torch.where(self.pose, tail[-1] - head[0], torch.zeros_like(head[0]))
            head = head.clone()
            head[:n] += ease[:, None] * jump
        return torch.cat([tail, head])
