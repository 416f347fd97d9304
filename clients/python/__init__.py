"""TEDi Stream Python client: sessions over REST, frames over a WebSocket, BVH/glTF recording.

Needs numpy, httpx, websockets, msgpack, pygltflib and python-osc (and tqdm for the CLI), no
torch: it is its own distribution, `pip install ./clients/python` (tedi-stream-client). The
protocol is docs/protocol.md. Retargeting onto your rig: retarget.py and rigs.py; VMC: vmc.py.

    from tedi_client import Client, Clip, load_rig

    with Client("http://127.0.0.1:8000") as client:
        session = client.create_session(seed=42)
        session.add_guide(Clip.file("wave.bvh"), frame=150)
        session.set_labels(action="run")  # a conditioned model's (client.labels() lists them)
        session.steer((120.0, 0.0))  # walk along +x at 120 units/s (None: the model's own)
        for frame in session.frames(count=300):  # Frame: seq, t, root, rotations, contacts
            ...
        session.record("walk.bvh", count=300)
        session.record("walk.glb", count=300)  # binary glTF instead (by the suffix)
        session.record("mine.glb", count=300, rig=load_rig("character.glb"))  # on your rig
        for frame in session.frames(count=300, rig="vrm"):  # retargeted by the server
            ...
        session.delete()

`AsyncClient` and `AsyncSession` are the same API for asyncio (`async for frame in
session.frames()`). The command line tool is `tedi-client` (cli.py).

A `.glb` recording (gltf.py, with pygltflib) is glTF 2.0 in metres (the skeleton's units, or
centimetres when the server does not state them, times 0.01), Y up: a node per joint at its
rest offset, a skin whose inverse bind matrices undo the rest pose, a tiny marker mesh using
the skin (importers build an armature only for a used skin), and one animation, keyframe k at
k / fps, LINEAR: per joint rotations as glTF quaternions (x, y, z, w) and the root joint's
translation in its parent's frame (the BVH writer's carrier handling, bvh.py).
"""

from tedi_client.bvh import format_bvh, write_bvh
from tedi_client.client import DEFAULT_URL, AsyncClient, AsyncSession
from tedi_client.errors import (
    ApiError,
    AtCapacity,
    Conflict,
    Forbidden,
    Invalid,
    NotFound,
    ServerUnreachable,
    StreamClosed,
    StreamError,
    StreamLost,
    TediError,
    TooLarge,
    Unauthorized,
)
from tedi_client.frames import ErrorMessage, Frame, Hello
from tedi_client.gltf import format_glb, write_glb
from tedi_client.inputs import KEEP, Clip, Trajectory
from tedi_client.recording import write_recording
from tedi_client.records import (
    ClipInfo,
    ControlInfo,
    ControlSet,
    ControlState,
    Guide,
    LabelChange,
    Labels,
    LabelSet,
    ModelLabels,
    PrimerSet,
    SessionInfo,
    SessionStatus,
    Skeleton,
    TrajectorySpan,
)
from tedi_client.retarget import BUILTIN_MAPS, Retarget, TargetRig, read_name_map, retarget_for
from tedi_client.rigs import load_rig, rig_from_json, rig_to_json
from tedi_client.stream import FrameStream, StreamOptions
from tedi_client.sync import Client, FrameIterator, Session

__all__ = [
    "BUILTIN_MAPS",
    "DEFAULT_URL",
    "KEEP",
    "ApiError",
    "AsyncClient",
    "AsyncSession",
    "AtCapacity",
    "Client",
    "Clip",
    "ClipInfo",
    "Conflict",
    "ControlInfo",
    "ControlSet",
    "ControlState",
    "ErrorMessage",
    "Forbidden",
    "Frame",
    "FrameIterator",
    "FrameStream",
    "Guide",
    "Hello",
    "Invalid",
    "LabelChange",
    "LabelSet",
    "Labels",
    "ModelLabels",
    "NotFound",
    "PrimerSet",
    "Retarget",
    "ServerUnreachable",
    "Session",
    "SessionInfo",
    "SessionStatus",
    "Skeleton",
    "StreamClosed",
    "StreamError",
    "StreamLost",
    "StreamOptions",
    "TargetRig",
    "TediError",
    "TooLarge",
    "Trajectory",
    "TrajectorySpan",
    "Unauthorized",
    "format_bvh",
    "format_glb",
    "load_rig",
    "read_name_map",
    "retarget_for",
    "rig_from_json",
    "rig_to_json",
    "write_bvh",
    "write_glb",
    "write_recording",
]
