"""A session's action and style labels: names to ids, changes mid-stream, the plan ahead.

A conditioned model gives every frame an action and a style (tedi_core/data/labels.py); the
sampler keeps them per buffer position and plans later changes (tedi_core/sampling/sampler.py,
"Labels"). It numbers stream frames; sessions speak seq (seq = offset + stream frame,
session.py), as guides do. Two transitions:

    quick (default)  the buffer is relabelled from n (default: the frame a live command would
                     answer from, head + 1) and the root is paced at the new action's real
                     ground speed (RollingSampler.switch_labels): the change shows in the
                     frames that leave the buffer next. A live velocity command stands; only
                     its gait changes.
    planned          the change enters the buffer at n (default: the next frame pushed,
                     head + K) and is planned over the K frames before it: fully in force at
                     n, frames from n - K + 1 on may differ (w frames earlier with output
                     smoothing w). A pace in force is released: the model sets the speed.

Either way a frame before the earliest one that can still change (it is generated, or being
sent) is moved to the earliest, and the reply says which frame the change got. A change
drops every change planned at or after its frame. Guidance (the CFG scale) has no frame: it
is the stream's, in force from the next step on. An action the client sets takes the gait
away from live commands (steering.py) until it sets the action back to none.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from tedi_core.data.labels import NULL, LabelError, Vocabulary
from tedi_core.model.checkpoint import TediModel
from tedi_core.sampling.sampler import COMMAND_LEAD, RollingSampler, Stream
from tedi_server.errors import ApiError
from tedi_server.schemas import LabelChange, Labels, LabelsInput, LabelsSet
from tedi_server.session import Session

MAX_PLANNED = 32  # planned changes per session beyond the buffer (each step scans them)


def vocabulary(model: TediModel) -> Vocabulary:
    """The model's labels; 409 when it was trained without any."""
    if not model.config.unet.conditioned:
        raise ApiError(409, "this model was trained without action or style labels (GET /labels)")
    return model.config.vocabulary


def label_id(vocab: Vocabulary, kind: str, name: str | None) -> int:
    """The id of `name` (None or "": no label); 422 listing the known names."""
    try:
        return vocab.id(kind, name)
    except LabelError as err:
        raise ApiError(422, str(err)) from err


def start_labels(
    model: TediModel, action: str | None, style: str | None, guidance: float | None
) -> Tensor | None:
    """(2,) ids a new session starts with (None: none given, "" is none too); 409 on a model
    without labels."""
    if not action and not style and guidance is None:
        return None
    vocab = vocabulary(model)
    return torch.tensor([label_id(vocab, "action", action), label_id(vocab, "style", style)])


def names(vocab: Vocabulary, ids: Tensor) -> Labels:
    return Labels(action=vocab.name("action", int(ids[0])), style=vocab.name("style", int(ids[1])))


@dataclass(frozen=True)
class Change:
    """A PUT labels body with its names resolved: None keeps what is in force."""

    action: int | None
    style: int | None
    frame: int | None  # seq; None: the transition's default
    guidance: float | None
    transition: Literal["quick", "planned"] = "quick"

    @classmethod
    def parse(cls, vocab: Vocabulary, body: LabelsInput) -> Change:
        given = body.model_fields_set
        action = label_id(vocab, "action", body.action) if "action" in given else None
        style = label_id(vocab, "style", body.style) if "style" in given else None
        if body.frame is not None and action is None and style is None:
            raise ApiError(422, "a frame needs an action or a style to change from it")
        return cls(action, style, body.frame, body.guidance, body.transition)


def apply(session: Session, sampler: RollingSampler, change: Change) -> LabelsSet:
    """Call under the engine lock: the change made on the session's stream."""
    st = session.stream
    vocab = sampler.model.config.vocabulary
    first = max(st.head, 0)  # stream frames before 0 are a primer's: never emitted
    next_seq = session.offset + first
    seq, ids = next_seq, sampler.labels_in_force(st, first)
    quick = change.transition == "quick"
    pace = None
    if change.action is not None or change.style is not None:
        top = st.head + sampler.k
        earliest = max(st.head + COMMAND_LEAD, 0) if quick else first
        default = earliest if quick else top
        n = default if change.frame is None else session.stream_frame(change.frame)
        n = max(n, earliest)  # a frame already generated: the earliest that can change
        if n >= top and sum(f < n for f in st.label_plan) >= MAX_PLANNED:
            raise ApiError(429, f"this session has {MAX_PLANNED} planned label changes already")
        ids = sampler.labels_in_force(st, n)
        ids[0] = ids[0] if change.action is None else change.action
        ids[1] = ids[1] if change.style is None else change.style
        if quick:
            n, pace = sampler.switch_labels(st, ids, n)
        else:
            n = sampler.set_labels(st, ids, n)
            if st.command is not None and st.command.pace is not None and st.command.facing is None:
                st.command = None  # a quick switch's pace: the planned transition sets the speed
        seq = session.offset + n
        if change.action is not None:
            session.auto_gait = change.action == NULL
    if change.guidance is not None:
        st.guidance = change.guidance
    return LabelsSet(
        **names(vocab, ids).model_dump(),
        frame=seq,
        planned_from=seq if quick else max(seq - sampler.k + 1, next_seq),
        guidance=st.guidance,
        transition=change.transition,
        pace=pace,
    )


def schedule(sampler: RollingSampler, stream: Stream) -> list[tuple[int, Tensor]]:
    """(stream frame, (2,) ids) from the next frame out on: the labels in force there, then
    each later frame where they change (inside the buffer, then as planned)."""
    assert stream.labels is not None and stream.label_base is not None
    first, top = max(stream.head, 0), stream.head + sampler.k
    points = [(f, stream.labels[:, f - stream.head]) for f in range(first, top)]
    points += [(top, stream.label_base), *sorted(stream.label_plan.items())]
    out: list[tuple[int, Tensor]] = []
    for frame, ids in points:
        if out and out[-1][0] == frame:
            out[-1] = (frame, ids)  # a change planned at the top of the buffer wins
        elif not out or not torch.equal(out[-1][1], ids):
            out.append((frame, ids))
    return out


def status(session: Session, sampler: RollingSampler) -> tuple[Labels, list[LabelChange]]:
    """Call under the engine lock: the labels at next_seq, and the later changes."""
    vocab = sampler.model.config.vocabulary
    (_, now), *later = schedule(sampler, session.stream)
    planned = [
        LabelChange(frame=session.offset + f, **names(vocab, ids).model_dump()) for f, ids in later
    ]
    return names(vocab, now), planned


def carry(
    sampler: RollingSampler, old: Stream, old_offset: int, new: Stream, new_offset: int
) -> None:
    """Give a new stream (a new primer, from seq new_offset) the old one's labels, plan and
    guidance, at the same seqs. Call under the engine lock."""
    new.guidance = old.guidance
    if not sampler.conditioned:
        return
    (_, ids), *later = schedule(sampler, old)
    sampler.set_labels(new, ids, new.head)
    for frame, ids in later:
        sampler.set_labels(new, ids, old_offset + frame - new_offset)
