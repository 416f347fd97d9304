"""A session's frames relayed to a VMC receiver (VSeeFace, VirtualMotionCapture, Warudo, ...).

The VMC protocol (protocol.vmc.info) is OSC over UDP: a performer sends, the avatar's app (the
marionette) listens, on port 39539 unless set otherwise. Every frame becomes one OSC bundle:

    /VMC/Ext/Root/Pos  "root" px py pz qx qy qz qw   the avatar's root: the ground point under
                                                     the hips, (x, 0, z), no rotation
    /VMC/Ext/Bone/Pos  name px py pz qx qy qz qw     one per bone of the VRM humanoid
    /VMC/Ext/OK        1                             the avatar is loaded
    /VMC/Ext/T         seconds                       stream time since the first frame relayed

The bones are the VRM normalized humanoid's (retarget.retarget_for(skeleton, "vrm")): a T-pose
whose rest rotations are all the identity, so a bone's rotation is its local rotation as a VRM
avatar's normalized bones take it. A bone's position is its rest offset from its parent, except
Hips': the root's height over the Root/Pos ground point, so that Root/Pos and Hips together put
the hips where the stream's root is (receivers that ignore Root/Pos still get the hips'
height). Names are Unity's HumanBodyBones, VRM's camelCase names with the first letter upper
("leftUpperArm" -> "LeftUpperArm").

Axes: the stream is right-handed, Y up, +Z forward, in the skeleton's units; VMC is Unity's
left-handed frame, Y up, +Z forward, in metres. Mirroring x maps one onto the other:

    position   (x, y, z)     -> (-x, y, z)
    rotation   (w, x, y, z)  -> (w, x, -y, -z), sent in VMC's order (qx, qy, qz, qw)

since the mirror M = diag(-1, 1, 1) turns a rotation R into M R M, the same angle about the
mirrored axis M a, turning the other way (a mirror flips handedness): the quaternion's vector
part sin(θ/2) a becomes -sin(θ/2) M a.
"""

from __future__ import annotations

from collections.abc import AsyncIterable

import numpy as np
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.udp_client import UDPClient

from tedi_client.frames import Frame
from tedi_client.gltf import DEFAULT_UNITS, METRES_PER_UNIT
from tedi_client.records import Skeleton
from tedi_client.retarget import Retarget, quat_normalize, retarget_for

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 39539  # the marionette's port in VMC's own apps and most receivers

ROOT_POS = "/VMC/Ext/Root/Pos"
BONE_POS = "/VMC/Ext/Bone/Pos"
OK = "/VMC/Ext/OK"
TIME = "/VMC/Ext/T"


def to_unity_position(p: np.ndarray) -> np.ndarray:
    """(..., 3) positions in the stream's right-handed frame -> Unity's left-handed one."""
    return np.asarray(p, dtype=np.float64) * np.array([-1.0, 1.0, 1.0])


def to_unity_rotation(q: np.ndarray) -> np.ndarray:
    """(..., 4) rotations (w, x, y, z) in the stream's frame -> (qx, qy, qz, qw) in Unity's."""
    q = np.asarray(q, dtype=np.float64)
    return np.stack([q[..., 1], -q[..., 2], -q[..., 3], q[..., 0]], axis=-1)


def humanoid_name(vrm_name: str) -> str:
    """A VRM humanoid bone name (camelCase) as Unity's HumanBodyBones names it (PascalCase)."""
    return vrm_name[:1].upper() + vrm_name[1:]


class VmcPoser:
    """Frames of the model's skeleton as VMC messages, through a retarget onto the VRM humanoid.

    `retarget` goes from the skeleton onto a rig with identity rest rotations whose joints have
    VRM's names and whose root (the hips) is the top of its hierarchy; `units` are the
    skeleton's (None: centimetres, the bundled models' units).
    """

    def __init__(self, retarget: Retarget, fps: float, units: str | None = None) -> None:
        target = retarget.target
        if target.parents[target.root] >= 0:
            raise ValueError("the VMC humanoid's hips must be the top of its hierarchy")
        units = units or DEFAULT_UNITS
        if units not in METRES_PER_UNIT:
            raise ValueError(f"units must be one of {sorted(METRES_PER_UNIT)}, got {units!r}")
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        self.retarget = retarget
        self.fps = fps
        self.scale = METRES_PER_UNIT[units]  # metres per unit of the skeleton
        self.bones = tuple(humanoid_name(n) for n in target.names)  # in the rig's order
        self._offsets = to_unity_position(np.asarray(target.offsets) * self.scale)  # (Jt, 3)

    @classmethod
    def for_skeleton(cls, skeleton: Skeleton) -> VmcPoser:
        """The poser of the server's skeleton (GET /skeleton) onto the built-in VRM rig;
        ValueError if the skeleton lacks joints that rig needs."""
        return cls(retarget_for(skeleton, "vrm"), skeleton.fps, skeleton.units)

    def messages(self, frame: Frame, t: float) -> list[OscMessage]:
        """The messages of one frame, in bundle order; `t` is the /VMC/Ext/T time (seconds)."""
        root, local = self.retarget.apply(frame.root[None], frame.rotations[None])
        root_m = root[0] * self.scale  # (3,) the hips' world position, metres
        ground = np.array([root_m[0], 0.0, root_m[2]])
        positions = self._offsets.copy()  # (Jt, 3)
        positions[self.retarget.target.root] = to_unity_position(root_m - ground)
        rotations = to_unity_rotation(quat_normalize(local[0]))  # (Jt, 4) qx, qy, qz, qw
        out = [_message(ROOT_POS, "root", *to_unity_position(ground).tolist(), 0.0, 0.0, 0.0, 1.0)]
        out += [
            _message(BONE_POS, name, *p, *q)
            for name, p, q in zip(self.bones, positions.tolist(), rotations.tolist(), strict=True)
        ]
        out += [_message(OK, 1), _message(TIME, float(t))]
        return out

    def bundle(self, frame: Frame, t: float) -> OscBundle:
        """One frame's messages as one bundle, to be applied at once (no time tag)."""
        builder = OscBundleBuilder(IMMEDIATELY)
        for message in self.messages(frame, t):
            builder.add_content(message)
        return builder.build()


class VmcSender:
    """Sends each frame given to `host:port` as one bundle, timed from the first one sent.

    The time is stream time, (seq - first seq) / fps, not the clock: a receiver that
    interpolates on it sees the stream's own spacing whatever the network did to arrivals.
    OSError (from the socket) if `host` does not resolve.
    """

    def __init__(self, poser: VmcPoser, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT) -> None:
        self.poser = poser
        self.address = (host, port)
        self.sent = 0  # bundles so far
        self._client = UDPClient(host, port)
        self._first_seq: int | None = None

    def send(self, frame: Frame) -> None:
        if self._first_seq is None:
            self._first_seq = frame.seq
        t = (frame.seq - self._first_seq) / self.poser.fps
        self._client.send(self.poser.bundle(frame, t))
        self.sent += 1

    def close(self) -> None:
        self._client.close()


def _message(address: str, *args: str | int | float) -> OscMessage:
    """An OSC message; strings go as s, ints as i, floats as f (float32, as VMC sends)."""
    builder = OscMessageBuilder(address)
    for arg in args:
        builder.add_arg(arg)
    return builder.build()


async def relay(frames: AsyncIterable[Frame], sender: VmcSender) -> int:
    """Send every frame of `frames` as it arrives; the number sent.

    No clock of its own: a realtime stream (pace="realtime") arrives at the stream's rate, and
    frames that arrive together (after a reconnection) go out together, as they came.
    """
    count = 0
    async for frame in frames:
        sender.send(frame)
        count += 1
    return count
