"""A session's complete state as JSON, and a session rebuilt from it (drain, move, recovery).

The snapshot holds the stream (noisy buffer, levels, random generator state, pins, pending
pins, the labels of the buffer's frames, the label plan, the guidance scale, the live command),
its schedule (guides, trajectory path, origin), its foot lock's state (None where it has none;
the restoring server builds the lock, state.py), the session's counters, its live command as
asked, whether its gait is the commands' or the client's, and the rig uploaded to it (as
uploaded; the restoring server rebuilds it, state.py), so a session made from it emits the
frames the original would have emitted next, bit for bit, on any server running the same model
(checked by the model's step and data fingerprint). Frames already emitted are not part of it
(a client resumes from `next_seq`) unless it is taken with `history=True`: then it also holds
the session's recent frames, so that a client of a session moved to another server resumes from
the last seq it saw, as on the original (drain.py), or on the replica that continues it after
its own replica died (recovery.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from tedi_core.data.rotations import quat_to_matrix
from tedi_core.model.checkpoint import TediModel
from tedi_core.sampling.inpainting import Controller
from tedi_core.sampling.sampler import RollingSampler
from tedi_core.sampling.stream import Stream, tensor_from_json, tensor_to_json
from tedi_server.frames import Frame
from tedi_server.labels import MAX_PLANNED
from tedi_server.schemas import ControlInput
from tedi_server.session import GuideRecord, Session

FORMAT = "tedi-stream-session/1"
MAX_SEQ = 2**53  # frame numbers above are refused: no session lives that long


def model_identity(model: TediModel) -> dict[str, Any]:
    return {"step": model.step, "fingerprint": model.metadata.get("data_fingerprint")}


def take(session: Session, model: TediModel, history: bool = False) -> dict[str, Any]:
    """Call under the engine lock. `history`: add the session's recent frames too."""
    data = _take(session, model)
    if history:
        data["history"] = _history_to_json(list(session.ring))
    return data


@dataclass(frozen=True)
class Capture:
    """A snapshot with its history still as frames, so that the engine lock is held only for
    the stream's small tensors: a frame is never changed once in the ring, so the frames may be
    encoded after the lock is released, in another thread (recovery.py)."""

    data: dict[str, Any]  # take(session, model) without history
    frames: list[Frame]  # the ring's frames, next_seq - len(frames) .. next_seq - 1

    def with_history(self) -> dict[str, Any]:
        """What take(..., history=True) returns for the same session; no lock needed."""
        return {**self.data, "history": _history_to_json(self.frames)}


def capture(session: Session, model: TediModel) -> Capture:
    """Call under the engine lock: the snapshot and a copy of the ring's list of frames."""
    return Capture(_take(session, model), list(session.ring))


def _take(session: Session, model: TediModel) -> dict[str, Any]:
    st = session.stream
    ctl = session.controller
    return {
        "format": FORMAT,
        "model": model_identity(model),
        "seed": session.seed,
        "frames_per_step": session.s,
        "fps": session.fps,
        "offset": session.offset,
        "next_seq": session.next_seq,
        "origin": session.origin.tolist(),
        "primer": session.primer_name,
        "stream": st.to_json(),
        "controller": ctl.state(),
        "guides": [
            {
                "id": g.id,
                "name": g.name,
                "start": g.start,
                "stop": g.stop,
                "turn": g.turn,
                "heading": g.heading,
                "cancelled": g.cancelled,
            }
            for g in session.guides.values()
        ],
        "trajectory": None if session.trajectory is None else list(session.trajectory),
        "foot_lock": None if session.foot_lock is None else session.foot_lock.state(),
        "auto_gait": session.auto_gait,
        "control": None
        if session.control is None
        else {**session.control[0].model_dump(), "frame": session.control[1]},
        "rig": None if session.rig is None else session.rig.upload,
    }


def restore(
    data: dict[str, Any],
    model: TediModel,
    sampler: RollingSampler,
    session_id: str,
    history_frames: int,
) -> Session:
    """A session continuing the snapshot's stream. Raises ValueError on any mismatch."""
    if data.get("format") != FORMAT:
        raise ValueError(f"not a session snapshot (format must be {FORMAT!r})")
    if data.get("model") != model_identity(model):
        raise ValueError(
            f"the snapshot was taken with another model ({data.get('model')}); "
            f"this server runs {model_identity(model)}"
        )
    try:
        return _restore(data, model, sampler, session_id, history_frames)
    except (KeyError, TypeError, IndexError, AttributeError, OverflowError, RuntimeError) as err:
        raise ValueError(f"incomplete or malformed snapshot ({type(err).__name__}: {err})") from err


def _restore(
    data: dict[str, Any],
    model: TediModel,
    sampler: RollingSampler,
    session_id: str,
    history_frames: int,
) -> Session:
    s = data["stream"]
    _check_counters(data, s, sampler)
    if len(s.get("label_plan") or []) > MAX_PLANNED:
        raise ValueError(f"snapshot label_plan has more than {MAX_PLANNED} changes")
    stream = Stream.from_json(s, sampler.device)
    if "guidance" not in s:  # taken before labels existed: the sampler's guidance
        stream.guidance = sampler.guidance
    if stream.recent is None:  # no smoothing history
        stream.recent = torch.zeros(sampler.channels, 0, device=sampler.device)
    sampler.check(stream)
    controller = Controller(sampler, stream)
    controller.load_state(data["controller"])
    session = Session(
        session_id,
        int(data["seed"]),
        int(data["frames_per_step"]),
        float(data["fps"]),
        stream,
        controller,
        history_frames,
        primer_name=data.get("primer"),
        next_seq=int(data["next_seq"]),
    )
    session.offset = int(data["offset"])
    session.origin = torch.tensor(data["origin"], dtype=torch.float32)
    for g in data["guides"]:
        record = GuideRecord(
            int(g["id"]),
            str(g["name"]),
            int(g["start"]),
            int(g["stop"]),
            bool(g["turn"]),
            float(g["heading"]),
            bool(g["cancelled"]),
        )
        session.guides[record.id] = record
    session.guide_ids = iter(range(max(session.guides, default=0) + 1, 2**62))
    traj = data["trajectory"]
    session.trajectory = None if traj is None else (int(traj[0]), int(traj[1]))
    session.auto_gait = bool(data.get("auto_gait", True))
    control = data.get("control")
    if control is not None:
        frame = _in_range("control frame", control.pop("frame"), -MAX_SEQ, MAX_SEQ)
        session.control = (ControlInput.model_validate(control), frame)
    if data.get("history") is not None:
        frames = _history_from_json(data["history"], model, session.next_seq, session.fps)
        session.ring.extend(frames)  # the ring keeps this server's TEDI_HISTORY_S of them
    return session


def _in_range(name: str, value: Any, low: int, high: int) -> int:
    number = int(value)
    if not low <= number < high:
        raise ValueError(f"snapshot {name} {number} is outside [{low}, {high})")
    return number


def _check_counters(data: dict[str, Any], stream: dict[str, Any], sampler: RollingSampler) -> None:
    """Refuse counters a session cannot have (the stream's own are RollingSampler.check's):
    a head far below 0 would burn forward passes for nothing."""
    k = sampler.k
    _in_range("seed", data["seed"], 0, 2**63)
    offset = _in_range("offset", data["offset"], 0, MAX_SEQ)
    _in_range("next_seq", data["next_seq"], offset, MAX_SEQ)
    _in_range("stream head", stream["head"], -k, MAX_SEQ)
    for g in data["guides"]:
        _in_range("guide start", g["start"], -MAX_SEQ, MAX_SEQ)
        _in_range("guide stop", g["stop"], -MAX_SEQ, MAX_SEQ)
    if data["trajectory"] is not None:
        for value in data["trajectory"]:
            _in_range("trajectory", value, -MAX_SEQ, MAX_SEQ)


def _history_to_json(frames: list[Frame]) -> dict[str, Any]:
    """Recent frames as stacked arrays: N of them, the last one at next_seq - 1."""
    if not frames:
        return {"first_seq": None}
    return {
        "first_seq": frames[0].seq,
        "root": tensor_to_json(torch.from_numpy(np.stack([f.root for f in frames]))),
        "rotations": tensor_to_json(torch.from_numpy(np.stack([f.rotations for f in frames]))),
        "contacts": tensor_to_json(torch.from_numpy(np.stack([f.contacts for f in frames]))),
        "world_root": tensor_to_json(torch.stack([f.world_root for f in frames])),
        "labels": None if frames[0].labels is None else [list(f.labels or ()) for f in frames],
    }


def _history_from_json(data: Any, model: TediModel, next_seq: int, fps: float) -> list[Frame]:
    """Frames first_seq .. next_seq - 1. Rotations come back bit for bit; the local matrices
    behind `positions` are rebuilt from the float32 quaternions (within float32 rounding)."""
    if data.get("first_seq") is None:
        return []
    first = int(data["first_seq"])
    root = tensor_from_json(data["root"], ("float32",))  # (N, 3)
    quats = tensor_from_json(data["rotations"], ("float32",))  # (N, J, 4)
    contacts = tensor_from_json(data["contacts"], ("float32",))  # (N, 4)
    world_root = tensor_from_json(data["world_root"], ("float64",))  # (N, 3)
    n, j = next_seq - first, model.skeleton.num_joints
    for name, t, shape in (
        ("root", root, (n, 3)),
        ("rotations", quats, (n, j, 4)),
        ("contacts", contacts, (n, 4)),
        ("world_root", world_root, (n, 3)),
    ):
        if tuple(t.shape) != shape:
            raise ValueError(f"snapshot history {name} is {tuple(t.shape)}, expected {shape}")
        if not bool(torch.isfinite(t).all()):
            raise ValueError(f"snapshot history {name} holds values that are not finite")
    local = quat_to_matrix(quats.double())  # (N, J, 3, 3)
    labels = _history_labels(data.get("labels"), model, n)
    return [
        Frame(
            seq=first + i,
            t=(first + i) / fps,
            root=root[i].numpy(),
            rotations=quats[i].numpy(),
            contacts=contacts[i].numpy(),
            skeleton=model.skeleton,
            local=local[i],
            world_root=world_root[i],
            labels=None if labels is None else labels[i],
        )
        for i in range(n)
    ]


def _history_labels(
    data: Any, model: TediModel, n: int
) -> list[tuple[str | None, str | None]] | None:
    """Recent frames' (action, style) names: each known to the model, or null."""
    if data is None:
        return None
    vocab = model.config.vocabulary
    if len(data) != n:
        raise ValueError(f"snapshot history has {len(data)} labels for {n} frames")
    out = []
    for action, style in data:
        vocab.id("action", action)  # LabelError (a ValueError) for a name it does not know
        vocab.id("style", style)
        out.append((action or None, style or None))
    return out
