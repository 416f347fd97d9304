"""A session's complete state as JSON, and a session rebuilt from it (drain and move servers).

The snapshot holds the stream (noisy buffer, levels, random generator state, pins, pending
pins, the labels of the buffer's frames, the label plan and the guidance scale), its schedule
(guides, trajectory path, origin), its foot lock's state (None where it has none; the restoring
server builds the lock, app.py) and the session's counters, so a session made from it emits the
frames the original would have emitted next, bit for bit, on any server running the same model
(checked by the model's step and data fingerprint). Frames already emitted are not part of it
(a client resumes from `next_seq`) unless it is taken with `history=True`: then it also holds
the session's recent frames, so that a client of a session moved to another server resumes from
the last seq it saw, as on the original (drain.py).
"""

from __future__ import annotations

import base64
from typing import Any

import numpy as np
import torch
from torch import Tensor

from tedi_core.data.rotations import quat_to_matrix
from tedi_core.model.advice import check_guidance
from tedi_core.model.checkpoint import TediModel
from tedi_core.sampling.inpainting import Controller
from tedi_core.sampling.sampler import RollingSampler, Stream
from tedi_server.frames import Frame
from tedi_server.labels import MAX_PLANNED, check_ids
from tedi_server.session import GuideRecord, Session

FORMAT = "tedi-stream-session/1"
MAX_SEQ = 2**53  # frame numbers above are refused: no session lives that long


def tensor_to_json(t: Tensor) -> dict[str, Any]:
    arr = t.detach().cpu().contiguous().numpy()
    return {
        "dtype": str(arr.dtype),
        "shape": list(arr.shape),
        "data": base64.b64encode(arr.tobytes()).decode(),
    }


def tensor_from_json(data: Any, dtypes: tuple[str, ...]) -> Tensor:
    if not isinstance(data, dict) or data.get("dtype") not in dtypes:
        raise ValueError(f"expected a tensor of dtype {dtypes}")
    shape = [int(x) for x in data["shape"]]
    arr = np.frombuffer(base64.b64decode(data["data"], validate=True), dtype=data["dtype"])
    return torch.from_numpy(arr.reshape(shape).copy())


def model_identity(model: TediModel) -> dict[str, Any]:
    return {"step": model.step, "fingerprint": model.metadata.get("data_fingerprint")}


def take(session: Session, model: TediModel, history: bool = False) -> dict[str, Any]:
    """Call under the engine lock. `history`: add the session's recent frames too."""
    data = _take(session, model)
    if history:
        data["history"] = _history_to_json(list(session.ring))
    return data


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
        "stream": {
            "buffer": tensor_to_json(st.buffer),
            "levels": tensor_to_json(st.levels),
            "generator": tensor_to_json(st.generator.get_state()),
            "head": st.head,
            "pin_values": tensor_to_json(st.pin_values),
            "pin_mask": tensor_to_json(st.pin_mask),
            "pin_strict": tensor_to_json(st.pin_strict),
            "pending": [
                [frame, tensor_to_json(v), tensor_to_json(m), strict]
                for frame, (v, m, strict) in sorted(st.pending.items())
            ],
            "warmup_stride": st.warmup_stride,
            "recent": None if st.recent is None else tensor_to_json(st.recent),
            "labels": None if st.labels is None else tensor_to_json(st.labels),
            "label_base": None if st.label_base is None else tensor_to_json(st.label_base),
            "label_plan": [[f, ids.tolist()] for f, ids in sorted(st.label_plan.items())],
            "guidance": st.guidance,
        },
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
    c, k = sampler.channels, sampler.k
    s = data["stream"]
    floats, longs, bools = ("float32",), ("int64",), ("bool",)
    buffer = tensor_from_json(s["buffer"], floats)
    levels = tensor_from_json(s["levels"], longs)
    pin_values = tensor_from_json(s["pin_values"], floats)
    pin_mask = tensor_from_json(s["pin_mask"], bools)
    pin_strict = tensor_from_json(s["pin_strict"], bools)
    for name, t, shape in (
        ("buffer", buffer, (c, k)),
        ("levels", levels, (k,)),
        ("pin_values", pin_values, (c, k)),
        ("pin_mask", pin_mask, (c, k)),
        ("pin_strict", pin_strict, (k,)),
    ):
        if tuple(t.shape) != shape:
            raise ValueError(f"snapshot {name} has shape {tuple(t.shape)}, expected {shape}")
    if not bool(torch.isfinite(buffer).all()):
        raise ValueError("snapshot buffer holds values that are not finite")
    _check_counters(data, s, levels, sampler)
    gen = torch.Generator(device=sampler.device)
    gen.set_state(tensor_from_json(s["generator"], ("uint8",)))
    device = sampler.device
    pending = {
        int(frame): (
            tensor_from_json(v, floats).to(device),
            tensor_from_json(m, bools).to(device),
            bool(strict),
        )
        for frame, v, m, strict in s["pending"]
    }
    stream = Stream(
        buffer=buffer.to(device),
        levels=levels.to(device),
        generator=gen,
        head=int(s["head"]),
        pin_values=pin_values.to(device),
        pin_mask=pin_mask.to(device),
        pin_strict=pin_strict.to(device),
        pending=pending,
        warmup_stride=int(s["warmup_stride"]),
        recent=_recent(s.get("recent"), c, sampler),
    )
    _restore_labels(stream, s, model, sampler)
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
    if data.get("history") is not None:
        frames = _history_from_json(data["history"], model, session.next_seq, session.fps)
        session.ring.extend(frames)  # the ring keeps this server's TEDI_HISTORY_S of them
    return session


def _in_range(name: str, value: Any, low: int, high: int) -> int:
    number = int(value)
    if not low <= number < high:
        raise ValueError(f"snapshot {name} {number} is outside [{low}, {high})")
    return number


def _check_counters(
    data: dict[str, Any], stream: dict[str, Any], levels: Tensor, sampler: RollingSampler
) -> None:
    """Refuse counters a stream cannot have: the engine would fail on every tick of a stream
    with a warm-up stride below 1 or levels outside the staircase (and every session with it),
    and a head far below 0 would burn forward passes for nothing."""
    k = sampler.k
    _in_range("seed", data["seed"], 0, 2**63)
    offset = _in_range("offset", data["offset"], 0, MAX_SEQ)
    _in_range("next_seq", data["next_seq"], offset, MAX_SEQ)
    _in_range("stream head", stream["head"], -k, MAX_SEQ)
    _in_range("warmup_stride", stream["warmup_stride"], 1, k - sampler.s + 1)
    if bool((levels < 0).any()) or bool((levels >= k).any()):
        raise ValueError(f"snapshot levels must lie in [0, {k})")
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


def _recent(data: Any, channels: int, sampler: RollingSampler) -> Tensor:
    """The stream's smoothing history: (C, <= sampler.smoothing) float32, empty when absent."""
    if data is None:
        return torch.zeros(channels, 0, device=sampler.device)
    recent = tensor_from_json(data, ("float32",))
    if recent.ndim != 2 or recent.shape[0] != channels or recent.shape[1] > sampler.smoothing:
        raise ValueError(
            f"snapshot recent has shape {tuple(recent.shape)}, expected ({channels}, "
            f"<= {sampler.smoothing})"
        )
    if not bool(torch.isfinite(recent).all()):
        raise ValueError("snapshot recent holds values that are not finite")
    return recent.to(sampler.device)


def _restore_labels(
    stream: Stream, data: dict[str, Any], model: TediModel, sampler: RollingSampler
) -> None:
    """The stream's labels, plan and guidance; a snapshot without them (taken before labels
    existed) keeps the defaults: no label, no plan, the sampler's guidance."""
    stream.guidance = check_guidance(float(data.get("guidance", sampler.guidance)))
    if data.get("labels") is None:
        if data.get("label_base") is not None or data.get("label_plan"):
            raise ValueError("snapshot label_base or label_plan given without labels")
        return
    labels = tensor_from_json(data["labels"], ("int64",))
    base = tensor_from_json(data["label_base"], ("int64",))
    if tuple(labels.shape) != (2, sampler.k) or tuple(base.shape) != (2,):
        raise ValueError(f"snapshot labels must be (2, {sampler.k}) and label_base (2,)")
    check_ids(model, labels, "snapshot labels")
    check_ids(model, base, "snapshot label_base")
    plan: dict[int, Tensor] = {}
    top = stream.head + sampler.k
    if len(data["label_plan"]) > MAX_PLANNED:
        raise ValueError(f"snapshot label_plan has more than {MAX_PLANNED} changes")
    for frame, ids in data["label_plan"]:
        ids = torch.tensor(ids, dtype=torch.long).reshape(2)
        check_ids(model, ids, "snapshot label_plan")
        plan[_in_range("label_plan frame", frame, top, MAX_SEQ)] = ids.to(sampler.device)
    stream.labels, stream.label_base = labels.to(sampler.device), base.to(sampler.device)
    stream.label_plan = plan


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
