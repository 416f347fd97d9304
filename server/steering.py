"""A session's live locomotion command: REST and WebSocket commands onto its stream.

A command (docs/protocol.md, "Live control") is the root's wanted ground velocity and facing;
the sampler writes it into the buffer (tedi_core/sampling/command.py) from the frame after the
next one out. Here it gets a session's numbering and its gait:

- With a conditioned model whose checkpoint has a speed table (tedi_core/model/gaits.py), and
  no action set by the client, the commanded speed picks the action (standing, walk, run,
  dash), relabelled from the command's first frame on. An action the client sets
  (PUT labels, or at creation) wins until it sets the action back to none.
- Commands are coalesced: a session keeps only the newest one not applied yet
  (`Session.commands`, ratelimit.py), applied at most TEDI_CONTROL_RATE a second; the engine
  applies a WebSocket one under its lock right before its next step, so a burst of 30 Hz
  messages costs one command per step and never delays a frame. No forward pass is added: a
  command only changes what is written into the buffer.
"""

from __future__ import annotations

import json
from typing import Any

from pydantic import ValidationError

from tedi_core.sampling.command import CommandError
from tedi_core.sampling.sampler import RollingSampler
from tedi_server.errors import ApiError
from tedi_server.schemas import ControlInput, ControlSet, ControlStatus
from tedi_server.session import Session


def apply(session: Session, sampler: RollingSampler, command: ControlInput) -> ControlSet:
    """Call under the engine lock: the command in force on the session's stream; 422 for one
    the sampler refuses (beyond the speed limit, a zero facing)."""
    st = session.stream
    try:
        frame = sampler.steer(st, command.velocity, command.facing)
    except CommandError as err:
        raise ApiError(422, str(err)) from err
    action = _gait(session, sampler, frame)
    session.control = None if st.command is None else (command, session.offset + frame)
    return ControlSet(
        frame=session.offset + frame,
        velocity=_pair(command.velocity),
        facing=_pair(command.facing),
        action=action,
        ramp_frames=0 if st.command is None else st.command.ramp,
    )


def status(session: Session) -> ControlStatus | None:
    if session.control is None:
        return None
    command, frame = session.control
    return ControlStatus(
        velocity=_pair(command.velocity), facing=_pair(command.facing), frame=frame
    )


def _pair(value: tuple[float, float] | None) -> list[float] | None:
    return None if value is None else list(value)


def parse_message(data: dict[str, Any]) -> ControlInput:
    """The command of a WebSocket "control" message; ValueError with the reason otherwise."""
    body = {k: v for k, v in data.items() if k != "type"}
    try:
        return ControlInput.model_validate(body)
    except ValidationError as err:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or 'message'}: {e['msg']}" for e in err.errors()
        )
        raise ValueError(f"bad control message: {problems}") from None


def decode_text(text: str) -> dict[str, Any] | None:
    """A client's text message as an object, or None where it is not one (ignored)."""
    try:
        data = json.loads(text)
    except ValueError:
        return None
    return data if isinstance(data, dict) else None


def _gait(session: Session, sampler: RollingSampler, frame: int) -> str | None:
    """The action in force from stream `frame` after the command's gait is chosen (None: no
    action, or a model without labels)."""
    if not sampler.conditioned:
        return None
    vocab = sampler.model.config.vocabulary
    st = session.stream
    ids = sampler.labels_in_force(st, frame)
    current = vocab.name("action", int(ids[0]))
    command, gaits = st.command, sampler.gaits
    if not session.auto_gait or gaits is None or command is None or command.goal_speed is None:
        return current
    action = gaits.action_for(command.goal_speed / sampler.model.skeleton.size(), current)
    if action != current:
        ids[0] = vocab.id("action", action)
        sampler.set_labels(st, ids, frame)
    return action
