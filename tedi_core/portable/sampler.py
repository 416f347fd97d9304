"""A reference rolling sampler in numpy and ONNX Runtime, for one stream: what an engine copies.

It reads only a folder written by `tedi-export onnx` (denoiser.onnx, denoiser.json) and imports
no torch and nothing of tedi_core: this file, with numpy and onnxruntime, runs the model, and a
port (Unity Sentis, Unreal NNE, Godot) follows it line by line (docs/in-engine.md). For one
stream it computes what tedi_core/sampling/sampler.py's RollingSampler computes, from the same
noise the same frames within float32 rounding (tests/core/portable/test_sampler.py).

Symbols (as in RollingSampler)
    C, K        feature channels, buffer frames (= noise levels T)
    s           frames per step: each step pops s clean frames and pushes s fresh N(0, I) ones
    buffer      (C, K) normalised features; position i sits at level levels[i]
    stairs      (K,) the streaming levels, staircase[s] of the sidecar (the cleanest first)
    x0          (C, K) the graph's clean estimate of the buffer
    a, b        a jump from level a to level b < a; b = -1 is clean. The posterior
                q(x_b | x_a, x0) is x_b = coef_x0[a][b+1] x0 + coef_xa[a][b+1] x_a
                + std[a][b+1] noise (the sidecar's tables)

In scope: a cold start with the full warm-up (every level visited at the default
`warmup_stride` s), a primer (raw features pinned, then stepped out silently), one
(action, style) pair of labels for every frame with classifier-free guidance
x0 = x0_none + w (x0_labels - x0_none), temperature (the noise of steps into levels >=
hot_from scaled), and output smoothing (each popped frame a kernel-weighted mean of its
neighbours). Out of scope, which the server covers (tedi_core/sampling/): live steering
commands (command.py), guides and trajectory pins (inpainting.py, and with them the margin),
label plans and switches mid-stream (RollingSampler.set_labels, switch_labels), several
streams in one batch, bfloat16.

Noise comes from the stream's `noise(shape) -> float32 array`, called in RollingSampler's order:
the initial (C, K) buffer, then one (C, K) draw per step, and a (C, s) draw for the fresh
frames of every step that pops.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

FORMAT = "tedi-portable/1"
GRAPH, SIDECAR = "denoiser.onnx", "denoiser.json"

Noise = Callable[[tuple[int, ...]], np.ndarray]


def default_noise(seed: int) -> Noise:
    """N(0, I) float32 draws from numpy's default_rng(seed)."""
    rng = np.random.default_rng(seed)
    return lambda shape: rng.standard_normal(shape, dtype=np.float32)


@dataclass(frozen=True, eq=False)
class Sidecar:
    """denoiser.json as arrays: the tables one step looks up."""

    data: dict[str, Any]  # the whole file, for the fields a sampler does not use
    window: int  # K
    channels: int  # C
    frames_per_step: tuple[int, ...]  # trained values of s
    stairs: dict[int, np.ndarray]  # s -> (K,) int64
    coef_x0: np.ndarray  # (T, T + 1) float32, [a, b + 1]
    coef_xa: np.ndarray  # (T, T + 1)
    std: np.ndarray  # (T, T + 1)
    mean: np.ndarray  # (C,) normaliser
    scale: np.ndarray  # (C,) normaliser std
    kernel: np.ndarray  # (2 w + 1,) smoothing weights, unnormalised
    conditioned: bool
    actions: dict[str, int]  # name -> id (0: no label)
    styles: dict[str, int]

    @classmethod
    def read(cls, folder: str | Path) -> Sidecar:
        data = json.loads((Path(folder) / SIDECAR).read_text(encoding="utf-8"))
        if data.get("format") != FORMAT:
            raise ValueError(f"{folder}: {SIDECAR} is not a {FORMAT} file")
        sched, norm, labels = data["schedule"], data["normalizer"], data["labels"]

        def f32(values: Any) -> np.ndarray:
            return np.asarray(values, dtype=np.float32)

        return cls(
            data=data,
            window=int(data["window"]),
            channels=int(data["channels"]),
            frames_per_step=tuple(int(s) for s in data["frames_per_step"]),
            stairs={int(s): np.asarray(v, np.int64) for s, v in data["staircase"].items()},
            coef_x0=f32(sched["coef_x0"]),
            coef_xa=f32(sched["coef_xa"]),
            std=f32(sched["std"]),
            mean=f32(norm["mean"]),
            scale=f32(norm["std"]),
            kernel=f32(data["advice"]["smoothing_kernel"]),
            conditioned=bool(labels["conditioned"]),
            actions=dict(labels["actions"]),
            styles=dict(labels["styles"]),
        )

    def label_ids(self, action: str | None = None, style: str | None = None) -> tuple[int, int]:
        """(action id, style id) of names (None: no label); ValueError for an unknown name."""
        ids = []
        for kind, table, name in (("action", self.actions, action), ("style", self.styles, style)):
            if name is not None and name not in table:
                raise ValueError(f"unknown {kind} {name!r}; this model knows: {sorted(table)}")
            ids.append(0 if name is None else table[name])
        return ids[0], ids[1]


@dataclass
class Stream:
    """One stream's state: RollingSampler's Stream without commands, guides or label plans."""

    buffer: np.ndarray  # (C, K) float32, normalised
    levels: np.ndarray  # (K,) int64, each in [0, K)
    head: int  # stream frame of buffer position 0 (negative while a primer drains)
    noise: Noise
    stride: int  # levels per warm-up step
    labels: np.ndarray  # (2,) int64: action and style id of every frame (0: no label)
    guidance: float  # classifier-free guidance scale w
    pinned: np.ndarray  # (K,) bool: primer frames, all channels held
    pin_values: np.ndarray  # (C, K) float32, normalised
    recent: np.ndarray  # (C, h <= smoothing) the raw estimates of the last frames popped


@dataclass(frozen=True)
class Step:
    frames: np.ndarray  # (s, C) raw features popped ((0, C) while warming up)
    first_frame: int  # stream frame of frames[0]
    emitted: bool  # False while warming up or draining the primer


class ReferenceSampler:
    """Steps one stream at a time through the exported graph (one or two rows per pass)."""

    def __init__(
        self,
        folder: str | Path,
        frames_per_step: int = 1,
        temperature: float | None = None,
        hot_from: int | None = None,
        smoothing: bool = True,
        threads: int = 1,
    ) -> None:
        self.sidecar = side = Sidecar.read(folder)
        if frames_per_step not in side.frames_per_step:
            raise ValueError(
                f"frames_per_step={frames_per_step} was not trained; "
                f"this model knows {list(side.frames_per_step)}"
            )
        self.s, self.k, self.c = frames_per_step, side.window, side.channels
        self.stairs = side.stairs[frames_per_step]
        advice = side.data["advice"]
        self.temperature = float(advice["temperature"] if temperature is None else temperature)
        self.hot_from = int(advice["hot_from"] if hot_from is None else hot_from)
        if not (np.isfinite(self.temperature) and self.temperature > 0):
            raise ValueError(f"temperature must be positive, got {self.temperature}")
        self.noise_scale = np.ones(self.k, np.float32)  # per target level
        self.noise_scale[max(0, self.hot_from) :] = self.temperature
        self.width = int(advice["smoothing"]) if smoothing else 0
        if self.width > self.k - self.s:
            raise ValueError(f"smoothing must lie in [0, {self.k - self.s}], got {self.width}")
        self.guidance = float(advice["guidance"])
        options = ort.SessionOptions()
        options.intra_op_num_threads = max(1, threads)
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        options.log_severity_level = 3
        graph = str(Path(folder) / side.data["graph"]["file"])
        self.session = ort.InferenceSession(graph, options, providers=["CPUExecutionProvider"])

    # -- starting ---------------------------------------------------------------------------
    def start(
        self,
        seed: int = 0,
        primer: np.ndarray | None = None,
        labels: tuple[int, int] | None = None,
        guidance: float | None = None,
        warmup_stride: int | None = None,
        noise: Noise | None = None,
    ) -> Stream:
        """A new stream: pure noise at the top level, to be warmed down to the staircase.

        `primer` (L, C) raw features of clean frames to continue from; `labels` (action id,
        style id) of every frame (Sidecar.label_ids); `guidance` its scale (default the
        advice's); `warmup_stride` levels per warm-up step (default s, every level visited);
        `noise` the draws (default default_noise(seed)).
        """
        c, k, s = self.c, self.k, self.s
        stride = s if warmup_stride is None else int(warmup_stride)
        if not 1 <= stride <= k - s:
            raise ValueError(f"warmup_stride must lie in [1, {k - s}], got {stride}")
        w = self.guidance if guidance is None else float(guidance)
        if not (np.isfinite(w) and w >= 0):
            raise ValueError(f"guidance must be a finite scale >= 0, got {w}")
        draw = default_noise(seed) if noise is None else noise
        stream = Stream(
            buffer=np.asarray(draw((c, k)), np.float32),
            levels=np.full(k, k - 1, np.int64),
            head=0,
            noise=draw,
            stride=stride,
            labels=self._labels(labels),
            guidance=w,
            pinned=np.zeros(k, bool),
            pin_values=np.zeros((c, k), np.float32),
            recent=np.zeros((c, 0), np.float32),
        )
        if primer is not None:
            self._pin_primer(stream, np.asarray(primer, np.float32))
        return stream

    def _labels(self, labels: tuple[int, int] | None) -> np.ndarray:
        ids = np.zeros(2, np.int64) if labels is None else np.asarray(labels, np.int64)
        if labels is not None and not self.sidecar.conditioned:
            raise ValueError("this model was trained without labels")
        limits = (len(self.sidecar.actions), len(self.sidecar.styles))
        if ids.shape != (2,) or any(not 0 <= i <= n for i, n in zip(ids, limits, strict=True)):
            raise ValueError(
                f"labels must be an (action, style) pair of ids in [0, {limits[0]}] and "
                f"[0, {limits[1]}], got {labels}"
            )
        return ids

    def _pin_primer(self, stream: Stream, primer: np.ndarray) -> None:
        """The primer's last whole steps of frames pinned at the first buffer positions."""
        c, k, s = self.c, self.k, self.s
        if primer.ndim != 2 or primer.shape[1] != c or primer.shape[0] < 1:
            raise ValueError(f"primer must be (L, {c}) features, got {primer.shape}")
        if not np.isfinite(primer).all():
            raise ValueError("primer holds NaN or infinite values")
        usable = min(primer.shape[0], k) // s * s
        if usable == 0:
            raise ValueError(f"a primer needs at least {s} frames at {s} per step")
        values = (primer[-usable:] - self.sidecar.mean) / self.sidecar.scale  # (L', C)
        stream.head = -usable  # the primer's frames come before stream frame 0
        stream.pin_values[:, :usable] = values.T
        stream.pinned[:usable] = True

    # -- stepping ---------------------------------------------------------------------------
    def frames(self, stream: Stream, count: int) -> np.ndarray:
        """The next `count` raw frames the stream emits (warm-up steps emit none), (count, C)."""
        out: list[np.ndarray] = []
        while sum(f.shape[0] for f in out) < count:
            step = self.step(stream)
            if step.emitted:
                out.append(step.frames)
        return np.concatenate(out)[:count]

    def step(self, stream: Stream) -> Step:
        """One pass of the graph: every frame moves down s levels (while warming up, `stride`
        levels, stopping at its staircase level); once the first s reach clean they pop."""
        st, s = stream, self.s
        x0 = self._x0(st)
        x0 = np.where(st.pinned[None, :], st.pin_values, x0)  # inpainting: the primer holds
        if np.array_equal(st.levels, self.stairs):
            target = st.levels - s  # streaming: all move s down, the first s to clean (-1)
        else:
            target = np.maximum(st.levels - st.stride, self.stairs)
        moving = target < st.levels
        noise = np.asarray(st.noise((self.c, self.k)), np.float32)
        b = np.where(moving, target, st.levels - 1)  # a jump for the table even where still
        if self.temperature != 1.0:
            noise = noise * self.noise_scale[np.maximum(b, 0)][None, :]
        a, side = st.levels, self.sidecar
        mean = side.coef_x0[a, b + 1] * x0 + side.coef_xa[a, b + 1] * st.buffer
        x_next = np.where(moving[None, :], mean + side.std[a, b + 1] * noise, st.buffer)
        if not np.all(target[:s] == -1):  # still warming up: nothing pops
            st.buffer, st.levels = x_next, target
            return Step(np.zeros((0, self.c), np.float32), st.head, emitted=False)
        return self._advance(st, x_next, x0)

    def _x0(self, st: Stream) -> np.ndarray:
        """(C, K) the clean estimate: one row, or with labels and w not 0 or 1 two rows
        (labelled, unlabelled) mixed by classifier-free guidance."""
        x, levels = st.buffer[None], st.levels[None]  # (1, C, K), (1, K)
        if not self.sidecar.conditioned:
            return self._run(x, levels, None)[0]
        none = np.zeros((1, 2, self.k), np.int64)
        labels = np.broadcast_to(st.labels[None, :, None], (1, 2, self.k))
        w = st.guidance
        if not st.labels.any() or w == 0:
            return self._run(x, levels, none)[0]
        if w == 1:
            return self._run(x, levels, labels)[0]
        rows = self._run(
            np.concatenate([x, x]), np.concatenate([levels, levels]), np.concatenate([labels, none])
        )
        cond, uncond = rows[0], rows[1]
        return uncond + np.float32(w) * (cond - uncond)

    def _run(self, x: np.ndarray, levels: np.ndarray, labels: np.ndarray | None) -> np.ndarray:
        feed = {"x": np.ascontiguousarray(x, np.float32), "levels": levels.astype(np.int64)}
        if labels is not None:
            feed["labels"] = np.ascontiguousarray(labels, np.int64)
        (x0,) = self.session.run(["x0"], feed)
        return np.asarray(x0, np.float32)  # (R, C, K)

    def _advance(self, st: Stream, x_next: np.ndarray, x0: np.ndarray) -> Step:
        """Pop the s clean frames (smoothed), push s fresh noise frames at the top."""
        s, w = self.s, self.width
        popped = self._smoothed(st, x0) if w else x0[:, :s].T.copy()  # (s, C)
        if w:
            st.recent = np.concatenate([st.recent, x0[:, :s]], axis=1)[:, -w:]
        first = st.head
        fresh = np.asarray(st.noise((self.c, s)), np.float32)
        st.buffer = np.concatenate([x_next[:, s:], fresh], axis=1)
        st.levels = self.stairs.copy()
        st.pin_values = np.concatenate([st.pin_values[:, s:], np.zeros((self.c, s), np.float32)], 1)
        st.pinned = np.concatenate([st.pinned[s:], np.zeros(s, bool)])
        st.head += s
        raw = popped * self.sidecar.scale + self.sidecar.mean  # denormalised
        return Step(raw.astype(np.float32), first, emitted=first >= 0)

    def _smoothed(self, st: Stream, x0: np.ndarray) -> np.ndarray:
        """(s, C) the popped frames, each the kernel-weighted mean of the w raw frames popped
        before it (st.recent) and this step's x0 of the w positions after it; the weights are
        renormalised where the history is short, and primer frames pop unchanged."""
        w, s = self.width, self.s
        seq = np.concatenate([st.recent, x0[:, : s + w]], axis=1)  # (C, h + s + w)
        h = st.recent.shape[1]
        out = []
        for j in range(s):
            centre = h + j
            lo = max(0, centre - w)
            weights = self.sidecar.kernel[lo - centre + w :]
            value = (seq[:, lo : centre + w + 1] * weights).sum(axis=1) / weights.sum()
            out.append(x0[:, j] if st.pinned[j] else value)
        return np.stack(out)
