"""Request and response bodies of the REST API (they make the OpenAPI schema)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from tedi_core.model.advice import MAX_GUIDANCE

Finite = Annotated[float, Field(allow_inf_nan=False)]
# World positions in the model's units (cm for the bundled model), 10 km either way: finite is
# not enough, a path from -1e308 to 1e308 moves by inf per frame and poisons the buffer.
Position = Annotated[float, Field(allow_inf_nan=False, ge=-1e6, le=1e6)]
QuatPart = Annotated[float, Field(allow_inf_nan=False, ge=-1e6, le=1e6)]  # normalised later
Seq = Annotated[int, Field(gt=-(2**53), lt=2**53)]  # a session frame number
Guidance = Annotated[float, Field(ge=0, le=MAX_GUIDANCE, allow_inf_nan=False)]  # CFG scale w
LabelName = Annotated[str, Field(max_length=200)]  # an action or style name ("": no label)


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Problem(BaseModel):
    where: str = Field(description="the field at fault, dotted: body.xz.0.1")
    problem: str


class ErrorOut(BaseModel):
    """Every error's body (errors.py); some statuses add the fields below."""

    error: str = Field(description="short code of the status: not_found, conflict, ...")
    message: str = Field(description="a sentence for humans")
    earliest_frame: int | None = Field(None, description="409: the first seq accepted")
    limit_bytes: int | None = Field(None, description="413: the request body limit")
    limit_frames: int | None = Field(None, description="413: the primer or guide frame limit")
    problems: list[Problem] | None = Field(None, description="422: every schema error")


class FramesInput(Strict):
    """Motion as frames, in the stream's own frame format (docs/protocol.md)."""

    fps: Annotated[float, Field(gt=0, le=1000, allow_inf_nan=False)]
    root: list[tuple[Position, Position, Position]] = Field(
        min_length=1, description="per frame, the root joint's world position (x, y, z)"
    )
    rotations: list[list[tuple[QuatPart, QuatPart, QuatPart, QuatPart]]] = Field(
        min_length=1,
        description="per frame, every joint's local rotation as a quaternion (w, x, y, z)",
    )


class MotionInput(Strict):
    """A clip given one way: a bundled clip's name, BVH text, or frames."""

    clip: str | None = Field(None, description="name of a clip listed by GET /clips")
    bvh: str | None = Field(None, description="BVH text of the model's skeleton, any fps")
    frames: FramesInput | None = None

    @model_validator(mode="after")
    def _one_source(self) -> MotionInput:
        given = [n for n in ("clip", "bvh", "frames") if getattr(self, n) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of clip, bvh or frames (got {given or 'none'})")
        return self


class CreateSession(Strict):
    seed: int | None = Field(None, ge=0, lt=2**63, description="random seed; unset: drawn")
    frames_per_step: int | Literal["auto"] = Field(
        1,
        description='frames per forward pass (as trained: 1, 2, 4), or "auto": the smallest '
        "that the server's capacity still streams in real time (429 when none does)",
    )
    fps: Finite | None = Field(None, description="must be the model's fps when given")
    primer: MotionInput | None = Field(None, description="the clip the stream continues")
    snapshot: dict[str, Any] | None = Field(
        None, description="a GET /sessions/{id}/snapshot body: continue that stream exactly"
    )
    action: LabelName | None = Field(None, description="action label (GET /labels); unset: none")
    style: LabelName | None = Field(None, description="style label (GET /labels); unset: none")
    guidance: Guidance | None = Field(
        None, description="classifier-free guidance scale; unset: GET /labels' default"
    )


class SessionCreated(BaseModel):
    id: str
    token: str = Field(description="secret: send as 'Authorization: Bearer <token>' or ?token=")
    seed: int
    fps: float
    frames_per_step: int
    next_seq: int = Field(description="seq of the first frame a new client will receive")
    stream: str = Field(description="WebSocket path of the frame stream")


class PrimerSet(BaseModel):
    starts_at: int = Field(description="seq of the first frame that continues the new primer")
    primer_frames: int
    guides_cancelled: int = Field(description="guides dropped with the old stream")


class GuideInput(MotionInput):
    frame: Seq = Field(description="session seq at which the guide's first frame plays")
    turn: bool = Field(False, description="turn the clip about the vertical axis first")
    heading: Finite = Field(0.0, description="radians, counter-clockwise from above (with turn)")


class GuideOut(BaseModel):
    id: int
    name: str
    start: int = Field(description="seq of the guide's first frame")
    last: int = Field(description="seq of the guide's last frame")
    state: Literal["scheduled", "playing", "done", "cancelled"]


class TrajectoryInput(Strict):
    start: Seq = Field(description="session seq of xz[0]")
    xz: list[tuple[Position, Position]] = Field(min_length=1, description="root ground positions")
    height: list[Position] | None = Field(None, description="root heights, one per xz")


class TrajectoryOut(BaseModel):
    start: int
    last: int


class LabelsOut(BaseModel):
    """GET /labels: what the loaded model knows."""

    conditioned: bool = Field(description="false: the model takes no labels (PUT labels: 409)")
    actions: list[str]
    styles: list[str]
    guidance: float = Field(description="the default classifier-free guidance scale")


class LabelsInput(Strict):
    """PUT /sessions/{id}/labels: omitted action or style keep the one in force, null clears."""

    action: LabelName | None = Field(None, description="omitted: kept; null or '': no label")
    style: LabelName | None = Field(None, description="omitted: kept; null or '': no label")
    guidance: Guidance | None = Field(None, description="new guidance scale, in force at once")
    frame: Seq | None = Field(
        None,
        description="seq from which the labels are in force; unset: at once (quick) or the "
        "next frame pushed (planned); a frame already generated is moved to the earliest",
    )
    transition: Literal["quick", "planned"] = Field(
        "quick",
        description="quick: relabel the buffer at once and pace the root at the action's real "
        "speed; planned: the change enters at the buffer's noisy end, planned over K frames",
    )


class Labels(BaseModel):
    action: str | None
    style: str | None


class LabelChange(Labels):
    frame: int = Field(description="seq of the first frame carrying these labels")


class LabelsSet(Labels):
    frame: int = Field(description="seq from which the labels (and guidance) are fully in force")
    planned_from: int = Field(description="first seq that may differ: frame - K + 1, or later")
    guidance: float
    transition: Literal["quick", "planned"] = "planned"
    pace: float | None = Field(
        None, description="quick: the root's paced ground speed (units/s); null: the model's"
    )


Vector = tuple[Finite, Finite]


class RigInput(Strict):
    rig: dict[str, Any] = Field(
        description="names, parents (-1 for a top joint), offsets (x, y, z in the rig's units), "
        "rest (optional: bind local rotations, w x y z) and root (optional: the joint whose "
        "world position frames carry; default the one the model's root maps to)"
    )
    map: str | dict[str, str] | None = Field(
        None,
        description="model joint -> rig joint: a built-in map's name (mixamo, vrm, ue5) or an "
        "object; null: the built-in map naming most of the rig's joints",
    )


class RigSet(BaseModel):
    joints: int = Field(description="joints frames on this rig list (the rig's own order)")
    mapped: dict[str, str] = Field(description="model joint -> rig joint, as used")
    root: str = Field(description="the rig joint whose world position frames carry")
    scale: float = Field(description="root path scale: the rig's leg length over the model's")


class ControlInput(Strict):
    """PUT /sessions/{id}/control, and the WebSocket's "control" message without its type."""

    velocity: Vector | None = Field(
        None, description="wanted root ground velocity [x, z], units/s; null: the model's"
    )
    facing: Vector | None = Field(
        None, description="direction [x, z] the body faces; null: where it goes"
    )


Pair = Annotated[list[float], Field(min_length=2, max_length=2)]  # [x, z] in a response


class ControlSet(BaseModel):
    frame: int = Field(description="seq of the first frame that answers the command")
    velocity: Pair | None
    facing: Pair | None
    action: str | None = Field(
        None, description="the action in force from frame: the gait the speed picked, or yours"
    )
    ramp_frames: int = Field(0, description="frames from frame until the command is reached")


class ControlSuperseded(BaseModel):
    """PUT /sessions/{id}/control (202): the command came within 1/TEDI_CONTROL_RATE s of the
    previous one and, while it waited for its slot, a newer command (REST or WebSocket)
    replaced it: it was never applied (the newest wins)."""

    superseded: Literal[True] = True
    velocity: Pair | None = Field(description="as asked")
    facing: Pair | None = Field(description="as asked")


class ControlStatus(BaseModel):
    velocity: Pair | None
    facing: Pair | None
    frame: int = Field(description="seq from which it answers")


class ControlInfo(BaseModel):
    """GET /control: what a live command takes on this server's model."""

    max_speed: float = Field(description="the fastest velocity accepted, units/s")
    gaits: dict[str, float] = Field(
        description="real median ground speed of each gait, units/s (empty: no speed table)"
    )
    size: float = Field(description="the skeleton's size (about a leg), units")
    fps: float


class SessionStatus(BaseModel):
    id: str
    seed: int
    fps: float
    frames_per_step: int
    next_seq: int = Field(description="seq of the next frame the engine generates")
    oldest_seq: int = Field(description="oldest seq still kept for reconnecting clients")
    earliest_schedulable: int = Field(description="first seq a guide or trajectory can reach")
    clients: int
    lookahead: int = Field(description="frames generated ahead of the leading client")
    guides: list[GuideOut]
    trajectory: TrajectoryOut | None
    primer: str | None
    idle_s: float
    labels: Labels | None = Field(None, description="in force at next_seq; null: no labels")
    control: ControlStatus | None = Field(None, description="the live command; null: none")
    planned: list[LabelChange] = Field(
        default_factory=list, description="later frames where the labels change"
    )
    guidance: float | None = Field(None, description="the scale; null: the model has no labels")


class JointOut(BaseModel):
    name: str
    parent: int
    offset: tuple[float, float, float]


class SkeletonOut(BaseModel):
    joints: list[JointOut]
    root: int = Field(description="joint whose world position frames carry as 'root'")
    fps: float
    frames_per_step: list[int]
    contacts: list[str]
    units: Literal["cm", "m"] = Field(
        description="of offsets, root and positions: the skeleton's (a stream may ask units=m)"
    )
    up: Literal["y"] = "y"
    forward: Literal["z"] = Field("z", description="+Z: the way a heading of 0 faces")
    handedness: Literal["right"] = "right"
    quaternion_order: Literal["wxyz"] = Field(
        "wxyz", description="of frames' rotations (a stream may ask quaternion=xyzw)"
    )
    model_hash: str = Field(description="digest of the weights and skeleton, as in the hello")
    pose: list[tuple[float, float, float, float]] = Field(
        description="a natural standing pose, each joint's local rotation (w, x, y, z): the "
        "data's mean; retargeting takes each bone's twist from it"
    )
    rigs: list[str] = Field(
        description="the built-in rigs a stream may ask with ?rig= (besides 'session')"
    )


class ClipOut(BaseModel):
    name: str
    frames: int
    seconds: float
    source: Literal["bundled", "clips_dir"]


class Health(BaseModel):
    status: Literal["ok", "degraded", "draining", "full"] = Field(
        description="ok; degraded: the engine thread died; draining: handing its sessions to "
        "another replica; full (GET /readyz only): no room for one more session"
    )
    sessions: int
    model_step: int
    device: str
    backend: str = Field(description="what runs the network: onnx or torch (TEDI_BACKEND)")
    precision: str = Field(description="float32 or bfloat16 (TEDI_PRECISION)")
    capacity: dict[str, int] = Field(
        description="per frames per step: unlabelled sessions this machine streams in real time "
        "alone (a labelled session with guidance takes twice the network's work); empty "
        "before calibration or with TEDI_CAPACITY_BUDGET=0"
    )
    headroom: float | None = Field(
        description="share of the capacity still free with the live sessions (null: not calibrated)"
    )


# -- admin (drain.py) -----------------------------------------------------------------------
class DrainRequest(Strict):
    to: str = Field(
        pattern=r"^https?://[^/\s]+$",
        description="base URL of the replica that takes this one's sessions, as this replica "
        "reaches it (http://replica-b:8000)",
    )


class MoveFailure(BaseModel):
    id: str
    error: str


class DrainReport(BaseModel):
    to: str
    moved: list[str] = Field(description="ids now served by the other replica")
    failed: list[MoveFailure] = Field(description="sessions left here, with the reason")


class AdoptSession(Strict):
    id: str = Field(pattern=r"^[a-z0-9-]{1,64}$", description="the session's id, kept")
    token: str = Field(min_length=16, max_length=128, description="the session's token, kept")
    snapshot: dict[str, Any] = Field(description="GET /sessions/{id}/snapshot?history=true")
