"""Action and style labels: the vocabulary a conditioned model knows, and labels per frame.

A conditioned model takes, for every buffer frame, an action id and a style id (labels (B, 2,
K), row 0 the action, row 1 the style). Id 0 is the null label, "no label": training drops
labels to it at random (label dropout, TrainConfig.label_dropout), so the same weights run
unconditioned, and classifier-free guidance contrasts the two (tedi_core/sampling/sampler.py).
Names come from the data: a clip's "content" label (walk, run, bow, ...) is its action, its
"style" label (tired, happy, ...) its style (dataset.read_labels reads them from MANIFEST.csv
or the clips' .json).

Mirroring a clip left/right turns "wave-left-hand" into "wave-right-hand": `mirror_ids` maps
every id to the id of its mirrored name (itself where the mirrored name is not known), so that
mirror augmentation keeps labels true.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

__all__ = ["ACTION_KEY", "NULL", "STYLE_KEY", "LabelError", "Vocabulary", "check_ids"]

NULL = 0  # the id of "no label", in both rows
ACTION_KEY = "content"  # the data's label key that names the action
STYLE_KEY = "style"
KINDS = ("action", "style")  # row 0 and row 1 of a labels tensor

_SIDE = re.compile(r"\b(left|right)\b")


class LabelError(ValueError):
    """A label the model does not know (the message lists those it does)."""


def check_ids(ids: Tensor, num_actions: int, num_styles: int, what: str) -> None:
    """ValueError unless (2, ...) `ids` hold action ids in [0, num_actions] (row 0) and style
    ids in [0, num_styles] (row 1); NULL is "no label"."""
    if ids.ndim < 1 or ids.shape[0] != 2:
        raise ValueError(f"{what} must hold two rows of ids (action, style)")
    for row, limit in enumerate((num_actions, num_styles)):
        bad = ids[row][(ids[row] < 0) | (ids[row] > limit)]
        if bad.numel():
            raise ValueError(
                f"{what} row {row} holds ids outside [0, {limit}]: {int(bad[0])} is not in "
                f"the model's {KINDS[row]} vocabulary"
            )


@dataclass(frozen=True)
class Vocabulary:
    """The action and style names a model was trained with; ids are positions + 1 (0 is null)."""

    actions: tuple[str, ...] = ()
    styles: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "actions", tuple(self.actions))
        object.__setattr__(self, "styles", tuple(self.styles))
        for kind, names in (("action", self.actions), ("style", self.styles)):
            if len(set(names)) != len(names):
                raise ValueError(f"{kind} names repeat: {list(names)}")
            if any(not n for n in names):
                raise ValueError(f"empty {kind} name in {list(names)}")

    @classmethod
    def from_clip_labels(cls, labels: Iterable[Mapping[str, str]]) -> Vocabulary:
        """Sorted names of every action and style among clips' labels ({"content", "style"})."""
        rows = list(labels)
        return cls(
            tuple(sorted({r[ACTION_KEY] for r in rows if r.get(ACTION_KEY)})),
            tuple(sorted({r[STYLE_KEY] for r in rows if r.get(STYLE_KEY)})),
        )

    def __bool__(self) -> bool:
        return bool(self.actions or self.styles)

    @property
    def sizes(self) -> tuple[int, int]:
        """Embedding rows per kind: every name plus the null label."""
        return len(self.actions) + 1, len(self.styles) + 1

    def names(self, kind: str) -> tuple[str, ...]:
        if kind not in KINDS:
            raise ValueError(f"label kind must be one of {KINDS}, got {kind!r}")
        return self.actions if kind == "action" else self.styles

    def id(self, kind: str, name: str | None) -> int:
        """The id of `name` (None or "" is the null label); LabelError if unknown."""
        if name is None or name == "":
            return NULL
        names = self.names(kind)
        if name not in names:
            known = ", ".join(names) if names else "none: this model is not conditioned"
            raise LabelError(f"unknown {kind} {name!r}; this model knows: {known}")
        return names.index(name) + 1

    def name(self, kind: str, ident: int) -> str | None:
        """The name of an id (None for the null label)."""
        return None if ident == NULL else self.names(kind)[ident - 1]

    def encode(self, action: str | None = None, style: str | None = None) -> Tensor:
        """(2,) long: the ids of one frame's labels."""
        return torch.tensor([self.id("action", action), self.id("style", style)])

    def clip_ids(self, labels: Mapping[str, str]) -> Tensor:
        """(2,) long: a clip's labels ({"content", "style"}); names not known become null."""
        action, style = labels.get(ACTION_KEY), labels.get(STYLE_KEY)
        return torch.tensor(
            [
                self.actions.index(action) + 1 if action in self.actions else NULL,
                self.styles.index(style) + 1 if style in self.styles else NULL,
            ]
        )

    def mirror_ids(self) -> tuple[Tensor, Tensor]:
        """Per kind, (n + 1,) long: id -> id of the left/right-mirrored name."""
        out = []
        for names in (self.actions, self.styles):
            table = list(range(len(names) + 1))
            for i, name in enumerate(names):
                swapped = _SIDE.sub(lambda m: "right" if m[1] == "left" else "left", name)
                if swapped != name and swapped in names:
                    table[i + 1] = names.index(swapped) + 1
            out.append(torch.tensor(table))
        return out[0], out[1]

    def mirror(self, labels: Tensor) -> Tensor:
        """(..., 2, K) labels of the mirrored motion."""
        action, style = self.mirror_ids()
        return torch.stack(
            [
                action.to(labels.device)[labels[..., 0, :]],
                style.to(labels.device)[labels[..., 1, :]],
            ],
            dim=-2,
        )

    def to_dict(self) -> dict[str, Any]:
        return {"actions": list(self.actions), "styles": list(self.styles)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Sequence[str]] | None) -> Vocabulary:
        if not data:
            return cls()
        return cls(tuple(data.get("actions", ())), tuple(data.get("styles", ())))
