"""Live locomotion commands: the root's wanted ground velocity and facing, answered at once.

A game steers with a stick: "go this way at this speed", changed every frame. A Command holds
what was asked, where the stream was at the command's first frame (the frame after the next
one out, RollingSampler.steer) and where its ramp goes. Every step writes it into the x0
prediction, as inpainting writes pins (free positions only: guides keep their own root):
    - the root's xz displacement at every buffer position from the command's first frame on,
      along the ramp from the stream's ground velocity to the commanded one;
    - the facing (the given one; else the direction of travel; else, stopping, where the body
      faced) from buffer position `margin` on: the top joints' rotations are turned about the
      vertical axis so that the hips face the ramped direction. Pitch, roll and every other
      joint stay the model's, and the first positions are left to the model to ease into it.
The network sees the commanded root at every noise level and moves the body to match.

Why the answer is quick: the buffer commits to its motion about K frames ahead, whatever its
labels say, and relabelling or re-noising it changes the frames that leave it next only a
little (docs/sampling.md, "Live commands", has the candidates measured). The root channels
written at every position from the next frame on make those frames travel as commanded.

The ramp. A speed change takes |dv| / ACCEL seconds (people accelerate with roughly
2-3 m/s^2), a change of the direction of travel or of the facing |dangle| / TURN_RATE, at
least MIN_RAMP and at most MAX_RAMP; speed and direction are eased separately (smoothstep: no
step in acceleration), and the speed dips on the way through a sharp turn (DIP: a reversal
stops, turns and sets off). A command given during a ramp starts from where that ramp is at
its own first frame, so a stick's stream of commands stays continuous.

Where the stream was. Without a command in force, the stream's velocity and facing are read
from the buffer's frames at positions lead .. lead + READ: nearly clean (levels that low carry
little noise), averaged to quiet what noise they have. While the stream warms up the buffer is
noise: the command is then in force at once.

A pace (`pace`, no velocity) is a ground speed alone: the direction stays the model's own (the
root displacement's direction in its x0, averaged over OWN_HEADING frames). Quick label switches
use it (RollingSampler.switch_labels); which gait a speed picks is model/gaits.py's.

Units: velocities in the skeleton's units per second in the world xz plane (the features'
units), headings in radians as atan2(x, z) about +Y (augment.turn adds to them).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from tedi_core.data.features import FeatureLayout
from tedi_core.data.normalizer import Normalizer
from tedi_core.data.skeleton import Skeleton, SkeletonError

__all__ = ["Command", "CommandError", "Steering", "ease", "wrap"]

ACCEL = 3.0  # skeleton sizes per s^2 (a size is about a leg: about 3 m/s^2)
TURN_RATE = math.radians(180.0)  # radians per second of a turn of the body or of its path
MIN_RAMP = 0.2  # seconds: the shortest ramp (motion matching blends over about as long)
MAX_RAMP = 0.8  # seconds: the longest
MOVING = 0.1  # sizes per second: slower than this, the body has no direction of travel
MAX_SPEED = 10.0  # sizes per second (about 10 m/s, a sprint): the fastest command accepted
DIP = 1.0  # a turn of a radians slows to 1 - DIP (a / pi)^2 of its speed half-way through
READ = 5  # buffer positions read for the stream's velocity and facing
OWN_HEADING = 9  # frames over which a pace reads the direction of the model's own root (odd)


class CommandError(ValueError):
    """A command the stream cannot take: not two finite numbers, beyond MAX_SPEED, a zero
    facing, or a facing the skeleton has no hips for (the message says which)."""


@dataclass(frozen=True)
class Command:
    """A locomotion command in force from absolute stream frame `frame` on: what was asked,
    where the stream was at `frame` (the ramp's start) and where the ramp goes."""

    frame: int  # the first frame it answers (head + COMMAND_LEAD when it was given)
    velocity: tuple[float, float] | None  # as asked: root ground velocity (units/s)
    facing: tuple[float, float] | None  # as asked: facing direction
    pace: float | None  # as asked without a velocity: a ground speed, direction free
    start_speed: float  # ground speed at `frame` (units/s)
    start_heading: float  # direction of travel at `frame` (radians)
    start_facing: float  # the hips' facing at `frame` (radians)
    goal_speed: float | None  # None: the root's displacement is the model's
    goal_heading: float | None  # None: the direction of travel is the model's
    goal_facing: float | None  # None: the body's yaw is the model's
    ramp: int  # frames from `frame` to the goals

    def target(self, frames: Tensor) -> tuple[Tensor | None, Tensor | None, Tensor | None]:
        """At absolute `frames` (N,): speed, direction of travel and facing, each (N,), or None
        where the model's own is kept."""
        e = ease((frames - self.frame).double() / max(self.ramp, 1))
        speed = heading = facing = None
        turned = 0.0
        if self.goal_heading is not None:
            turned = wrap(self.goal_heading - self.start_heading)
            heading = self.start_heading + turned * e
        if self.goal_speed is not None:
            dip = DIP * (turned / math.pi) ** 2  # slow down through a sharp turn
            ramped = self.start_speed + (self.goal_speed - self.start_speed) * e
            speed = ramped * (1 - dip * torch.sin(math.pi * e))
        if self.goal_facing is not None:
            facing = self.start_facing + wrap(self.goal_facing - self.start_facing) * e
        return speed, heading, facing

    def to_json(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        for key in ("velocity", "facing"):
            data[key] = None if data[key] is None else list(data[key])
        return data

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Command:
        """The command of `to_json` output; ValueError (KeyError, TypeError) otherwise."""

        def pair(value: Any) -> tuple[float, float] | None:
            return None if value is None else (float(value[0]), float(value[1]))

        def number(key: str) -> float | None:
            return None if data[key] is None else float(data[key])

        command = cls(
            frame=int(data["frame"]),
            velocity=pair(data["velocity"]),
            facing=pair(data["facing"]),
            pace=number("pace"),
            start_speed=float(data["start_speed"]),
            start_heading=float(data["start_heading"]),
            start_facing=float(data["start_facing"]),
            goal_speed=number("goal_speed"),
            goal_heading=number("goal_heading"),
            goal_facing=number("goal_facing"),
            ramp=int(data["ramp"]),
        )
        values = [v for k, v in dataclasses.asdict(command).items() if isinstance(v, float)]
        values += list(command.velocity or ()) + list(command.facing or ())
        if not all(math.isfinite(x) for x in values) or command.ramp < 1:
            raise ValueError("a stream command holds values that are not finite, or no ramp")
        return command


def check_vector(name: str, value: Any, limit: float | None) -> tuple[float, float] | None:
    """A command's (x, z) pair as floats; CommandError for anything else or beyond `limit`."""
    if value is None:
        return None
    try:
        x, z = (float(v) for v in value)
    except (TypeError, ValueError):
        raise CommandError(f"{name} must be [x, z], two numbers, got {value!r}") from None
    if not (math.isfinite(x) and math.isfinite(z)):
        raise CommandError(f"{name} must be finite, got {[x, z]}")
    if limit is not None and math.hypot(x, z) > limit:
        raise CommandError(
            f"{name} {[x, z]} is {math.hypot(x, z):.4g} units/s, more than the limit {limit:.4g}"
        )
    return x, z


class Steering:
    """Writes commands into x0 predictions of one model's streams (see the module doc)."""

    def __init__(
        self, skeleton: Skeleton, layout: FeatureLayout, normalizer: Normalizer, fps: float
    ) -> None:
        self.layout = layout
        self.normalizer = normalizer
        self.fps = fps
        self.size = skeleton.size()
        self.max_speed = MAX_SPEED * self.size
        self.chain = skeleton.root_chain()
        self.top_joints = [j for j, p in enumerate(skeleton.parents) if p < 0]
        # the channels a command reads and writes: root displacement, 6D of chain and tops
        joints = sorted(set(self.chain) | set(self.top_joints))
        spans = [layout.root_xz] + [layout.joint(j) for j in joints]
        self.columns = torch.cat([torch.arange(sl.start, sl.stop) for sl in spans])
        self.sub_xz = slice(0, 2)
        self.sub = {j: slice(2 + 6 * i, 8 + 6 * i) for i, j in enumerate(joints)}
        self.mean, self.std = normalizer.mean[self.columns], normalizer.std[self.columns]
        try:
            self.hips: Tensor | None = _hip_line(skeleton)
        except (SkeletonError, ValueError):  # no legs found by name: the yaw stays the model's
            self.hips = None

    # -- giving a command -------------------------------------------------------------------
    def check(
        self, velocity: Any, facing: Any
    ) -> tuple[tuple[float, float] | None, tuple[float, float] | None]:
        """(velocity, facing) as floats; CommandError for a value a command cannot take."""
        v = check_vector("velocity", velocity, self.max_speed)
        f = check_vector("facing", facing, None)
        if f is not None and math.hypot(*f) == 0:
            raise CommandError("facing must be a direction, not [0, 0]")
        if f is not None and self.hips is None:
            raise CommandError("this model's skeleton has no hips found by name: no facing")
        return v, f

    def command(
        self,
        velocity: Any,
        facing: Any,
        frame: int,
        previous: Command | None,
        buffer: Tensor | None,
        position: int,
        pace: float | None = None,
    ) -> Command | None:
        """The command that answers from absolute `frame` (buffer `position`), or None when
        `velocity`, `facing` and `pace` are all None (the motion is the model's again).

        `previous`: the command in force; `buffer` (C, K): the stream's normalised buffer, or
        None while it warms up (it holds noise: the command is then in force at once, with no
        ramp); `pace`: without a velocity, a ground speed (the model keeps the direction)."""
        v, f = self.check(velocity, facing)
        if pace is not None and not (math.isfinite(pace) and 0 <= pace <= self.max_speed):
            raise CommandError(f"pace must lie in [0, {self.max_speed:.4g}] units/s, got {pace}")
        pace = None if v is not None else pace
        if v is None and f is None and pace is None:
            return None
        speed, heading, yaw = self.read(frame, previous, buffer, position)
        moving = self.size * MOVING
        goal_speed = math.hypot(*v) if v is not None else pace
        goal_heading = None
        if v is not None:  # a stop keeps its direction while it slows down
            goal_heading = math.atan2(*v) if math.hypot(*v) > moving else heading
        goal_facing = math.atan2(*f) if f is not None else None
        if goal_facing is None and v is not None:  # where it goes, or where it faced
            goal_facing = goal_heading if math.hypot(*v) > moving else yaw
        if buffer is None:  # warming up: nothing to ramp from
            speed = goal_speed if goal_speed is not None else 0.0
            heading = goal_heading if goal_heading is not None else 0.0
            yaw = goal_facing
        if goal_heading is not None and speed <= moving:  # set off the way it is asked
            heading = goal_heading
        yaw = goal_facing if yaw is None else yaw
        if yaw is None:  # nothing known, nothing asked: the body's yaw stays the model's
            yaw, goal_facing = 0.0, None
        seconds = 0.0
        if goal_speed is not None:
            seconds = abs(goal_speed - speed) / (ACCEL * self.size)
        if goal_heading is not None:
            seconds = max(seconds, abs(wrap(goal_heading - heading)) / TURN_RATE)
        if goal_facing is not None:
            seconds = max(seconds, abs(wrap(goal_facing - yaw)) / TURN_RATE)
        ramp = round(self.fps * min(max(seconds, MIN_RAMP), MAX_RAMP))
        return Command(
            frame, v, f, pace, speed, heading, yaw, goal_speed, goal_heading, goal_facing, ramp
        )

    def read(
        self, frame: int, previous: Command | None, buffer: Tensor | None, position: int
    ) -> tuple[float, float, float | None]:
        """The stream's ground speed, direction of travel and facing (None: unknown) at
        absolute `frame`: the previous command's ramp where it sets them, else the buffer."""
        speed = heading = yaw = None
        if previous is not None:
            s, h, f = previous.target(torch.tensor([frame]))
            speed = None if s is None else float(s[0])
            heading = None if h is None else float(h[0])
            yaw = None if f is None else float(f[0])
        if buffer is not None and (speed is None or heading is None or yaw is None):
            front = buffer[:, position : position + READ].T.double().cpu()
            raw = self.normalizer.denormalize(front)
            if speed is None or heading is None:
                disp = raw[:, self.layout.root_xz].mean(dim=0) * self.fps
                speed = float(disp.norm()) if speed is None else speed
                heading = float(torch.atan2(disp[0], disp[1])) if heading is None else heading
            if yaw is None and self.hips is not None:
                own = self.facing(raw)
                yaw = float(torch.atan2(own.sin().mean(), own.cos().mean()))
        return speed or 0.0, heading or 0.0, yaw

    # -- writing it into x0 -----------------------------------------------------------------
    def facing(self, raw: Tensor) -> Tensor:
        """(N,) the hips' facing of raw feature frames (N, C), radians."""
        return self._facing(lambda j: raw[:, self.layout.joint(j)])

    def _facing(self, sixd: Callable[[int], Tensor]) -> Tensor:
        """(N,) the hips' facing from `sixd(j)`, joint j's (N, 6) raw rotations."""
        assert self.hips is not None, "the facing needs the hips (Steering.hips)"
        world = None
        for j in self.chain:
            r = _rotation(sixd(j))
            world = r if world is None else world @ r
        assert world is not None
        line = world @ self.hips.to(world)  # (N, 3): left hip minus right hip, in the world
        return torch.atan2(-line[:, 2], line[:, 0])  # the ground normal to it, forward

    def apply(
        self, x0: Tensor, head: int, command: Command, free: Tensor, facing_from: int
    ) -> Tensor:
        """x0 (C, K) normalised with `command` written at the positions of its frames where
        `free` (K,) bool (positions no guide or trajectory holds): the root's displacement at
        all of them, the facing from buffer position `facing_from` on. Only the channels it
        reads or writes are denormalised (`self.columns`): this runs for every steered
        stream at every step."""
        k = x0.shape[1]
        first = max(command.frame - head, 0)
        if first >= k:
            return x0
        pos = torch.arange(first, k, device=x0.device)
        pos = pos[free[first:]]
        if pos.numel() == 0:
            return x0
        speed, heading, facing = command.target((head + pos).cpu())
        cols = self.columns.to(x0.device)
        mean, std = self.mean.to(x0), self.std.to(x0)
        whole = pos.numel() == k - first  # no guide in the way: one slice
        part = x0[cols, first:] if whole else x0[cols][:, pos]
        sub = part.T * std + mean  # (N, S) raw values of those channels
        if facing is not None and self.hips is not None:  # where the model can still follow
            yaw = self._facing(lambda j: sub[:, self.sub[j]])
            delta = wrap(facing.to(sub) - yaw)
            delta = torch.where(pos >= facing_from, delta, torch.zeros_like(delta))
            cos, sin = delta.cos()[:, None], delta.sin()[:, None]
            for j in self.top_joints:  # R_y(delta) R, R orthonormalised: a rotation's 6D
                r = _rotation(sub[:, self.sub[j]])  # (N, 3, 3)
                x, y, z = r[:, 0, :2], r[:, 1, :2], r[:, 2, :2]  # rows, first two columns
                turned = torch.stack([cos * x + sin * z, y, cos * z - sin * x], dim=1)
                sub[:, self.sub[j]] = turned.transpose(1, 2).reshape(-1, 6)
        if speed is not None:
            if heading is None:  # a pace: the direction the model's own root takes
                heading = self._own_heading(sub[:, self.sub_xz], command.start_heading)
            step = (speed / self.fps).to(sub)
            heading = heading.to(sub)
            sub[:, self.sub_xz] = torch.stack([step * heading.sin(), step * heading.cos()], 1)
        out = x0.clone()
        values = ((sub - mean) / std).T
        if whole:
            out[cols, first:] = values
        else:
            out[cols[:, None], pos[None, :]] = values
        return out

    def _own_heading(self, xz: Tensor, fallback: float) -> Tensor:
        """(N,) the direction of raw root displacements xz (N, 2), averaged over OWN_HEADING
        frames around each; `fallback` where the root hardly moves."""
        disp = xz.T[:, None]  # (2, 1, N)
        kernel = torch.ones(1, 1, OWN_HEADING, dtype=xz.dtype)
        mean = torch.nn.functional.conv1d(disp, kernel, padding=OWN_HEADING // 2)[:, 0]  # (2, N)
        moving = mean.norm(dim=0) * self.fps / OWN_HEADING > MOVING * self.size
        fallen = torch.full_like(mean[0], fallback)
        return torch.where(moving, torch.atan2(mean[0], mean[1]), fallen)


def _rotation(sixd: Tensor) -> Tensor:
    """(N, 3, 3) rotations of (N, 6) first two columns by Gram-Schmidt: a lean sixd_to_matrix
    for the x0 predictions of every step (generic values: no degenerate cases to guard)."""
    a1, a2 = sixd[:, :3], sixd[:, 3:]
    b1 = a1 / a1.norm(dim=1, keepdim=True).clamp_min(1e-8)
    b2 = a2 - (b1 * a2).sum(dim=1, keepdim=True) * b1
    b2 = b2 / b2.norm(dim=1, keepdim=True).clamp_min(1e-8)
    return torch.stack([b1, b2, torch.linalg.cross(b1, b2)], dim=2)


def ease(t: Tensor) -> Tensor:
    """Smoothstep of t clamped to [0, 1]: 0 to 1 with zero slope at both ends."""
    t = t.clamp(0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def wrap(angle: Any) -> Any:
    """An angle (float or Tensor) wrapped into [-pi, pi)."""
    if isinstance(angle, Tensor):
        return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi
    return (angle + math.pi) % (2 * math.pi) - math.pi


def _hip_line(skeleton: Skeleton) -> Tensor:
    """(3,) the left hip's offset minus the right hip's in the root joint's frame: the hips
    are the joints below the root on the way down to each heel."""
    left_heel, _, right_heel, _ = skeleton.foot_joints()

    def hip(joint: int) -> Tensor:
        offset = torch.zeros(3, dtype=torch.float64)
        while skeleton.parents[joint] >= 0 and joint != skeleton.root:
            parent = skeleton.parents[joint]
            if parent == skeleton.root:
                return torch.as_tensor(skeleton.offsets[joint], dtype=torch.float64)
            joint = parent
        return offset

    line = hip(left_heel) - hip(right_heel)
    if float(line[[0, 2]].norm()) == 0:
        raise ValueError("the skeleton's hips have no left-right offset: no facing to steer")
    return line
