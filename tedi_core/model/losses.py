"""The training losses of TEDi (Sec. 3.2): x0 reconstruction, joint positions, planted feet;
and ours, joint velocity, speed and turn rate.

All compare the network's x0 prediction with the clean window. The velocity term compares the
frame-to-frame change of the root-centred joint positions: an error that is independent from
frame to frame (jitter) costs twice its size there, a smooth offset nothing, so it asks the
network for estimates that move like the data rather than only sit near it. Positions are measured
in skeleton sizes (Skeleton.size(), about a leg), so the weights do not depend on the units of
the data.

The speed term compares only how fast things move, not where to: the root's ground speed and
every joint's speed in the body's own frame (root-centred and turned with the body's heading),
in sizes per second. An estimate unsure of the direction of a step (which foot, how far the
heading turns) minimises the other terms by shrinking the step; this one charges the shrinking
itself, so the estimate keeps the data's pace. Speeds are read over spans, not frame to frame:
the root's over GROUND_SECONDS (its net displacement over the span), the joints' over
JOINT_SECONDS. Read per frame, a root that loops or zigzags covers the data's path length while
going nowhere, and jitter adds joint speed; over a span, only ground actually covered counts.
The root's term also compares how much of that ground is covered sideways, across the body's
heading at the middle of the span: the pace alone leaves the direction free, and a run that
crabs sideways at the right pace would pay nothing for it.
The joints are read in the body's frame so that turning the whole body is not joint motion:
read root-centred in world axes, a body that sways its heading to and fro would earn joint speed
without moving a limb.

The turn term compares how fast the body's heading turns, per frame, in radians per second: the
heading is the root's world x axis on the ground (as in rootframe.py). Nothing else asks the
estimate's heading to turn at the data's rate: the reconstruction reads each frame's rotation on
its own, so an estimate can sway from frame to frame at little cost, and a walk that sways its
heading wanders off its line. Each frame step is weighed by how clean its frames' inputs are
(1 - level / T, when the trainer gives the levels): an estimate from nearly pure noise cannot know
the turn, and charging its sway at full weight would pull every estimate towards no turn at all.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from tedi_core.data.features import FeatureLayout, joint_transforms
from tedi_core.data.normalizer import Normalizer
from tedi_core.data.skeleton import Skeleton
from tedi_core.model.config import LossKind
from tedi_core.model.rootframe import ground_heading

CONTACT_SHARPNESS = 12.0  # s(x) = 1 / (1 + exp(-12 (x - 0.5))): the paper's gate on contacts
GROUND_SECONDS = 0.5  # the speed term reads the root's net displacement over this span
JOINT_SECONDS = 0.1  # and each joint's displacement in the body's frame over this one


@dataclass(frozen=True)
class LossTerms:
    total: Tensor  # () weighted sum, what is optimised
    recon: Tensor  # () x0 reconstruction on normalised features
    fk: Tensor  # () root-centred joint positions, in skeleton sizes
    foot: Tensor  # () foot speed where the true contact label says planted, sizes per second
    vel: Tensor  # () frame-to-frame change of root-centred joint positions, sizes per frame
    speed: Tensor  # () root ground speed and joint speeds in the body's frame, sizes per second
    turn: Tensor  # () turn rate of the body's heading, radians per second

    def detach(self) -> LossTerms:
        return LossTerms(*(t.detach() for t in self._terms()))

    def _terms(self) -> tuple[Tensor, ...]:
        return (self.total, self.recon, self.fk, self.foot, self.vel, self.speed, self.turn)

    def as_floats(self) -> dict[str, float]:
        keys = ("total", "recon", "fk", "foot", "vel", "speed", "turn")
        return {k: float(getattr(self, k).detach()) for k in keys}


@dataclass(frozen=True, eq=False)
class TediLoss:
    skeleton: Skeleton
    normalizer: Normalizer
    fps: float
    kind: LossKind = "l1"
    w_recon: float = 0.8
    w_fk: float = 0.1
    w_foot: float = 0.1
    w_vel: float = 0.0
    w_speed: float = 0.0
    w_turn: float = 0.0

    def __call__(self, pred: Tensor, target: Tensor, clean: Tensor | None = None) -> LossTerms:
        """pred, target: (B, C, K) normalised x0; clean: (B, K) in [0, 1], how clean each
        frame's input was (1 - level / T), what the turn term weighs frame steps by (None: 1)."""
        recon = self._distance(pred, target).mean()
        pred_f = self.normalizer.denormalize(pred.transpose(1, 2))  # (B, K, C)
        true_f = self.normalizer.denormalize(target.transpose(1, 2))
        size = self.skeleton.size()
        p, ph = self._body(pred_f)  # (B, K, J, 3) root-centred in sizes, (B, K, 2) heading
        xz = FeatureLayout(self.skeleton.num_joints).root_xz
        path_p = torch.cumsum(pred_f[..., xz], dim=1) / size  # (B, K, 2) the root's ground path
        zero = torch.zeros((), device=pred.device)
        fk, vel, speed, turn = zero, zero, zero, zero
        if self.w_fk or self.w_vel or self.w_speed or self.w_turn:
            with torch.no_grad():
                q, qh = self._body(true_f)
            fk = self._distance(p, q).mean()
            vel = self._distance(p[:, 1:] - p[:, :-1], q[:, 1:] - q[:, :-1]).mean()
            if self.w_speed:
                speed = self._speed(path_p, p, ph, true_f, q, qh, size)
            if self.w_turn:
                turn = self._turn(ph, qh, clean)
        foot = zero
        if self.w_foot:
            foot = self._foot(p, path_p, true_f)
        total = (
            self.w_recon * recon
            + self.w_fk * fk
            + self.w_foot * foot
            + self.w_vel * vel
            + self.w_speed * speed
            + self.w_turn * turn
        )
        return LossTerms(total, recon, fk, foot, vel, speed, turn)

    def _turn(self, ph: Tensor, qh: Tensor, clean: Tensor | None) -> Tensor:
        """Mean |turn-rate error| in radians per second, frame steps weighed by `clean`."""
        error = self._distance(_turn_rate(ph), _turn_rate(qh)) * self.fps  # (B, K-1)
        if clean is None:
            return error.mean()
        weight = (clean[:, 1:] + clean[:, :-1]).to(error) / 2
        return (weight * error).mean()

    def _body(self, features: Tensor) -> tuple[Tensor, Tensor]:
        """(B, K, C) features -> root-centred joint positions (B, K, J, 3) in sizes (the
        root's height kept) and the unit heading (B, K, 2) of the root on the ground (x, z)."""
        world, positions = joint_transforms(features, self.skeleton, root_centred=True)
        return positions / self.skeleton.size(), ground_heading(
            world[..., self.skeleton.root, :, :]
        )

    def _distance(self, a: Tensor, b: Tensor) -> Tensor:
        return (a - b).abs() if self.kind == "l1" else (a - b).square()

    def _speed(
        self,
        path_p: Tensor,
        p: Tensor,
        ph: Tensor,
        true_f: Tensor,
        q: Tensor,
        qh: Tensor,
        size: float,
    ) -> Tensor:
        """Mean |speed error| over the root's ground speed and the joints' speeds in the body's
        frame, each over its span (path_p: the predicted ground path in sizes; p, q:
        root-centred positions in sizes; ph, qh: their headings)."""
        xz = FeatureLayout(self.skeleton.num_joints).root_xz
        k = path_p.shape[1]
        g = min(k - 1, max(1, round(GROUND_SECONDS * self.fps)))
        j = min(k - 1, max(1, round(JOINT_SECONDS * self.fps)))
        path_q = torch.cumsum(true_f[..., xz], dim=1) / size
        pace_p, side_p = _travel(path_p, ph, g)  # (B, K-g) each, sizes per span
        pace_q, side_q = _travel(path_q, qh, g)
        lp, lq = _in_heading(p, ph), _in_heading(q, qh)
        joints_p = _norm(lp[:, j:] - lp[:, :-j]) * (self.fps / j)  # (B, K-j, J)
        joints_q = _norm(lq[:, j:] - lq[:, :-j]) * (self.fps / j)
        ground = (self._distance(pace_p, pace_q) + self._distance(side_p, side_q)).mean()
        ground = ground * (self.fps / g)
        return (ground + self._distance(joints_p, joints_q).mean()) / 2

    def _foot(self, centred: Tensor, xz: Tensor, true_f: Tensor) -> Tensor:
        """Planted feet must not move in the world: add the root's ground path xz (B, K, 2),
        in sizes, back."""
        feet = list(self.skeleton.foot_joints())
        layout = FeatureLayout(self.skeleton.num_joints)
        ground = torch.stack([xz[..., 0], torch.zeros_like(xz[..., 0]), xz[..., 1]], dim=-1)
        pos = centred[..., feet, :] + ground.unsqueeze(-2)  # (B, K, 4, 3) world, in sizes
        step = pos[:, 1:] - pos[:, :-1]
        speed = (step.square().sum(-1) + 1e-12).sqrt() * self.fps  # (B, K-1, 4), safe at 0
        contact = true_f[:, 1:, layout.contacts]  # (B, K-1, 4), labels of the later frame
        gate = torch.sigmoid(CONTACT_SHARPNESS * (contact - 0.5))
        return (gate * speed).mean()


def _norm(v: Tensor) -> Tensor:
    """Euclidean norm over the last axis, with a gradient that stays finite at 0."""
    return (v.square().sum(-1) + 1e-12).sqrt()


def _travel(path: Tensor, heading: Tensor, span: int) -> tuple[Tensor, Tensor]:
    """The ground a path (B, K, 2) covers over each `span` frames, and its part across the
    heading (B, K, 2) at the span's middle frame: (B, K - span) each, in the path's units."""
    step = path[:, span:] - path[:, :-span]
    h = heading[:, span // 2 : span // 2 + step.shape[1]]
    side = step[..., 1] * h[..., 0] - step[..., 0] * h[..., 1]
    return _norm(step), side


def _in_heading(positions: Tensor, heading: Tensor) -> Tensor:
    """Root-centred positions (B, K, J, 3) turned into the frame of their heading (B, K, 2):
    x along the heading, z across it, y kept."""
    hx, hz = heading[..., None, 0], heading[..., None, 1]  # (B, K, 1)
    x, y, z = positions.unbind(-1)
    return torch.stack([x * hx + z * hz, y, z * hx - x * hz], dim=-1)


def _turn_rate(heading: Tensor) -> Tensor:
    """(B, K, 2) unit headings -> (B, K-1) signed turn from each frame to the next, radians."""
    a, b = heading[:, :-1], heading[:, 1:]
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    dot = (a * b).sum(-1)
    return torch.atan2(cross, dot + 1e-12)
