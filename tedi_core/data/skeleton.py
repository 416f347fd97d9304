"""The skeleton: joint names, parents, offsets and what can be found from them.

A skeleton is just `names`, `parents` and `offsets` (orangeduck style), plus the index of the
joint that carries the root motion. Joints are in topological order: a parent always comes before
its children, so forward kinematics is one pass over the joints.

Glossary
    J        number of joints
    offsets  (J, 3) translation of each joint in its parent's frame (rest bone vector)
    root     index of the joint whose world position is the root trajectory; the joints above it
             (if any) are static and their translation is their offset
    sigma    the left/right mirror map: sigma[j] is the joint that j becomes when mirrored
    M        the world reflection x -> -x used for mirroring (Y is up, the mirror plane is YZ)
    L_j      the reflection relating joint j's frame to joint sigma[j]'s mirrored frame
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from tedi_core.data.bvh import Bvh

WORLD_MIRROR = np.diag([-1.0, 1.0, 1.0])

# Side markers tried in order; each pattern captures the side and must match the whole name.
_SIDE_PATTERNS = (
    re.compile(r"^(?P<pre>.*?)(?P<side>[_.\-\s]?[LR])$"),  # Foot_L, Foot.R, FootL
    re.compile(r"^(?P<side>[LR][_.\-\s])(?P<post>.*)$"),  # L_Foot
    re.compile(r"^(?P<side>[LR])(?P<post>[A-Z].*)$"),  # LHipJoint
    re.compile(r"^(?P<pre>.*?)(?P<side>Left|Right|left|right|LEFT|RIGHT)(?P<post>.*)$"),
)
_SWAP = {"L": "R", "R": "L", "Left": "Right", "Right": "Left", "left": "right", "right": "left"}
_SWAP.update({"LEFT": "RIGHT", "RIGHT": "LEFT"})

# Name fragments for the contact joints, most specific first (matched case-insensitively).
_HEEL_WORDS = ("heel", "ankle", "foot")
_TOE_WORDS = ("toebase", "toe", "ball")
CONTACT_NAMES = ("left_heel", "left_toe", "right_heel", "right_toe")


class SkeletonError(ValueError):
    """A skeleton lacks something the caller needs (feet, a matching hierarchy, ...)."""


@dataclass(frozen=True, eq=False)
class Skeleton:
    names: tuple[str, ...]
    parents: tuple[int, ...]  # -1 for the top of the hierarchy
    offsets: np.ndarray  # (J, 3) float64
    end_sites: tuple[tuple[float, float, float] | None, ...]
    root: int  # joint carrying the root motion

    def __post_init__(self) -> None:
        j = len(self.names)
        if len(self.parents) != j or self.offsets.shape != (j, 3) or len(self.end_sites) != j:
            raise SkeletonError(
                "names, parents, offsets and end_sites must have one entry per joint"
            )
        for i, p in enumerate(self.parents):
            if not -1 <= p < i:
                raise SkeletonError(f"joint {self.names[i]!r}: parent {p} is not an earlier joint")
        if not 0 <= self.root < j:
            raise SkeletonError(f"root index {self.root} out of range for {j} joints")

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise SkeletonError(f"no joint named {name!r}") from None

    @classmethod
    def from_bvh(cls, bvh: Bvh, root: int | None = None) -> Skeleton:
        """The skeleton of a BVH file; `root` defaults to the joint whose position moves most."""
        offsets = bvh.offsets.astype(np.float64).copy()
        root = find_root_joint(bvh) if root is None else root
        for j in range(len(bvh.joints)):
            cols = bvh.position_columns(j)
            if cols is not None and j != root:
                # Position channels replace OFFSET in BVH; static ones are the joint's true offset.
                offsets[j] = np.median(bvh.motion[:, cols], axis=0)
        end_sites = tuple(joint.end_site for joint in bvh.joints)
        return cls(tuple(bvh.names), tuple(int(p) for p in bvh.parents), offsets, end_sites, root)

    def size(self) -> float:
        """A length scale of the body: the longest chain of bone lengths from the root to a leaf."""
        lengths = np.linalg.norm(self.offsets, axis=1)
        depth = np.zeros(self.num_joints)
        for j in range(self.num_joints):
            p = self.parents[j]
            if p >= 0 and j != self.root and self._below_root(j):
                depth[j] = depth[p] + lengths[j]
        return float(depth.max()) or 1.0

    def root_chain(self) -> list[int]:
        """The joints from the top joint down to the root, top first: composing their local
        rotations gives the root's world rotation."""
        chain = [self.root]
        while self.parents[chain[-1]] >= 0:
            chain.append(self.parents[chain[-1]])
        return chain[::-1]

    def body_joints(self) -> list[int]:
        """The root and every joint below it: the body, without static carrier joints above it."""
        return [j for j in range(self.num_joints) if self._below_root(j)]

    def _below_root(self, j: int) -> bool:
        while j >= 0:
            if j == self.root:
                return True
            j = self.parents[j]
        return False

    def is_compatible(self, other: Skeleton, atol: float) -> bool:
        """Same hierarchy and the same bones below the root within `atol`.

        The root's own offset and the carrier joints above it are free: their translation is
        folded into the root's world path.
        """
        if self.names != other.names or self.parents != other.parents or self.root != other.root:
            return False
        bones = [j for j in self.body_joints() if j != self.root]
        return bool(np.allclose(self.offsets[bones], other.offsets[bones], atol=atol))

    def mirror_map(self) -> list[int]:
        """sigma: the joint each joint becomes when mirrored, from `_L`/`_R`, `Left`/`Right`."""
        sigma = list(range(self.num_joints))
        for j, name in enumerate(self.names):
            twin = _mirrored_name(name)
            if twin is not None and twin in self.names:
                sigma[j] = self.names.index(twin)
        return sigma

    def foot_joints(self) -> tuple[int, int, int, int]:
        """(left heel, left toe, right heel, right toe) found from the joint names."""
        found: list[int] = []
        for side in ("left", "right"):
            candidates = [j for j, n in enumerate(self.names) if side_of(n) == side]
            heel = _first_match(self.names, candidates, _HEEL_WORDS)
            toe = _first_match(self.names, candidates, _TOE_WORDS)
            if heel is None or toe is None or heel == toe:
                raise SkeletonError(
                    f"no {side} heel/ankle and toe joints found among {list(self.names)}: "
                    "contact labels need joints named like Foot_L/Toes_L or LeftFoot/LeftToeBase"
                )
            found += [heel, toe]
        return found[0], found[1], found[2], found[3]

    def mirror_reflections(self, rotations: Tensor | None = None) -> np.ndarray:
        """(J, 3, 3) diagonal reflections L_j so that mirroring maps G_j to M G_sigma(j) L_j.

        A joint's L is the axis reflection that maps its mirror twin's child offsets onto its
        own. Where offsets leave a choice (a single bone along one axis), the reflection that
        makes the mirrored rotations closest on average to the real ones is taken when sample
        `rotations` (N, J, 3, 3) are given, else the parent's. Twins share one L, so mirroring
        twice is the identity.
        """
        sigma = self.mirror_map()
        candidates = [np.diag(d) for d in ((-1, 1, 1), (1, -1, 1), (1, 1, -1), (-1, -1, -1))]
        children: list[list[int]] = [[] for _ in range(self.num_joints)]
        for j, p in enumerate(self.parents):
            if p >= 0:
                children[p].append(j)
        mean_rot = None if rotations is None else rotations.double().mean(dim=0).numpy()
        chosen: list[np.ndarray | None] = [None] * self.num_joints
        scale = self.size()
        for j in range(self.num_joints):
            if chosen[j] is not None:
                continue
            p = self.parents[j]
            parent_l = WORLD_MIRROR if p < 0 else chosen[p]
            assert parent_l is not None
            costs = []
            for cand in candidates:
                cost = self._offset_cost(j, sigma, children, cand) / scale
                if mean_rot is not None:
                    mirrored = parent_l @ mean_rot[sigma[j]] @ cand
                    cost += 1e-3 * float(np.abs(mirrored - mean_rot[j]).sum())
                cost += 1e-6 * float(np.abs(cand - parent_l).sum())
                costs.append(cost)
            best = candidates[int(np.argmin(costs))]
            chosen[j] = best
            chosen[sigma[j]] = best
        return np.stack([c for c in chosen if c is not None])

    def _offset_cost(
        self, j: int, sigma: list[int], children: list[list[int]], reflection: np.ndarray
    ) -> float:
        cost = 0.0
        for c in children[j] + children[sigma[j]]:
            twin = sigma[c]
            cost += float(np.abs(self.offsets[c] - reflection @ self.offsets[twin]).sum())
        return cost

    def to_dict(self) -> dict[str, Any]:
        """Plain data, for checkpoints."""
        return {
            "names": list(self.names),
            "parents": list(self.parents),
            "offsets": self.offsets.tolist(),
            "end_sites": [None if e is None else list(e) for e in self.end_sites],
            "root": self.root,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Skeleton:
        return cls(
            names=tuple(data["names"]),
            parents=tuple(int(p) for p in data["parents"]),
            offsets=np.asarray(data["offsets"], dtype=np.float64),
            end_sites=tuple(
                None if e is None else (float(e[0]), float(e[1]), float(e[2]))
                for e in data["end_sites"]
            ),
            root=int(data["root"]),
        )


def find_root_joint(bvh: Bvh) -> int:
    """The joint that carries the root motion: the deepest joint whose position channels move.

    Files often put a carrier joint above the hips (`joint_Root` at the origin, sometimes
    sliding along with the body); the hips below it move on every clip, so they win, and the
    carrier's own translation is folded into the hips' world path. With no moving position
    channel the top joint is the root.
    """
    depth = [0] * len(bvh.joints)
    best, best_key = 0, (-1, 0.0)
    for j, joint in enumerate(bvh.joints):
        if joint.parent >= 0:
            depth[j] = depth[joint.parent] + 1
        cols = bvh.position_columns(j)
        if cols is None or bvh.num_frames == 0:
            continue
        spread = float(np.ptp(bvh.motion[:, cols], axis=0).sum())
        scale = max(1.0, float(np.abs(bvh.motion[:, cols]).max()))
        if spread > 1e-3 * scale and (depth[j], spread) > best_key:
            best, best_key = j, (depth[j], spread)
    return best


def forward_kinematics(
    skeleton: Skeleton, rotations: Tensor, root_positions: Tensor
) -> tuple[Tensor, Tensor]:
    """Global rotations (..., J, 3, 3) and positions (..., J, 3) of every joint.

    rotations: (..., J, 3, 3) local rotations; root_positions: (..., 3) world position of the
    root joint. Joints above the root sit at their (static) offsets.
    """
    offsets = torch.as_tensor(skeleton.offsets, dtype=rotations.dtype, device=rotations.device)
    glob_rot: list[Tensor] = []
    glob_pos: list[Tensor] = []
    for j, p in enumerate(skeleton.parents):
        if p < 0:
            rot = rotations[..., j, :, :]
            pos = offsets[j].expand_as(root_positions)
        else:
            rot = glob_rot[p] @ rotations[..., j, :, :]
            pos = glob_pos[p] + (glob_rot[p] @ offsets[j].unsqueeze(-1)).squeeze(-1)
        if j == skeleton.root:
            pos = root_positions
        glob_rot.append(rot)
        glob_pos.append(pos)
    return torch.stack(glob_rot, dim=-3), torch.stack(glob_pos, dim=-2)


def _mirrored_name(name: str) -> str | None:
    for pattern in _SIDE_PATTERNS:
        m = pattern.match(name)
        if m is None:
            continue
        side = m.group("side")
        core = side.strip("_.- ")
        if core not in _SWAP:
            continue
        swapped = side.replace(core, _SWAP[core])
        groups = m.groupdict()
        return groups.get("pre", "") + swapped + groups.get("post", "")
    return None


def side_of(name: str) -> str | None:
    """The side ("left", "right" or None) from a joint name's marker: Foot_L, LeftFoot, L_Foot."""
    for pattern in _SIDE_PATTERNS:
        m = pattern.match(name)
        if m is not None:
            core = m.group("side").strip("_.- ").lower()
            if core in ("l", "left"):
                return "left"
            if core in ("r", "right"):
                return "right"
    return None


def _first_match(
    names: tuple[str, ...], candidates: list[int], words: tuple[str, ...]
) -> int | None:
    for word in words:
        for j in candidates:
            if word in names[j].lower():
                return j
    return None
