"""The training losses of TEDi (Sec. 3.2): x0 reconstruction, joint positions, planted feet;
and ours, joint velocity and speed.

All compare the network's x0 prediction with the clean window. The velocity term compares the
frame-to-frame change of the root-centred joint positions: an error that is independent from
frame to frame (jitter) costs twice its size there, a smooth offset nothing, so it asks the
network for estimates that move like the data rather than only sit near it. Positions are measured
in skeleton sizes (Skeleton.size(), about a leg), so the weights do not depend on the units of
the data.

The speed term compares only how fast things move, not where to: the root's ground speed and
every joint's root-centred speed, per frame, in sizes per second. An estimate unsure of the
direction of a step (which foot, how far the heading turns) minimises the other terms by
shrinking the step; this one charges the shrinking itself, so the estimate keeps the data's pace.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from tedi_core.data.features import FeatureLayout, joint_positions
from tedi_core.data.normalizer import Normalizer
from tedi_core.data.skeleton import Skeleton
from tedi_core.model.config import LossKind

CONTACT_SHARPNESS = 12.0  # s(x) = 1 / (1 + exp(-12 (x - 0.5))): the paper's gate on contacts


@dataclass(frozen=True)
class LossTerms:
    total: Tensor  # () weighted sum, what is optimised
    recon: Tensor  # () x0 reconstruction on normalised features
    fk: Tensor  # () root-centred joint positions, in skeleton sizes
    foot: Tensor  # () foot speed where the true contact label says planted, sizes per second
    vel: Tensor  # () frame-to-frame change of root-centred joint positions, sizes per frame
    speed: Tensor  # () root ground speed and root-centred joint speeds, sizes per second

    def detach(self) -> LossTerms:
        return LossTerms(*(t.detach() for t in self._terms()))

    def _terms(self) -> tuple[Tensor, ...]:
        return (self.total, self.recon, self.fk, self.foot, self.vel, self.speed)

    def as_floats(self) -> dict[str, float]:
        keys = ("total", "recon", "fk", "foot", "vel", "speed")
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

    def __call__(self, pred: Tensor, target: Tensor) -> LossTerms:
        """pred, target: (B, C, K) normalised x0."""
        recon = self._distance(pred, target).mean()
        pred_f = self.normalizer.denormalize(pred.transpose(1, 2))  # (B, K, C)
        true_f = self.normalizer.denormalize(target.transpose(1, 2))
        size = self.skeleton.size()
        p = joint_positions(pred_f, self.skeleton, root_centred=True) / size  # (B, K, J, 3)
        fk = torch.zeros((), device=pred.device)
        vel = torch.zeros((), device=pred.device)
        speed = torch.zeros((), device=pred.device)
        if self.w_fk or self.w_vel or self.w_speed:
            with torch.no_grad():
                q = joint_positions(true_f, self.skeleton, root_centred=True) / size
            fk = self._distance(p, q).mean()
            dp, dq = p[:, 1:] - p[:, :-1], q[:, 1:] - q[:, :-1]  # (B, K-1, J, 3) per frame
            vel = self._distance(dp, dq).mean()
            if self.w_speed:
                speed = self._speed(dp, pred_f, dq, true_f, size)
        foot = torch.zeros((), device=pred.device)
        if self.w_foot:
            foot = self._foot(p, pred_f, true_f, size)
        total = (
            self.w_recon * recon
            + self.w_fk * fk
            + self.w_foot * foot
            + self.w_vel * vel
            + self.w_speed * speed
        )
        return LossTerms(total, recon, fk, foot, vel, speed)

    def _distance(self, a: Tensor, b: Tensor) -> Tensor:
        return (a - b).abs() if self.kind == "l1" else (a - b).square()

    def _speed(self, dp: Tensor, pred_f: Tensor, dq: Tensor, true_f: Tensor, size: float) -> Tensor:
        """Mean |speed error| over the root's ground speed and the root-centred joint speeds
        (dp, dq: the joints' frame-to-frame steps, in sizes)."""
        xz = FeatureLayout(self.skeleton.num_joints).root_xz
        ground_p = _norm(pred_f[..., xz]) * (self.fps / size)  # (B, K), the root's displacement
        ground_q = _norm(true_f[..., xz]) * (self.fps / size)
        joints_p = _norm(dp) * self.fps  # (B, K-1, J)
        joints_q = _norm(dq) * self.fps
        ground = self._distance(ground_p, ground_q).mean()
        return (ground + self._distance(joints_p, joints_q).mean()) / 2

    def _foot(self, centred: Tensor, pred_f: Tensor, true_f: Tensor, size: float) -> Tensor:
        """Planted feet must not move in the world: add the root's ground path back."""
        feet = list(self.skeleton.foot_joints())
        layout = FeatureLayout(self.skeleton.num_joints)
        xz = torch.cumsum(pred_f[..., layout.root_xz], dim=1) / size  # (B, K, 2)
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
