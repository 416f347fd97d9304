"""The rolling motion buffer (TEDi Sec. 3.3-3.4, Algorithm 1) over a batch of streams.

A stream's buffer holds K frames of normalised features; buffer position i sits at noise level
staircase[i] (the cleanest first). One step is one forward pass for every stream in the batch:
the network predicts x0 for the whole buffer, pinned frames (primer, guides, trajectory) are
written over the prediction (inpainting), every frame moves down s levels with the posterior
q(x_{l-s} | x_l, x0), the s frames that reach "clean" are popped and emitted, and s fresh
N(0, I) frames are pushed at the top level.

Symbols (paper -> code)
    I = [f_1..f_K]    Stream.buffer (C, K), normalised features
    M_theta(I)        TediModel.network(buffer, levels) -> x0 prediction (B, C, K)
    Q_i, n_i          pins: clean frames at absolute stream frames, all channels or root only
    5                 margin: pins of guides and trajectories are not written into the first
                      `margin` positions, which are left to the model to smooth the transition
    s                 frames_per_step

Temperature. The posterior noise of every step into a level >= `hot_from` is scaled by
`temperature` (1: the paper's exact posterior). Above 1 the far future of the buffer is drawn
more boldly, so a stream that reaches a still pose is less likely to stay there (the bundled
model's figures are in docs/model-card.md). The low levels, where frames are finished, keep the
exact posterior. Defaults for this and the options below: the checkpoint's SamplingAdvice
(tedi_core/model/advice.py), else the plain sampler's values.

Smoothing. The network's x0 predictions jitter from frame to frame (its per-frame errors are
nearly independent, so the predicted motion's jerk is far above real motion's; figures in
docs/sampling.md). With `smoothing` w > 0 each popped frame is replaced by a weighted mean of the
w raw frames popped before it and the w frames after it as this step predicts them: a centred
low-pass filter at no added latency, since the buffer holds those future frames anyway. Only
the output is filtered; the buffer, and so the model's own continuation, is untouched. The
weights (smoothing_kernel) are a Hann-windowed sinc of cutoff `smoothing_cutoff` Hz, flat
below the cutoff, or without a cutoff a Gaussian of sigma w/2, whose gain falls from 0 Hz on
and so also softens the gait itself. Without advice: 0 (off); a cutoff of 0 asks for the
Gaussian whatever the advice.

Precision. "bfloat16" runs the network under torch.autocast (the buffer, posterior and pins
stay float32): it pays only on a CPU with bfloat16 units (docs/reliability.md). Its outputs
differ from float32 ones in the last bits, and may depend on the batch a
stream shares (the kernels block by batch size), so only float32 keeps a stream bit-identical
alone and in any batch, and across servers for snapshots.

Backend. `backend="onnx"` runs the network's steady and guided passes in ONNX Runtime
(tedi_core/model/onnx.py): the same x0 within float32 rounding, faster on a CPU, and the whole
forward pass runs with the GIL released, so a server's other threads no longer stall the engine
between kernels. Warm-up steps, bfloat16 and GPU tensors run the eager network. `backend` may
also be an OnnxNetwork of the model's network: samplers of several frames-per-step then share
its session (they call it with the same shapes).

Labels. With a conditioned model every buffer position carries an action id and a style id
(Stream.labels (2, K); 0 is "no label", tedi_core/data/labels.py). A frame gets its labels when
it is pushed into the buffer, from the stream's label plan: set_labels(stream, ids, frame=n)
makes frames from n on carry `ids` (and drops any change planned at or after n). By default n is
the next frame to be pushed (`head + K`), so the change reaches the buffer at its noisiest level
and the buffer plans the transition over K frames: frames before n - K + 1 are computed exactly
as without the change (before n - K + 1 - w with output smoothing w, whose lookahead reaches w
frames ahead), and every frame from n on carries the new labels. A smaller n (down to the next
frame out, `head`) relabels the buffer's frames from n at once: a quicker change, planned over
fewer frames.

Live commands. steer(stream, velocity, facing) keeps a Command on the stream (command.py): from
the frame after the next one out, every step writes a ramped root velocity (and facing) into
the stream's x0 prediction, after the pins, where no guide or trajectory holds the root; no
pass is added. switch_labels() is a quick label switch: the buffer relabelled from that frame,
and the root paced at the new action's real speed (model/gaits.py).

Classifier-free guidance (Ho & Salimans 2022). A labelled stream with guidance scale w != 1 is
run twice in the same batched forward pass, with its labels and with none:
x0 = x0_none + w (x0_labels - x0_none). w = 1 is the plain conditional model (one pass), w = 0
the unconditioned one (one pass, labels ignored), w > 1 pushes further from "no label" (two
passes: the stream costs twice the compute). A stream without labels is one unconditioned pass
whatever w. Without advice: 1. The per-frame conditioning of a
streaming stream depends only on its labels (the staircase is fixed): it is cached per label
pattern, so a label change costs one embedding per distinct pattern, not one per step.

Starting. A stream never emits a frame the model has not fully denoised:
- with no primer (cold start), the buffer starts as pure noise at the top level and is
  lowered to the staircase in K/s - 1 warm-up steps, every frame clamped at its
  staircase level; the first emitted frame is then buffer position 0. A larger
  `warmup_stride` lowers it in fewer, larger posterior steps (ceil((K - s) / stride)), which is
  how the server starts a session in a few forward passes;
- with a primer of L frames, the primer's last min(L, K) frames are pinned at the first
  positions (all channels, margin 0), the buffer warms up as above, and the primer frames are
  then stepped out silently. The first emitted frame is the frame right after the primer: the
  primer itself is never re-emitted.
"""

from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Literal

import torch
from torch import Tensor, nn

from tedi_core.data.labels import NULL, check_ids
from tedi_core.model.advice import check_guidance
from tedi_core.model.checkpoint import TediModel
from tedi_core.model.denoiser import Denoiser
from tedi_core.model.gaits import gaits_of
from tedi_core.model.onnx import OnnxNetwork
from tedi_core.model.rootframe import heading_frame
from tedi_core.model.schedule import NoiseSchedule, staircase
from tedi_core.model.unet import LevelConditioning, Unet1D
from tedi_core.sampling.command import Steering
from tedi_core.sampling.stream import Stream

DEFAULT_MARGIN = 5
COMMAND_LEAD = 1  # a command answers from the frame after the next one out (command.py)
Precision = Literal["float32", "bfloat16"]
PRECISIONS: tuple[Precision, ...] = ("float32", "bfloat16")
Backend = Literal["torch", "onnx"]
BACKENDS: tuple[Backend, ...] = ("torch", "onnx")
CONDITIONING_CACHE = 64  # label patterns whose staircase conditioning is kept (~0.9 MB each)


@dataclass(frozen=True)
class StepOutput:
    frames: Tensor  # (s, C) normalised clean frames popped from the buffer
    first_frame: int  # absolute stream frame of frames[0]
    emitted: bool  # False while warming up or draining the primer (frames are not output)
    labels: Tensor | None = None  # (2, s) the action and style ids the frames were made with


class RollingSampler:
    """Steps a batch of independent streams that share one model and one frames-per-step."""

    def __init__(
        self,
        model: TediModel,
        frames_per_step: int = 1,
        margin: int = DEFAULT_MARGIN,
        device: str | torch.device = "cpu",
        temperature: float | None = None,
        hot_from: int | None = None,
        smoothing: int | None = None,
        smoothing_cutoff: float | None = None,
        precision: Precision = "float32",
        guidance: float | None = None,
        backend: Backend | OnnxNetwork = "torch",
    ) -> None:
        if frames_per_step not in model.config.frames_per_step:
            raise ValueError(
                f"frames_per_step={frames_per_step} was not trained; "
                f"this model knows {list(model.config.frames_per_step)}"
            )
        self.model = model
        self.s = frames_per_step
        self.k = model.config.window
        self.margin = margin
        self.device = torch.device(device)
        self.schedule = NoiseSchedule(self.k).to(self.device)
        self.stairs = staircase(self.k, self.s).to(self.device)  # (K,)
        self.channels = model.layout.channels
        self.network = model.network.to(self.device)
        self.steady_cond = self.network.embed_levels(self.stairs[None])  # computed once
        self.conditioned = model.config.unet.conditioned
        self._label_conds: OrderedDict[bytes, LevelConditioning] = OrderedDict()
        # the network in ONNX Runtime (model/onnx.py); a test's module runs eagerly
        if isinstance(backend, OnnxNetwork):
            if backend.network is not self.network:
                raise ValueError("a shared OnnxNetwork must wrap this model's network")
        elif backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        self.onnx: OnnxNetwork | None = None
        if backend != "torch" and isinstance(self.network, Unet1D):
            self.onnx = (
                backend if isinstance(backend, OnnxNetwork) else OnnxNetwork(self.network, self.k)
            )
        self.backend: Backend = "torch" if self.onnx is None else "onnx"
        net: nn.Module = self.network if self.onnx is None else self.onnx
        self.denoiser = Denoiser(
            net,
            self.schedule,
            model.config.target,
            model.config.skip_power,
            heading_frame(model.config.root_frame, model.skeleton, model.layout, model.normalizer),
        )
        # the checkpoint's advice with the options given here; SamplingAdvice checks them
        options = (
            ("temperature", temperature),
            ("hot_from", hot_from),
            ("smoothing", smoothing),
            ("guidance", guidance),
        )
        given: dict[str, Any] = {k: v for k, v in options if v is not None}
        if smoothing_cutoff is not None:
            given["smoothing_cutoff"] = float(smoothing_cutoff) or None  # 0: the Gaussian
        advice = dataclasses.replace(model.advice, **given)
        self.guidance, self.temperature = float(advice.guidance), float(advice.temperature)
        self.hot_from, self.smoothing = int(advice.hot_from), int(advice.smoothing)
        self.smoothing_cutoff = advice.smoothing_cutoff
        scale = torch.ones(self.k, device=self.device)  # per target level
        scale[max(0, self.hot_from) :] = self.temperature
        self.noise_scale = scale
        if self.smoothing > self.k - self.s:
            raise ValueError(f"smoothing must lie in [0, {self.k - self.s}], got {self.smoothing}")
        self.kernel = smoothing_kernel(self.smoothing, self.smoothing_cutoff, model.config.fps).to(
            self.device
        )  # (2 w + 1,)
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        self.precision = precision
        self.steering = Steering(model.skeleton, model.layout, model.normalizer, model.config.fps)
        self.gaits = gaits_of(model.metadata)  # the actions' real speeds (None: no table)

    # -- starting ---------------------------------------------------------------------------
    def start(
        self,
        seed: int,
        primer: Tensor | None = None,
        warmup_stride: int | None = None,
        labels: Tensor | None = None,
        guidance: float | None = None,
    ) -> Stream:
        """A new stream; `primer` (L, C) are raw (unnormalised) features of clean frames.

        `warmup_stride`: levels per warm-up step, default s (every level visited, as in the
        paper); at most K - s, which reaches the staircase in one step. `labels` (2,) long:
        the action and style ids of every frame (conditioned models; default "no label"),
        `guidance` its classifier-free guidance scale (default the sampler's).
        """
        stride = self.s if warmup_stride is None else warmup_stride
        if not 1 <= stride <= self.k - self.s:
            raise ValueError(f"warmup_stride must lie in [1, {self.k - self.s}], got {stride}")
        gen = torch.Generator(device=self.device).manual_seed(seed)
        c, k = self.channels, self.k
        noise = torch.randn(c, k, generator=gen, device=self.device)
        stream = Stream(
            buffer=noise,
            levels=torch.full((k,), k - 1, dtype=torch.long, device=self.device),
            generator=gen,
            head=0,
            pin_values=torch.zeros(c, k, device=self.device),
            pin_mask=torch.zeros(c, k, dtype=torch.bool, device=self.device),
            pin_strict=torch.zeros(k, dtype=torch.bool, device=self.device),
            warmup_stride=stride,
            recent=torch.zeros(c, 0, device=self.device),
            labels=torch.zeros(2, k, dtype=torch.long, device=self.device),
            label_base=torch.zeros(2, dtype=torch.long, device=self.device),
            guidance=self.guidance if guidance is None else check_guidance(guidance),
        )
        if labels is not None:
            self.set_labels(stream, labels, stream.head)
        if primer is not None:
            if primer.ndim != 2 or primer.shape[1] != c or primer.shape[0] < 1:
                raise ValueError(f"primer must be (L, {c}) features, got {tuple(primer.shape)}")
            if not bool(torch.isfinite(primer).all()):
                raise ValueError("primer holds NaN or infinite values")
            usable = min(primer.shape[0], k) // self.s * self.s  # whole steps of s frames
            if usable == 0:
                raise ValueError(f"a primer needs at least {self.s} frames at {self.s} per step")
            kept = primer[-usable:].to(self.device)
            stream.head = -kept.shape[0]  # the primer's frames come before stream frame 0
            values = self.model.normalizer.normalize(kept.float())
            for i in range(kept.shape[0]):
                self.pin(stream, stream.head + i, values[i], strict=True)
        return stream

    def check(self, stream: Stream) -> Stream:
        """`stream` if this sampler can step it (one made elsewhere: a snapshot's); ValueError
        naming the field otherwise. Its tensors have this model's shapes and finite values,
        its levels and warm-up stride are in range, its labels are ids the model knows."""
        c, k = self.channels, self.k
        for name, shape in (
            ("buffer", (c, k)),
            ("levels", (k,)),
            ("pin_values", (c, k)),
            ("pin_mask", (c, k)),
            ("pin_strict", (k,)),
        ):
            if tuple(getattr(stream, name).shape) != shape:
                got = tuple(getattr(stream, name).shape)
                raise ValueError(f"stream {name} has shape {got}, expected {shape}")
        if not bool(torch.isfinite(stream.buffer).all()):
            raise ValueError("stream buffer holds values that are not finite")
        if bool((stream.levels < 0).any()) or bool((stream.levels >= k).any()):
            raise ValueError(f"stream levels must lie in [0, {k})")
        if not 1 <= stream.warmup_stride <= k - self.s:
            raise ValueError(f"stream warmup_stride must lie in [1, {k - self.s}]")
        if stream.head < -k:
            raise ValueError(f"stream head {stream.head} is below {-k}")
        for values, mask, _ in stream.pending.values():
            if tuple(values.shape) != (c,) or tuple(mask.shape) != (c,):
                raise ValueError(f"stream pending pins must be ({c},) values and mask")
            if not bool(torch.isfinite(values).all()):
                raise ValueError("stream pending pins hold values that are not finite")
        recent = stream.recent
        if recent is not None and (
            recent.ndim != 2 or recent.shape[0] != c or recent.shape[1] > self.smoothing
        ):
            raise ValueError(
                f"stream recent has shape {tuple(recent.shape)}, expected ({c}, "
                f"<= {self.smoothing})"
            )
        if recent is not None and not bool(torch.isfinite(recent).all()):
            raise ValueError("stream recent holds values that are not finite")
        self._check_labels(stream)
        check_guidance(stream.guidance)
        return stream

    def _check_labels(self, stream: Stream) -> None:
        if stream.labels is None:
            if stream.label_base is not None or stream.label_plan:
                raise ValueError("stream label_base or label_plan given without labels")
            return
        base = stream.label_base
        if tuple(stream.labels.shape) != (2, self.k) or base is None or tuple(base.shape) != (2,):
            raise ValueError(f"stream labels must be (2, {self.k}) and label_base (2,)")
        top = stream.head + self.k
        self._check_ids(stream.labels, "stream labels")
        self._check_ids(base, "stream label_base")
        for ids in stream.label_plan.values():
            self._check_ids(ids, "stream label_plan")
        if any(frame < top for frame in stream.label_plan):
            raise ValueError(f"stream label_plan frames must lie beyond the buffer (>= {top})")

    def _check_ids(self, ids: Tensor, what: str) -> None:
        unet = self.model.config.unet
        check_ids(ids, unet.num_actions, unet.num_styles, what)

    def warmup_steps(self, stream: Stream) -> int:
        """Steps before the stream's first emitted frame (0 once it is streaming)."""
        # from the top level K-1 down to the staircase's lowest level s-1, `stride` levels a step
        if bool(torch.equal(stream.levels, self.stairs)):
            fill = 0
        else:
            top = int((stream.levels - self.stairs).max())
            fill = math.ceil(top / stream.warmup_stride)
        return fill + math.ceil(max(0, -stream.head) / self.s)

    # -- pins (inpainting) ------------------------------------------------------------------
    @torch.inference_mode()  # stream state is made inside step()'s inference mode
    def pin(
        self,
        stream: Stream,
        frame: int,
        values: Tensor,
        mask: Tensor | None = None,
        strict: bool = False,
    ) -> None:
        """Pin normalised `values` (C,) at absolute stream `frame` (channels in `mask`)."""
        full = torch.ones(self.channels, dtype=torch.bool, device=self.device)
        m = full if mask is None else mask.to(self.device)
        pos = frame - stream.head
        if pos < 0:
            raise ValueError(f"frame {frame} has already left the buffer (head {stream.head})")
        if pos < self.k:
            stream.pin_values[:, pos] = torch.where(
                m, values.to(self.device), stream.pin_values[:, pos]
            )
            stream.pin_mask[:, pos] |= m
            stream.pin_strict[pos] |= strict
        else:
            stream.pending[frame] = (values.to(self.device), m, strict)

    # -- live commands (command.py) -----------------------------------------------------------
    def steer(
        self,
        stream: Stream,
        velocity: Any,
        facing: Any = None,
        pace: float | None = None,
        frame: int | None = None,
    ) -> int:
        """Steer the root: wanted ground `velocity` [x, z] in units per second and `facing`
        [x, z] (None: where it goes), or without a velocity a `pace` (a ground speed, the
        direction left to the model); all None hand the motion back to the model. It answers
        from absolute `frame`, at the earliest (and by default) head + COMMAND_LEAD, which it
        returns. CommandError for values it cannot take."""
        lead = min(self.margin, COMMAND_LEAD)
        first = stream.head + lead if frame is None else max(stream.head + lead, frame)
        settled = stream.head >= 0 and bool(torch.equal(stream.levels, self.stairs))
        stream.command = self.steering.command(
            velocity,
            facing,
            first,
            stream.command,
            stream.buffer if settled else None,
            lead,
            pace,
        )
        return first

    # -- labels -----------------------------------------------------------------------------
    @torch.inference_mode()
    def set_labels(self, stream: Stream, labels: Tensor, frame: int | None = None) -> int:
        """Frames from absolute `frame` on carry `labels` (2,) long (action, style ids); any
        change planned at or after `frame` is dropped. Default: the next frame to enter the
        buffer, head + K. Returns that frame: from it on the change is fully in force."""
        if not self.conditioned:
            raise ValueError("this model was trained without labels")
        ids = torch.as_tensor(labels, dtype=torch.long, device=self.device).reshape(2)
        self._check_ids(ids, "labels")
        top = stream.head + self.k  # the next frame to be pushed
        n = top if frame is None else int(frame)
        if n < stream.head:
            raise ValueError(f"frame {n} has already left the buffer (next out: {stream.head})")
        assert stream.labels is not None and stream.label_base is not None
        stream.label_plan = {f: v for f, v in stream.label_plan.items() if f < n}
        if n < top:
            stream.labels = stream.labels.clone()
            stream.labels[:, n - stream.head :] = ids[:, None]
            stream.label_base = ids.clone()
        else:
            stream.label_plan[n] = ids.clone()
        return n

    @torch.inference_mode()
    def switch_labels(
        self, stream: Stream, labels: Tensor, frame: int | None = None
    ) -> tuple[int, float | None]:
        """A quick switch: frames from `frame` (at the earliest and by default the frame a
        command answers from) carry `labels`, and unless a velocity is commanded the root is
        paced at the new action's real ground speed (the checkpoint's speed table,
        model/gaits.py; an action it does not know releases the pace). The buffer commits to
        its motion about K frames ahead whatever its labels say; the pace makes the frames
        that leave it next travel as the new action does. A frame beyond the buffer is a
        planned change (set_labels), the pace left as it is. Returns (frame, pace in units/s,
        None where none is set)."""
        lead = min(self.margin, COMMAND_LEAD)
        n = stream.head + lead if frame is None else max(stream.head + lead, frame)
        n = self.set_labels(stream, labels, n)
        command = stream.command
        if n >= stream.head + self.k or (command is not None and command.velocity is not None):
            return n, None  # the command's velocity stands; only its gait changed
        action = self.model.config.vocabulary.name("action", int(labels[0]))
        speed = None if self.gaits is None else self.gaits.speed_of(action)
        pace = None if speed is None else speed * self.model.skeleton.size()
        self.steer(stream, None, None if command is None else command.facing, pace, n)
        return n, pace

    def labels_in_force(self, stream: Stream, frame: int) -> Tensor:
        """(2,) the labels absolute `frame` carries (or will, as planned now)."""
        assert stream.labels is not None and stream.label_base is not None
        pos = frame - stream.head
        if 0 <= pos < self.k:
            return stream.labels[:, pos].clone()
        if pos < 0:
            raise ValueError(f"frame {frame} has already left the buffer")
        earlier = [f for f in stream.label_plan if f <= frame]
        return stream.label_plan[max(earlier)].clone() if earlier else stream.label_base.clone()

    # -- stepping ---------------------------------------------------------------------------
    @torch.inference_mode()
    def prepare(self) -> None:
        """Run one steady pass now, so that the first stream's first step does not pay for the
        backend's first call (ONNX Runtime allocates its buffers then)."""
        x = torch.zeros(1, self.channels, self.k, device=self.device)
        with torch.autocast(self.device.type, torch.bfloat16, self.precision == "bfloat16"):
            self.denoiser(x, self.stairs[None], cond=self.steady_cond)

    @torch.inference_mode()
    def step(self, streams: list[Stream]) -> list[StepOutput]:
        """One forward pass for all `streams`; each gives s frames (emitted or not)."""
        if not streams:
            return []
        x = torch.stack([st.buffer for st in streams])  # (B, C, K)
        levels = torch.stack([st.levels for st in streams])  # (B, K)
        at_stairs = torch.all(levels == self.stairs, dim=1, keepdim=True)  # (B, 1) streaming
        rows = at_stairs[:, 0].tolist()
        if all(rows) or not any(rows):
            x0 = self._predict(x, levels, streams, all(rows))
        else:  # streaming and warming streams apart: a stream's pass never depends on the others'
            x0 = torch.empty_like(x)
            for steady in (True, False):
                idx = [b for b, r in enumerate(rows) if r == steady]
                part = self._predict(x[idx], levels[idx], [streams[b] for b in idx], steady)
                x0[idx] = part.float()
        x0 = self._inpaint(x0.float(), streams)
        # while warming up a position stops at its staircase level; once there, all move s down
        floor = torch.where(at_stairs, torch.full_like(levels, -1), self.stairs.expand_as(levels))
        stride = torch.tensor([st.warmup_stride for st in streams], device=self.device)[:, None]
        stride = torch.where(at_stairs, self.s, stride)  # (B, 1)
        target = torch.maximum(levels - stride, floor)  # (B, K)
        moving = target < levels
        noise = torch.stack(
            [
                torch.randn(self.channels, self.k, generator=st.generator, device=self.device)
                for st in streams
            ]
        )
        safe_target = torch.where(moving, target, levels - 1)
        if self.temperature != 1.0:
            noise = noise * self.noise_scale[safe_target.clamp(min=0)][:, None, :]
        stepped = self.schedule.step(x0, x, levels, safe_target, noise)
        x_next = torch.where(moving[:, None, :], stepped, x)
        return [self._advance(st, x_next[b], target[b], x0[b]) for b, st in enumerate(streams)]

    def _predict(self, x: Tensor, levels: Tensor, streams: list[Stream], steady: bool) -> Tensor:
        """x0 (B, C, K) of streams all streaming (`steady`: the cached staircase conditioning,
        the backend's pass) or all warming up (their own levels, the eager network)."""
        with torch.autocast(self.device.type, torch.bfloat16, self.precision == "bfloat16"):
            if self.conditioned:
                return self._guided(x, levels, streams, steady)
            if steady:
                return self.denoiser(x, self.stairs[None], cond=self.steady_cond)
            return self.denoiser(x, levels)

    def _guided(self, x: Tensor, levels: Tensor, streams: list[Stream], steady: bool) -> Tensor:
        """x0 (B, C, K) of a conditioned model: labelled rows, then the unlabelled passes that
        streams with labels and w != 1 (and streams without labels) need, in one forward."""
        labels = torch.stack([_labels(st) for st in streams])  # (B, 2, K)
        labelled = labels.flatten(1).ne(NULL).any(dim=1).tolist()
        if not any(labelled):  # the unlabelled row of every stream, in the order given
            if steady:
                return self.denoiser(x, self.stairs[None], cond=self.steady_cond)
            return self.denoiser(x, levels, labels=labels)
        scales = [st.guidance for st in streams]
        rows_c = [b for b, (lab, w) in enumerate(zip(labelled, scales, strict=True)) if lab and w]
        rows_u = [
            b for b, (lab, w) in enumerate(zip(labelled, scales, strict=True)) if not lab or w != 1
        ]
        rows = rows_c + rows_u
        row_labels = torch.cat([labels[rows_c], torch.zeros_like(labels[rows_u])])
        x_rows, levels_rows = x[rows], levels[rows]
        if steady:
            cond = self._steady_conditioning(row_labels)
            out = self.denoiser(x_rows, self.stairs[None], cond=cond)
        else:
            out = self.denoiser(x_rows, levels_rows, labels=row_labels)
        x0 = torch.zeros_like(x, dtype=out.dtype)
        n_c = len(rows_c)
        x0[rows_c] = out[:n_c]
        if rows_u:  # classifier-free guidance where a stream has both rows, from "no label"
            none = out[n_c:]  # towards its labels; the unlabelled row alone elsewhere
            guided = torch.tensor([b in rows_c for b in rows_u], device=x.device)[:, None, None]
            w = torch.tensor([scales[b] for b in rows_u], device=x.device)[:, None, None]
            x0[rows_u] = torch.where(guided, none + w.to(none.dtype) * (x0[rows_u] - none), none)
        return x0

    def _steady_conditioning(self, labels: Tensor) -> LevelConditioning:
        """The staircase conditioning of (R, 2, K) labels, from the per-pattern cache."""
        conds = []
        for row in labels:
            key = row.cpu().numpy().tobytes()
            cond = self._label_conds.get(key)
            if cond is None:
                if not bool(row.any()):
                    cond = self.steady_cond  # "no label" adds zero: the plain staircase
                else:
                    with torch.autocast(self.device.type, enabled=False):
                        cond = self.network.embed_levels(self.stairs[None], row[None])
                self._label_conds[key] = cond
                if len(self._label_conds) > CONDITIONING_CACHE:
                    self._label_conds.popitem(last=False)
            else:
                self._label_conds.move_to_end(key)
            conds.append(cond)
        if all(c is conds[0] for c in conds):
            return conds[0]  # one pattern: broadcast over the batch
        films = tuple(torch.cat(parts) for parts in zip(*(c.films for c in conds), strict=True))
        return LevelConditioning(films=films, num_frames=self.k)

    def _inpaint(self, x0: Tensor, streams: list[Stream]) -> Tensor:
        """x0 (B, C, K) with every stream's pins written over it, outside the margin."""
        outside = torch.arange(self.k, device=self.device) >= self.margin  # (K,)
        strict = torch.stack([st.pin_strict for st in streams])  # (B, K)
        mask = torch.stack([st.pin_mask for st in streams]) & (outside | strict)[:, None, :]
        x0 = torch.where(mask, torch.stack([st.pin_values for st in streams]), x0)
        for b, st in enumerate(streams):
            if st.command is not None:
                free = ~st.pin_mask[self.model.layout.root_xz].any(dim=0)  # no guide or path
                x0[b] = self.steering.apply(x0[b], st.head, st.command, free, self.margin)
        return x0

    def _advance(self, st: Stream, x_next: Tensor, target: Tensor, x0: Tensor) -> StepOutput:
        if not bool(torch.all(target[: self.s] == -1)):  # still warming up: nothing pops
            st.buffer, st.levels = x_next, target
            return StepOutput(x0[:, :0].T, st.head, emitted=False)
        s = self.s
        popped_labels = None if st.labels is None else st.labels[:, :s].clone()
        popped = self._smoothed(st, x0) if self.smoothing else x0[:, :s].T.clone()  # (s, C)
        if self.smoothing:
            recent = x0[:, :0] if st.recent is None else st.recent
            st.recent = torch.cat([recent, x0[:, :s]], dim=1)[:, -self.smoothing :].clone()
        first = st.head
        fresh = torch.randn(self.channels, s, generator=st.generator, device=self.device)
        st.buffer = torch.cat([x_next[:, s:], fresh], dim=1)
        st.levels = self.stairs.clone()
        st.pin_values = torch.cat([st.pin_values[:, s:], torch.zeros_like(st.pin_values[:, :s])], 1)
        st.pin_mask = torch.cat([st.pin_mask[:, s:], torch.zeros_like(st.pin_mask[:, :s])], 1)
        st.pin_strict = torch.cat([st.pin_strict[s:], torch.zeros_like(st.pin_strict[:s])])
        st.head += s
        for frame in [f for f in st.pending if f - st.head < self.k]:
            values, mask, strict = st.pending.pop(frame)
            self.pin(st, frame, values, mask, strict)
        if st.labels is not None:
            self._push_labels(st)
        return StepOutput(popped, first, emitted=first >= 0, labels=popped_labels)

    def _push_labels(self, st: Stream) -> None:
        """Labels of the s positions just pushed, from the plan; changes now inside the buffer
        become the base for later frames."""
        assert st.labels is not None and st.label_base is not None
        s, k = self.s, self.k
        fresh = st.label_base[:, None].repeat(1, s)  # (2, s)
        top = st.head + k  # one past the last buffer frame
        entered = sorted(f for f in st.label_plan if f < top)
        for f in entered:
            fresh[:, max(0, f - (top - s)) :] = st.label_plan[f][:, None]
        if entered:
            st.label_base = st.label_plan[entered[-1]]
            for f in entered:
                del st.label_plan[f]
        st.labels = torch.cat([st.labels[:, s:], fresh], dim=1)

    def _smoothed(self, st: Stream, x0: Tensor) -> Tensor:
        """(s, C) the popped frames, each a weighted mean of its neighbours (self.kernel).

        Neighbours before it are the stream's last raw popped frames, after it this step's x0
        predictions of the next `smoothing` buffer positions (the lookahead the buffer has
        anyway: no latency is added). Weights are renormalised where history is short;
        strictly pinned channels (primer, guide and trajectory frames past their way in) pop
        unchanged.
        """
        w, s = self.smoothing, self.s
        recent = x0[:, :0] if st.recent is None else st.recent
        seq = torch.cat([recent, x0[:, : s + w]], dim=1)  # (C, h + s + w)
        h = recent.shape[1]
        out = []
        for j in range(s):
            centre = h + j
            lo = max(0, centre - w)
            weights = self.kernel[lo - centre + w :]
            value = (seq[:, lo : centre + w + 1] * weights).sum(dim=1) / weights.sum()
            exact = st.pin_mask[:, j] & st.pin_strict[j]  # (C,) strictly pinned channels
            out.append(torch.where(exact, x0[:, j], value))
        return torch.stack(out)


def smoothing_kernel(width: int, cutoff: float | None, fps: float) -> Tensor:
    """(2 width + 1,) output smoothing weights for offsets -width..width (unnormalised).

    With a cutoff (Hz): a low-pass sinc of that cutoff under a Hann window reaching zero just
    past +-width, whose gain stays near 1 below the cutoff (30 fps, width 6, 5 Hz: 1.00 at
    1 Hz, 0.97 at 2 Hz, 0.5 at 5 Hz, 0.02 at 8 Hz). Without: a Gaussian of sigma width/2
    (0.84 at 2 Hz for width 3).
    """
    offsets = torch.arange(-width, width + 1, dtype=torch.float64)
    if cutoff is None:
        weights = torch.exp(-0.5 * (offsets / (max(width, 1) / 2)) ** 2)
    else:
        if not 0 < cutoff < fps / 2:
            raise ValueError(f"smoothing_cutoff must lie in (0, {fps / 2}) Hz, got {cutoff}")
        window = 0.5 + 0.5 * torch.cos(math.pi * offsets / (width + 1))
        weights = torch.sinc(2 * cutoff / fps * offsets) * window
    return weights.float()


def _labels(stream: Stream) -> Tensor:
    if stream.labels is None:
        raise ValueError("a stream of a conditioned model needs labels (start it with start())")
    return stream.labels
