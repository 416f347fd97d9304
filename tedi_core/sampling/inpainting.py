"""Guided generation and trajectory control on the rolling buffer (TEDi Sec. 3.4, Algorithm 1).

Both are inpainting: clean values are pinned at absolute stream frames, and the sampler writes
them over the x0 prediction at buffer positions >= margin, leaving the first `margin` positions
to the model so it can smooth the transition into the pinned frames (Algorithm 1). Only the
way in needs that: a guide's or trajectory's frames from its `margin`-th on are pinned strict,
honoured at every position, so they are emitted exactly as given. Left to the model inside the
margin, every frame would be re-predicted at the lowest levels, where the network is least
exact, and guide frames and a trajectory's path would come out well off what was asked
(docs/model-card.md, "Quality", guides and trajectories).

Symbols (paper -> code)
    Q_i, l_i, n_i    Guide.features (l_i, C), its length, Guide.start
    n + 5            Controller.earliest_frame: the first frame a new pin can still reach
    P (3 x N)        Trajectory: a requested root path, pinned as xz displacements and heights

Placement. Features carry per-frame xz displacements, so a guide is placed where the stream is
with no translation: its frames are pinned as they are, the first one keeping the clip's first
velocity. With `turn` the clip is first turned about the vertical axis by `heading`.

The first frame of a trajectory. A displacement is pinned for frame n + i as the difference of
the requested positions at n + i and n + i - 1. For frame n itself that needs the root position
at n - 1, and the stream's own position there is never known in time: a pin must be written
while frame n is at a buffer position >= margin, that is before frame n - 1 leaves the buffer,
and the sampler keeps its x0 predictions to itself. So frame n's displacement is pinned from
    - the stream's origin when n = 0 (the primer's last root position, or the world origin), or
    - the position the schedule predicts at n - 1: an earlier trajectory's requested position
      there, so a trajectory sent in pieces pins what the whole one would have;
and left to the model otherwise. The path's shape is then followed from frame n on, starting
from wherever the stream is at frame n rather than jumping onto the requested position.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from tedi_core.data.augment import turn
from tedi_core.sampling.sampler import RollingSampler, Stream

__all__ = ["Controller", "Guide", "ScheduleError", "Trajectory", "trajectory_from_json"]


class ScheduleError(ValueError):
    """A guide or trajectory cannot be honoured as asked; it could start at `earliest_frame`."""

    def __init__(self, message: str, earliest_frame: int) -> None:
        super().__init__(message)
        self.earliest_frame = earliest_frame


@dataclass(frozen=True, eq=False)
class Guide:
    """A clip the stream must perform, its first frame at absolute stream frame `start`."""

    features: Tensor  # (L, C) raw features of the clip, at the model's fps
    start: int  # n_i: absolute stream frame of the clip's first frame
    turn: bool = False  # turn the clip about the vertical axis by `heading` before pinning
    heading: float = 0.0  # radians, counter-clockwise seen from above; used only with turn

    def __post_init__(self) -> None:
        if self.features.ndim != 2 or self.features.shape[0] < 1:
            raise ValueError(f"guide features must be (L, C), got {tuple(self.features.shape)}")
        if not bool(torch.isfinite(self.features).all()):
            raise ValueError("guide features hold NaN or infinite values")
        if self.heading != 0.0 and not self.turn:
            raise ValueError("a guide's heading is only used with turn=True")

    @property
    def stop(self) -> int:
        """One past the guide's last frame."""
        return self.start + int(self.features.shape[0])


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A requested root path for frames start..start+L-1, in the stream's world axes."""

    start: int  # absolute stream frame n of xz[0]
    xz: Tensor  # (L, 2) root positions on the ground plane
    height: Tensor | None = None  # (L,) root heights, or None to leave them to the model

    def __post_init__(self) -> None:
        if self.xz.ndim != 2 or self.xz.shape[1] != 2 or self.xz.shape[0] < 1:
            raise ValueError(f"trajectory xz must be (L, 2), got {tuple(self.xz.shape)}")
        n = self.xz.shape[0]
        if self.height is not None and self.height.shape != (n,):
            raise ValueError(
                f"trajectory height must be ({n},) like xz, got {tuple(self.height.shape)}"
            )
        for t in (self.xz, self.height):
            if t is not None and not bool(torch.isfinite(t).all()):
                raise ValueError("trajectory holds NaN or infinite values")

    @property
    def stop(self) -> int:
        return self.start + int(self.xz.shape[0])


def trajectory_from_json(data: object) -> Trajectory:
    """A Trajectory from parsed JSON `{"start": n, "xz": [[x, z], ...], "height": [...]}`."""
    if not isinstance(data, dict) or "start" not in data or "xz" not in data:
        raise ValueError('a trajectory is an object {"start": n, "xz": [[x, z], ...]}')
    start = data["start"]
    if not isinstance(start, int) or isinstance(start, bool):
        raise ValueError(f"trajectory start must be an integer frame, got {start!r}")
    try:
        xz = torch.tensor(data["xz"], dtype=torch.float64)
        height = data.get("height")
        h = None if height is None else torch.tensor(height, dtype=torch.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"trajectory xz and height must be lists of numbers ({err})") from err
    return Trajectory(start, xz, h)


class Controller:
    """The guide and trajectory schedule of one stream, written into the stream's pins.

    The result does not depend on the order of calls: a frame held by a guide takes the guide
    (all channels, so the clip stays one consistent motion), any other frame the newest
    trajectory's root channels. The controller owns the stream's pins at frames >= 0 (the
    primer's pins all lie before frame 0) and clears them when a new trajectory replaces one.
    """

    def __init__(
        self, sampler: RollingSampler, stream: Stream, origin: Tensor | None = None
    ) -> None:
        """`origin` (2,): the root's ground position before frame 0 (default the world origin)."""
        self.sampler = sampler
        self.stream = stream
        self.origin = torch.zeros(2) if origin is None else origin.detach().float().cpu()
        skeleton = sampler.model.skeleton
        self._top_joints = [j for j, p in enumerate(skeleton.parents) if p < 0]
        self._guides: list[tuple[int, int]] = []  # (start, stop) of scheduled guides, sorted
        self._path: dict[int, Tensor] = {}  # frame -> requested root xz (2,), newest wins

    @property
    def earliest_frame(self) -> int:
        """The first frame a pin scheduled now still reaches (the paper's n + 5)."""
        return max(self.stream.head + self.sampler.margin, 0)

    # The stream's pin tensors are made inside the sampler's inference mode once it has stepped,
    # and inference tensors may only be written in place inside inference mode.
    @torch.inference_mode()
    def schedule_guide(self, guide: Guide) -> None:
        """Pin the guide's frames at guide.start.. (all channels, outside the margin)."""
        channels = self.sampler.channels
        if guide.features.shape[1] != channels:
            raise ValueError(
                f"guide features have {guide.features.shape[1]} channels, the model {channels}"
            )
        self._forget_past()
        length = int(guide.features.shape[0])
        start = self._free_start(guide.start, length)
        if guide.start < self.earliest_frame:
            raise ScheduleError(
                f"guide at frame {guide.start} is too late: frames before {self.earliest_frame} "
                f"are inside the margin or already emitted; the earliest start is {start}",
                start,
            )
        if start != guide.start:
            clash = [
                f"{max(a, guide.start)}..{min(b, guide.stop) - 1}"
                for a, b in self._guides
                if a < guide.stop and guide.start < b
            ]
            raise ScheduleError(
                f"guide at frames {guide.start}..{guide.stop - 1} overlaps scheduled guides at "
                f"frames {', '.join(clash)}; the earliest free start is {start}",
                start,
            )
        feats = guide.features.float()
        if guide.turn:
            feats = turn(feats, torch.tensor(guide.heading, dtype=torch.float64), self._top_joints)
        values = self.sampler.model.normalizer.normalize(feats)  # (L, C)
        margin = self.sampler.margin
        for i in range(length):  # the way in is the model's; the rest of the clip is exact
            self.sampler.pin(self.stream, guide.start + i, values[i], strict=i >= margin)
        bisect.insort(self._guides, (guide.start, guide.stop))

    @torch.inference_mode()
    def set_trajectory(self, trajectory: Trajectory) -> None:
        """Pin root displacements (and heights) along the path; replaces older ones it overlaps."""
        floor = self.earliest_frame
        if trajectory.start < floor:
            raise ScheduleError(
                f"trajectory at frame {trajectory.start} is too late: frames before {floor} "
                f"are inside the margin or already emitted; the earliest start is {floor}",
                floor,
            )
        self._forget_past()
        n, xz = trajectory.start, trajectory.xz.float()
        previous = self._previous_xz(n)
        disp = torch.diff(xz, dim=0, prepend=(xz[:1] if previous is None else previous[None]))
        for i in range(xz.shape[0]):
            self._path[n + i] = xz[i]
            if self._guided(n + i):
                continue
            height = None if trajectory.height is None else float(trajectory.height[i])
            disp_i = None if i == 0 and previous is None else disp[i]
            self._pin_root(n + i, disp_i, height, strict=i >= self.sampler.margin)

    @torch.inference_mode()
    def cancel_guide(self, start: int) -> None:
        """Drop the guide that starts at `start`; its frames go back to the trajectory, if any.

        Raises KeyError if no guide starts there and ScheduleError once its first frame is
        inside the margin (it is playing, or about to).
        """
        self._forget_past()
        match = [(a, b) for a, b in self._guides if a == start]
        if not match:
            raise KeyError(start)
        a, b = match[0]
        if a < self.earliest_frame:
            raise ScheduleError(
                f"the guide at frame {a} has already started (frames before "
                f"{self.earliest_frame} are inside the margin or emitted)",
                self.earliest_frame,
            )
        self._guides.remove((a, b))
        for frame in range(a, b):
            _unpin(self.stream, frame)
            xz = self._path.get(frame)
            if xz is not None:
                previous = self._previous_xz(frame)
                self._pin_root(frame, None if previous is None else xz - previous, None)

    def state(self) -> dict[str, Any]:
        """The schedule as plain data (session snapshots); load_state() restores it."""
        return {
            "origin": self.origin.tolist(),
            "guides": [list(g) for g in self._guides],
            "path": [[f, xz.tolist()] for f, xz in sorted(self._path.items())],
        }

    def load_state(self, data: dict[str, Any]) -> None:
        self.origin = torch.tensor(data["origin"], dtype=torch.float32).reshape(2)
        self._guides = sorted((int(a), int(b)) for a, b in data["guides"])
        self._path = {int(f): torch.tensor(xz, dtype=torch.float32) for f, xz in data["path"]}

    # -- internals --------------------------------------------------------------------------
    def _pin_root(
        self, frame: int, disp: Tensor | None, height: float | None, strict: bool = False
    ) -> None:
        """Replace the pin at `frame` by root channels only: displacement and/or height."""
        layout = self.sampler.model.layout
        raw = torch.zeros(self.sampler.channels)
        mask = torch.zeros(self.sampler.channels, dtype=torch.bool)
        if disp is not None:
            raw[layout.root_xz], mask[layout.root_xz] = disp, True
        if height is not None:
            raw[layout.root_height], mask[layout.root_height] = height, True
        _unpin(self.stream, frame)
        if bool(mask.any()):
            values = self.sampler.model.normalizer.normalize(raw)  # only masked channels count
            self.sampler.pin(self.stream, frame, values, mask, strict)

    def _previous_xz(self, frame: int) -> Tensor | None:
        """The root position at frame - 1 if known or predicted by the schedule (module doc)."""
        if frame == 0:
            return self.origin
        return self._path.get(frame - 1)

    def _guided(self, frame: int) -> bool:
        return any(a <= frame < b for a, b in self._guides)

    def _free_start(self, start: int, length: int) -> int:
        """The first start >= max(start, earliest_frame) whose frames no scheduled guide holds."""
        candidate = max(start, self.earliest_frame)
        for a, b in self._guides:  # sorted and disjoint: one pass pushes past each clash
            if a >= candidate + length:
                break
            if b > candidate:
                candidate = b
        return candidate

    def _forget_past(self) -> None:
        head = self.stream.head
        self._guides = [(a, b) for a, b in self._guides if b > head]
        self._path = {f: xz for f, xz in self._path.items() if f >= head - 1}


def _unpin(stream: Stream, frame: int) -> None:
    """Drop every pin at `frame`: RollingSampler.pin only ever adds channels."""
    stream.pending.pop(frame, None)
    pos = frame - stream.head
    if 0 <= pos < stream.pin_mask.shape[1]:
        stream.pin_mask[:, pos] = False
        stream.pin_strict[pos] = False
