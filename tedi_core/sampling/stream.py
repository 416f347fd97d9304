"""One stream's state: the rolling buffer and everything that decides its next frames.

A Stream is what RollingSampler.step() reads and replaces. This module is its one definition,
with the two things done to a whole stream outside the sampler: a cheap save to put back when
a batched step fails (`save`/`restore`), and plain JSON to move it to another server
(`to_json`/`from_json`, the "stream" part of a session snapshot). A save takes every field, so
a field added here is carried by it; the JSON's tests check it names every field.

The sampler never writes into a tensor it was given: step() and set_labels() build new tensors
and assign them (pin() writes into the pin tensors in place, but only between steps, under the
caller's lock). So a save may share the tensors; only the containers and the random
generator's state, which change in place, are copied.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from tedi_core.sampling.command import Command


@dataclass
class Stream:
    """One endless motion stream; all tensors are normalised features on the sampler's device."""

    buffer: Tensor  # (C, K) the noisy motion buffer
    levels: Tensor  # (K,) the current level of each buffer position
    generator: torch.Generator  # this stream's own noise source: reproducible whatever the batch
    head: int  # absolute stream frame at buffer position 0 (negative while the primer drains)
    pin_values: Tensor  # (C, K) clean values pinned at buffer positions
    pin_mask: Tensor  # (C, K) bool, which channels of which positions are pinned
    pin_strict: Tensor  # (K,) bool, pins honoured inside the margin too (the primer)
    pending: dict[int, tuple[Tensor, Tensor, bool]] = field(default_factory=dict)
    # absolute frame -> (values (C,), mask (C,), strict) for pins not yet inside the buffer
    warmup_stride: int = 1  # levels a position moves down per warm-up step (s: the paper's pace)
    recent: Tensor | None = None  # (C, <= smoothing) the last raw popped frames, oldest first
    labels: Tensor | None = None  # (2, K) long: action and style id of each buffer position
    label_base: Tensor | None = None  # (2,) long: the labels of frames pushed from now on...
    label_plan: dict[int, Tensor] = field(default_factory=dict)
    # ...except from each planned absolute frame (beyond the buffer) on: frame -> (2,) ids
    guidance: float = 1.0  # classifier-free guidance scale w (conditioned models only)
    command: Command | None = None  # the live locomotion command in force (command.py)

    # -- save and put back ---------------------------------------------------------------------
    def save(self) -> SavedStream:
        """What `restore` puts back. Taken before every batched step (the engine's isolation),
        so it is cheap: the fields by reference (the instance dict holds every field), the
        containers copied, and the generator's state rather than a second generator."""
        fields = dict(self.__dict__)
        del fields["generator"]
        fields["pending"], fields["label_plan"] = dict(self.pending), dict(self.label_plan)
        return SavedStream(fields, self.generator.get_state())

    def restore(self, saved: SavedStream) -> None:
        """Become the stream `saved` was taken of, in place, so whoever holds this object sees
        it as it was; `saved` stays usable for another restore."""
        self.__dict__.update(saved.fields)
        self.pending, self.label_plan = dict(self.pending), dict(self.label_plan)
        self.generator.set_state(saved.generator_state)

    # -- plain JSON -----------------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        """Every field as JSON: tensors as dtype, shape and base64 bytes (tensor_to_json)."""
        return {
            "buffer": tensor_to_json(self.buffer),
            "levels": tensor_to_json(self.levels),
            "generator": tensor_to_json(self.generator.get_state()),
            "head": self.head,
            "pin_values": tensor_to_json(self.pin_values),
            "pin_mask": tensor_to_json(self.pin_mask),
            "pin_strict": tensor_to_json(self.pin_strict),
            "pending": [
                [frame, tensor_to_json(v), tensor_to_json(m), strict]
                for frame, (v, m, strict) in sorted(self.pending.items())
            ],
            "warmup_stride": self.warmup_stride,
            "recent": None if self.recent is None else tensor_to_json(self.recent),
            "labels": None if self.labels is None else tensor_to_json(self.labels),
            "label_base": None if self.label_base is None else tensor_to_json(self.label_base),
            "label_plan": [[f, ids.tolist()] for f, ids in sorted(self.label_plan.items())],
            "guidance": self.guidance,
            "command": None if self.command is None else self.command.to_json(),
        }

    @classmethod
    def from_json(cls, data: dict[str, Any], device: torch.device) -> Stream:
        """The stream of `to_json` output, each tensor of the dtype its field has; ValueError
        (or KeyError, TypeError for a missing or mistyped field) otherwise. Shapes and ranges
        are the sampler's to check (RollingSampler.check): they depend on the model."""
        floats, longs, bools = ("float32",), ("int64",), ("bool",)

        def tensor(value: Any, dtypes: tuple[str, ...]) -> Tensor:
            return tensor_from_json(value, dtypes).to(device)

        def optional(key: str, dtypes: tuple[str, ...]) -> Tensor | None:
            return None if data.get(key) is None else tensor(data[key], dtypes)

        generator = torch.Generator(device=device)
        generator.set_state(tensor_from_json(data["generator"], ("uint8",)))
        return cls(
            buffer=tensor(data["buffer"], floats),
            levels=tensor(data["levels"], longs),
            generator=generator,
            head=int(data["head"]),
            pin_values=tensor(data["pin_values"], floats),
            pin_mask=tensor(data["pin_mask"], bools),
            pin_strict=tensor(data["pin_strict"], bools),
            pending={
                int(frame): (tensor(v, floats), tensor(m, bools), bool(strict))
                for frame, v, m, strict in data["pending"]
            },
            warmup_stride=int(data["warmup_stride"]),
            recent=optional("recent", floats),
            labels=optional("labels", longs),
            label_base=optional("label_base", longs),
            label_plan={
                int(frame): torch.tensor(ids, dtype=torch.long, device=device).reshape(2)
                for frame, ids in data.get("label_plan") or []
            },
            guidance=float(data.get("guidance", 1.0)),
            command=None if data.get("command") is None else Command.from_json(data["command"]),
        )


@dataclass(frozen=True)
class SavedStream:
    """A stream as it was (Stream.save): every field but the generator, and its state."""

    fields: dict[str, Any]
    generator_state: Tensor  # (N,) uint8, torch.Generator.get_state()


def tensor_to_json(t: Tensor) -> dict[str, Any]:
    """{"dtype", "shape", "data": base64 of the bytes}: exact, whatever the dtype."""
    arr = t.detach().cpu().contiguous().numpy()
    return {
        "dtype": str(arr.dtype),
        "shape": list(arr.shape),
        "data": base64.b64encode(arr.tobytes()).decode(),
    }


def tensor_from_json(data: Any, dtypes: tuple[str, ...]) -> Tensor:
    """The tensor of tensor_to_json output, refused unless its dtype is one of `dtypes`."""
    if not isinstance(data, dict) or data.get("dtype") not in dtypes:
        raise ValueError(f"expected a tensor of dtype {dtypes}")
    shape = [int(x) for x in data["shape"]]
    arr = np.frombuffer(base64.b64decode(data["data"], validate=True), dtype=data["dtype"])
    return torch.from_numpy(arr.reshape(shape).copy())
