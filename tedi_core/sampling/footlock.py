"""Foot lock at output: a planted foot stays where it landed (contact labels + two-bone IK).

Method (the standard game-animation fix, applied causally one frame at a time). Each foot has
two contact points, the heel (the ankle joint) and the toe, each driven by its generated contact
label through hysteresis: a point plants when its label rises above `on` and lets go when it
falls below `off`. A planted point remembers its world position in the output pose. Every frame
the ankle's goal is then the planted heel (or, heel up, wherever puts the planted toe back), the
upper and lower leg are re-posed by an analytic two-bone IK to reach it, with the knee kept in
the hip-knee-ankle plane of the unlocked pose, and the foot keeps its world orientation (with
both points planted it pivots about the ankle so the toe stays too). A lock that lets go eases
back to the raw pose over `ease_frames` frames (smoothstep weights, no snap); it also lets go
early when the raw foot drifts too far from it, when its goal leaves the leg's reach, and before
frames held for a guide, which come out exactly as generated.

Glossary (the leg symbols H, K, A, l1, l2, D_h, D_k are ik.py's)
    w, s      a point's lock weight in [0, 1] (1 planted, 0 once let go), s = w^2 (3 - 2 w)
Points are numbered as the contact labels: 0 left heel, 1 left toe, 2 right heel, 3 right toe.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, get_args

import numpy as np
import torch
from torch import Tensor

from tedi_core.data.motion import Motion
from tedi_core.data.skeleton import Skeleton, SkeletonError, forward_kinematics
from tedi_core.sampling.ik import LegChain, leg_chains, rotation_between, two_bone_ik

Phase = Literal["free", "planted", "easing"]
_PHASES: tuple[str, ...] = get_args(Phase)


@dataclass(frozen=True)
class FootLockConfig:
    on: float = 0.6  # a contact label above this plants its point (hysteresis, upper bound)
    off: float = 0.4  # a label below this lets it go (lower bound)
    ease_frames: int = 10  # frames a let-go lock takes to fade back to the raw pose
    max_drift: float = 0.3  # let go when the raw point is this far from its lock, in sizes
    overreach: float = 0.02  # let go when the goal is this far beyond the straight leg, sizes
    soft: float = 0.97  # extension (fraction of l1 + l2) where soft IK starts (no knee pops)
    toes: bool = True  # also plant toes: heel up, the leg keeps the toe; both down, it pivots

    def __post_init__(self) -> None:
        if not 0 < self.off <= self.on < 1 or self.ease_frames < 1 or not 0 < self.soft <= 1:
            raise ValueError(f"invalid foot lock config {self}")


def _smooth(w: float) -> float:
    return w * w * (3 - 2 * w)


class FootLock:
    """The lock of one stream: feed frames in order with `run` (or `step`); state is plain data."""

    def __init__(
        self,
        skeleton: Skeleton,
        config: FootLockConfig | None = None,
        state: dict[str, Any] | None = None,
    ) -> None:
        self.skeleton = skeleton
        self.config = config or FootLockConfig()
        self.legs = leg_chains(skeleton)
        self._size = skeleton.size()
        self.phase: list[Phase] = ["free"] * 4
        self.weight = [0.0] * 4
        self.target: list[np.ndarray | None] = [None] * 4  # (3,) float64 world positions
        if state is not None:
            self.load_state(state)

    # -- state ------------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """Plain data (JSON-safe, exact through a JSON round trip): phases, weights, targets."""
        return {
            "phase": list(self.phase),
            "weight": list(self.weight),
            "target": [None if t is None else t.tolist() for t in self.target],
        }

    def load_state(self, state: dict[str, Any]) -> None:
        """Continue from `state()`; ValueError if it is malformed."""
        try:
            phase, weight, target = state["phase"], state["weight"], state["target"]
        except (KeyError, TypeError) as err:
            raise ValueError(f"a foot lock state has phase, weight and target ({err})") from err
        if not (len(phase) == len(weight) == len(target) == 4):
            raise ValueError("a foot lock state has 4 points")
        for p, w, t in zip(phase, weight, target, strict=True):
            if p not in _PHASES or not 0.0 <= float(w) <= 1.0:
                raise ValueError(f"bad foot lock point {p!r} at weight {w!r}")
            if t is not None and (len(t) != 3 or not all(math.isfinite(float(x)) for x in t)):
                raise ValueError("a foot lock target is 3 finite numbers")
        self.phase = list(phase)
        self.weight = [float(w) for w in weight]
        self.target = [None if t is None else np.array(t, dtype=np.float64) for t in target]

    # -- frames -----------------------------------------------------------------------------
    def step(self, rotations: Tensor, root: Tensor, contacts: Tensor, hold: bool = False) -> Tensor:
        """Corrected local rotations (J, 3, 3) of one frame: rotations (J, 3, 3), root (3,),
        contacts (4,). `hold`: the frame is (or is about to be) a guide's: lock nothing."""
        return self.run(rotations[None], root[None], contacts[None], [hold])[0]

    def run(
        self, rotations: Tensor, root: Tensor, contacts: Tensor, hold: Sequence[bool] | None = None
    ) -> Tensor:
        """Corrected local rotations (N, J, 3, 3) of N consecutive frames (run_locks, B = 1)."""
        holds = None if hold is None else [hold]
        return run_locks([self], rotations[None], root[None], contacts[None], holds)[0]

    def _advance(self, f: int, pos: np.ndarray, labels: np.ndarray, hold: Sequence[bool]) -> None:
        """Step leg f's two points through N frames, writing pos[:, f, 9:] in place.

        pos (N, 2, 17): per leg the raw hip, ankle and toe positions, then the ankle goal (3),
        the toe goal (3), the pivot weight (how far the foot turns to keep the toe) and the
        active weight (0: the frame is left as it is).
        """
        cfg = self.config
        heel, toe = 2 * f, 2 * f + 1
        leg = self.legs[f]
        reach = float(np.linalg.norm(self.skeleton.offsets[[leg.knee, leg.ankle]], axis=1).sum())
        for i in range(labels.shape[0]):
            hip, ankle, toe_pos = pos[i, f, 0:3], pos[i, f, 3:6], pos[i, f, 6:9]
            self._update(heel, labels[i, heel], ankle, hold[i])
            if cfg.toes:
                self._update(toe, labels[i, toe], toe_pos, hold[i])
            goal = self._goal(heel, toe, ankle, toe_pos)
            if np.linalg.norm(goal[0:3] - hip) > reach + cfg.overreach * self._size:
                for p in (heel, toe):
                    if self.phase[p] == "planted":
                        self._let_go(p)
                goal = self._goal(heel, toe, ankle, toe_pos)
            if self.phase[heel] == "planted" and self.target[heel] is None:
                self.target[heel] = goal[0:3].copy()
            if self.phase[toe] == "planted" and self.target[toe] is None:
                self.target[toe] = goal[0:3] + (toe_pos - ankle)
            pos[i, f, 9:] = goal

    def _update(self, p: int, label: float, raw: np.ndarray, hold: bool) -> None:
        """Hysteresis on point p's label, drift and hold; easing points fade one frame."""
        cfg = self.config
        target = self.target[p]
        if self.phase[p] == "free":
            if label > cfg.on and not hold:
                self.phase[p], self.weight[p], self.target[p] = "planted", 1.0, None
        elif self.phase[p] == "easing":
            self._fade(p)
        else:
            drift = 0.0 if target is None else float(np.linalg.norm(raw - target))
            if label < cfg.off or hold or drift > cfg.max_drift * self._size:
                self._let_go(p)

    def _let_go(self, p: int) -> None:
        self.phase[p] = "easing"
        self._fade(p)

    def _fade(self, p: int) -> None:
        self.weight[p] -= 1.0 / self.config.ease_frames
        if self.weight[p] < 1e-9:  # not 0.0: six sixths subtracted from 1 leave a rounding
            self.weight[p] = 0.0
            self.phase[p], self.target[p] = "free", None

    def _goal(self, heel: int, toe: int, ankle: np.ndarray, toe_pos: np.ndarray) -> np.ndarray:
        """(8,) one frame's ankle goal (3), toe goal (3), pivot and active weights."""
        th, tt = self.target[heel], self.target[toe]
        sh = 0.0 if th is None else _smooth(self.weight[heel])
        st = 0.0 if tt is None else _smooth(self.weight[toe])
        goal = ankle.copy()
        if th is not None:
            goal += sh * (th - ankle)
        if tt is not None:
            goal += (1 - sh) * st * (tt - toe_pos)  # heel up: carry the foot to the toe's lock
        toe_goal = toe_pos if tt is None else tt
        return np.concatenate([goal, toe_goal, [sh * st, max(sh, st)]])


def run_locks(
    locks: Sequence[FootLock | None],
    rotations: Tensor,
    root: Tensor,
    contacts: Tensor,
    holds: Sequence[Sequence[bool]] | None = None,
) -> Tensor:
    """Corrected local rotations (B, N, J, 3, 3) of B streams' next N frames, each stream through
    its own lock (None: as it is; the locks share one skeleton and config).

    rotations (B, N, J, 3, 3) local, root (B, N, 3) world, contacts (B, N, 4) labels, holds
    (B, N) as in FootLock.step. Kinematics and IK run in one batch; only the locks' states step
    frame by frame. Only the legs' upper leg, lower leg and foot change, on frames where a lock
    is active; everything else is returned bit for bit.
    """
    present = [x for x in locks if x is not None]
    if not present:
        return rotations
    skel, legs = present[0].skeleton, present[0].legs
    glob, pos = forward_kinematics(skel, rotations.double(), root.double())  # (B, N, J, ...)
    b, n = rotations.shape[:2]
    work = np.zeros((b, n, 2, 17))  # per leg: hip, ankle, toe (3 each), then _advance's goals
    for c, joints in enumerate(
        ([x.hip for x in legs], [x.ankle for x in legs], [x.toe for x in legs])
    ):
        work[..., 3 * c : 3 * c + 3] = pos[:, :, joints].cpu().numpy()
    labels = contacts.double().cpu().numpy()
    for i, lock in enumerate(locks):
        if lock is not None:
            for f in range(2):
                lock._advance(f, work[i], labels[i], [False] * n if holds is None else holds[i])
    goals = torch.from_numpy(work[..., 9:]).to(pos)  # (B, N, 2, 8)
    active = goals[..., 7] > 0  # (B, N, 2)
    if not bool(active.any()):
        return rotations
    out = rotations.clone()
    for j, (f, local) in _pose_legs(skel, legs, glob, pos, goals, present[0].config.soft).items():
        keep = active[..., f, None, None]
        out[:, :, j] = torch.where(keep, local.to(out.dtype), rotations[:, :, j])
    return out


def _pose_legs(
    skel: Skeleton,
    legs: tuple[LegChain, LegChain],
    glob: Tensor,
    pos: Tensor,
    goals: Tensor,
    soft: float,
) -> dict[int, tuple[int, Tensor]]:
    """joint -> (leg, new local rotation (B, N, 3, 3)) of each leg's hip, knee and ankle joint.

    glob (B, N, J, 3, 3) and pos (B, N, J, 3) the raw pose's global rotations and positions,
    goals (B, N, 2, 8) as written by FootLock._advance.
    """
    hip, knee = [x.hip for x in legs], [x.knee for x in legs]
    ankle, toe = [x.ankle for x in legs], [x.toe for x in legs]
    parent = [skel.parents[j] for j in hip]
    h, k, a, t = pos[..., hip, :], pos[..., knee, :], pos[..., ankle, :], pos[..., toe, :]
    goal, toe_goal, pivot = goals[..., 0:3], goals[..., 3:6], goals[..., 6]
    d_h, d_k = two_bone_ik(h, k, a, goal, t - a, soft)  # (B, N, 2, 3, 3)
    hip_rot, knee_rot = d_h @ glob[..., hip, :, :], d_k @ glob[..., knee, :, :]
    foot_rot = rotation_between(t - a, toe_goal - goal, pivot) @ glob[..., ankle, :, :]
    local = (
        glob[..., parent, :, :].transpose(-1, -2) @ hip_rot,
        hip_rot.transpose(-1, -2) @ knee_rot,
        knee_rot.transpose(-1, -2) @ foot_rot,
    )
    return {
        joints[f]: (f, rot[..., f, :, :])
        for joints, rot in zip((hip, knee, ankle), local, strict=True)
        for f in range(2)
    }


def held_frames(first: int, n: int, spans: Sequence[tuple[int, int]], lead: int) -> list[bool]:
    """(n,) whether frames first..first+n-1 are held: inside a guide's [start, stop) frames or
    within `lead` frames before it (time for a lock to ease out before the guide begins)."""
    return [any(s - lead <= first + i < e for s, e in spans) for i in range(n)]


def foot_lock_for(
    skeleton: Skeleton, config: FootLockConfig | None, state: dict[str, Any] | None = None
) -> FootLock | None:
    """A lock for this skeleton, or None where `config` is None or it has no leg chains."""
    if config is None:
        return None
    try:
        return FootLock(skeleton, config, state)
    except SkeletonError:
        return None


def lock_motion(
    motion: Motion,
    contacts: Tensor,
    config: FootLockConfig | None = None,
    guides: Sequence[tuple[int, int]] = (),
) -> Motion:
    """The whole motion through a fresh lock; contacts (N, 4) labels, guides' [start, stop)."""
    lock = FootLock(motion.skeleton, config)
    hold = held_frames(0, motion.num_frames, guides, lock.config.ease_frames)
    rotations = lock.run(motion.rotations, motion.root_positions, contacts, hold)
    return Motion(motion.skeleton, rotations, motion.root_positions, motion.fps)
