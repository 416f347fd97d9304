"""Uploaded motion (a clip name, BVH text or JSON frames) turned into features, with limits.

Every problem becomes an ApiError with the contract's status: 404 unknown clip, 413 longer
than the limit, 422 malformed, of another skeleton, or not finite. The frame limit is checked
on the length a clip will have at the model's fps before it is resampled: a two-frame clip at
0.001 fps would otherwise become 30,001 frames at 30 fps in memory (the upload's "zip bomb").
"""

from __future__ import annotations

import math

import torch

from tedi_core.data.bvh import BvhError, parse_bvh
from tedi_core.data.motion import Motion, snap_fps
from tedi_core.data.primer import Primer, primer_from_bvh, primer_from_motion
from tedi_core.data.rotations import quat_to_matrix
from tedi_core.model.checkpoint import TediModel
from tedi_server.clips import ClipLibrary
from tedi_server.errors import ApiError
from tedi_server.schemas import FramesInput, MotionInput

MAX_VALUE = 1e6  # |feature| and |root position|: 10 km in cm, the bound of schemas.Position


def motion_features(
    given: MotionInput, model: TediModel, clips: ClipLibrary, max_frames: int, what: str
) -> tuple[Primer, str]:
    """(features at the model's fps, a display name) of `given`, or an ApiError."""
    if given.clip is not None:
        try:
            primer = clips.get(given.clip)
        except ValueError as err:
            raise ApiError(422, str(err)) from err
        if primer is None:
            raise ApiError(404, f"no clip named {given.clip!r}; GET /clips lists them")
        name = given.clip
    elif given.bvh is not None:
        try:
            bvh = parse_bvh(given.bvh)
            _check_length(bvh.num_frames, snap_fps(bvh.fps), model, max_frames, what)
            primer = primer_from_bvh(bvh, model.skeleton, model.config.fps)
        except BvhError as err:
            raise ApiError(422, f"{what}: malformed BVH: {err}") from err
        except ValueError as err:
            raise ApiError(422, f"{what}: {err}") from err
        name = "upload.bvh"
    else:
        assert given.frames is not None
        _check_length(len(given.frames.root), given.frames.fps, model, max_frames, what)
        primer = _from_frames(given.frames, model, what)
        name = "upload.frames"
    _check_length(int(primer.features.shape[0]), model.config.fps, model, max_frames, what)
    if not bool(torch.isfinite(primer.features).all()):
        raise ApiError(422, f"{what} holds values that are not finite")
    if max(float(primer.features.abs().max()), float(primer.end_xz.abs().max())) > MAX_VALUE:
        raise ApiError(422, f"{what} holds positions beyond {MAX_VALUE:g} (the model's units)")
    return primer, name


def _check_length(n: int, fps: float, model: TediModel, max_frames: int, what: str) -> None:
    """413 if n frames at `fps` are more than max_frames at the model's fps (Motion.resample's
    length, computed before any resampling)."""
    rate = model.config.fps
    span = (n - 1) * rate / fps  # frames after the first at the model's rate; inf at tiny fps
    if not math.isfinite(span) or span + 1 > max_frames:
        raise ApiError(
            413,
            f"{what} has {n} frames at {fps:g} fps: more than the limit of {max_frames} at "
            f"{rate:g} fps",
            limit_frames=max_frames,
        )
    m = n if math.isclose(fps, rate, rel_tol=1e-6) else math.floor(span + 1e-6) + 1
    if m > max_frames:
        raise ApiError(
            413,
            f"{what} has {m} frames at {rate:g} fps, the limit is {max_frames}",
            limit_frames=max_frames,
        )


def _from_frames(frames: FramesInput, model: TediModel, what: str) -> Primer:
    skel = model.skeleton
    n = len(frames.root)
    if len(frames.rotations) != n:
        raise ApiError(
            422, f"{what}: {n} root positions but {len(frames.rotations)} rotation frames"
        )
    bad = [i for i, r in enumerate(frames.rotations) if len(r) != skel.num_joints]
    if bad:
        raise ApiError(
            422,
            f"{what}: frame {bad[0]} has {len(frames.rotations[bad[0]])} rotations, the model's "
            f"skeleton has {skel.num_joints} joints (GET /skeleton)",
        )
    quats = torch.tensor(frames.rotations, dtype=torch.float64)  # (N, J, 4)
    norms = quats.norm(dim=-1)
    if bool((norms < 1e-6).any()):
        raise ApiError(422, f"{what}: a rotation quaternion has zero length")
    rotations = quat_to_matrix(quats / norms[..., None])
    root = torch.tensor(frames.root, dtype=torch.float64)
    motion = Motion(skel, rotations, root, frames.fps).resample(model.config.fps)
    return primer_from_motion(motion)
