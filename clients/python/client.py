"""The asynchronous client: a server's REST API, and each session's frames.

    async with AsyncClient("http://127.0.0.1:8000") as client:
        session = await client.create_session(seed=42, primer=Clip.file("walk.bvh"))
        guide = await session.add_guide(Clip.named("wave"), frame=150)  # guide.frames: 150..
        switch = await session.set_labels(action="run")  # switch.frame: run from there on
        command = await session.steer((250.0, 0.0))  # command.frame: 250 units/s along +x
        async for frame in session.frames(pace="fast", count=300):
            print(frame.seq, frame.root)
        await session.delete()

Every error answer of the server raises its ApiError subclass (errors.py); a request that gets
no answer raises ServerUnreachable.
"""

from __future__ import annotations

import math
import os
import weakref
from collections.abc import Mapping, Sequence
from types import TracebackType
from typing import Any
from urllib.parse import quote

import httpx

from tedi_client.errors import ServerUnreachable, api_error
from tedi_client.frames import Frame, WireFormat
from tedi_client.inputs import (
    KEEP,
    TRANSITIONS,
    Clip,
    GroundVector,
    LabelArg,
    Trajectory,
    Transition,
    control_body,
)
from tedi_client.recording import write_recording
from tedi_client.records import (
    ClipInfo,
    ControlInfo,
    ControlSet,
    Guide,
    LabelSet,
    ModelLabels,
    PrimerSet,
    SessionInfo,
    SessionStatus,
    Skeleton,
    TrajectorySpan,
)
from tedi_client.retarget import TargetRig, retarget_for
from tedi_client.rigs import rig_to_json
from tedi_client.stream import FrameStream, Pace, StreamOptions

DEFAULT_URL = "http://127.0.0.1:8000"


class AsyncClient:
    """One server. `api_key` is sent where the server needs one (creating sessions)."""

    def __init__(
        self, url: str = DEFAULT_URL, *, api_key: str | None = None, timeout_s: float = 30.0
    ) -> None:
        if not url.startswith(("http://", "https://")):
            raise ValueError(f"the server URL must start with http:// or https://, got {url!r}")
        self.url = url.rstrip("/")
        self.api_key = api_key
        self.timeout_s = timeout_s
        self._http = httpx.AsyncClient(base_url=self.url, timeout=timeout_s)
        self._skeleton: Skeleton | None = None
        self._streams: weakref.WeakSet[FrameStream] = weakref.WeakSet()  # open, for aclose()

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        """Close every frame stream still open, then the HTTP connections."""
        for stream in list(self._streams):
            await stream.aclose()
        await self._http.aclose()

    async def request(
        self,
        method: str,
        path: str,
        *,
        token: str | None = None,
        body: dict[str, Any] | None = None,
        api_key: bool = False,
    ) -> Any:
        """The JSON answer of one call (None for 204); errors raise (see the module doc)."""
        headers = {}
        if token is not None:
            headers["Authorization"] = f"Bearer {token}"
        if api_key and self.api_key is not None:
            headers["X-API-Key"] = self.api_key
        try:
            r = await self._http.request(method, path, json=body, headers=headers)
        except httpx.TransportError as err:  # refused, reset, timed out, ...
            raise ServerUnreachable(
                f"{method} {self.url}{path}: {type(err).__name__}: {err}"
            ) from err
        if r.status_code >= 400:
            raise api_error(r.status_code, r.text, r.headers.get("retry-after"))
        return r.json() if r.status_code != 204 and r.content else None

    # -- the model ------------------------------------------------------------------------------
    async def skeleton(self) -> Skeleton:
        """GET /skeleton (asked once: a server's model does not change)."""
        if self._skeleton is None:
            self._skeleton = Skeleton.from_json(await self.request("GET", "/skeleton"))
        return self._skeleton

    async def clips(self) -> list[ClipInfo]:
        return [ClipInfo.from_json(c) for c in await self.request("GET", "/clips")]

    async def health(self) -> dict[str, Any]:
        return dict(await self.request("GET", "/healthz"))

    async def labels(self) -> ModelLabels:
        """GET /labels: the action and style names the model knows, and its default guidance."""
        return ModelLabels.from_json(await self.request("GET", "/labels"))

    async def control_info(self) -> ControlInfo:
        """GET /control: the fastest command the model takes, and its gaits' real speeds."""
        return ControlInfo.from_json(await self.request("GET", "/control"))

    # -- sessions -------------------------------------------------------------------------------
    async def create_session(
        self,
        *,
        seed: int | None = None,
        frames_per_step: int = 1,
        primer: Clip | None = None,
        action: str | None = None,
        style: str | None = None,
        guidance: float | None = None,
    ) -> AsyncSession:
        """A new session: from `primer` if given, with a drawn seed unless one is given.

        `action`, `style` (names from labels()) and `guidance` need a conditioned model
        (Conflict otherwise); unknown names raise Invalid, whose message lists the known ones.
        """
        body: dict[str, Any] = {"frames_per_step": frames_per_step}
        optional = {"seed": seed, "action": action, "style": style, "guidance": guidance}
        body.update({k: v for k, v in optional.items() if v is not None})
        if primer is not None:
            body["primer"] = primer.body
        return self._created(await self.request("POST", "/sessions", body=body, api_key=True))

    async def restore_session(self, snapshot: dict[str, Any]) -> AsyncSession:
        """A new session that continues a snapshot's stream exactly (docs/protocol.md 6)."""
        body = {"snapshot": snapshot}
        return self._created(await self.request("POST", "/sessions", body=body, api_key=True))

    def session(self, session_id: str, token: str) -> AsyncSession:
        """An existing session, known by its id and token."""
        return AsyncSession(self, session_id, token)

    def stream(
        self,
        path: str,
        token: str,
        options: StreamOptions,
        resume: int | None = None,
        count: int | None = None,
    ) -> FrameStream:
        """The frames of the session at `path` (/sessions/{id}); aclose() closes it too."""
        ws_url = "ws" + self.url.removeprefix("http") + path + "/stream"
        stream = FrameStream(ws_url, token, options, resume=resume, count=count)
        self._streams.add(stream)
        return stream

    def _created(self, data: dict[str, Any]) -> AsyncSession:
        return AsyncSession(self, str(data["id"]), str(data["token"]), SessionInfo.from_json(data))


class AsyncSession:
    """One session of a server: steer it over REST, read its frames over a WebSocket."""

    def __init__(
        self, client: AsyncClient, session_id: str, token: str, info: SessionInfo | None = None
    ) -> None:
        self.client = client
        self.id = session_id
        self.token = token
        self.info = info  # what it was created with; None for a session attached by id
        self.path = f"/sessions/{quote(session_id, safe='')}"

    def __repr__(self) -> str:  # never the token
        return f"{type(self).__name__}(id={self.id!r}, url={self.client.url!r})"

    async def _call(self, method: str, suffix: str = "", body: dict[str, Any] | None = None) -> Any:
        return await self.client.request(method, self.path + suffix, token=self.token, body=body)

    async def status(self) -> SessionStatus:
        return SessionStatus.from_json(await self._call("GET"))

    async def delete(self) -> None:
        """End the session; its watchers get the frames already made, then the stream ends."""
        await self._call("DELETE")

    async def snapshot(self) -> dict[str, Any]:
        """The session's complete state, for AsyncClient.restore_session (about 170 kB)."""
        return dict(await self._call("GET", "/snapshot"))

    async def set_primer(self, clip: Clip) -> PrimerSet:
        """Continue from `clip` at the next frame not yet made; pending guides are cancelled."""
        return PrimerSet.from_json(await self._call("PUT", "/primer", clip.body))

    async def add_guide(
        self, clip: Clip, frame: int, *, turn: bool = False, heading: float = 0.0
    ) -> Guide:
        """Play `clip` from session frame `frame` on; Conflict (409) says the earliest frame.

        With `turn`, the clip is first turned by `heading` radians about the vertical axis
        (counter-clockwise seen from above).
        """
        if not math.isfinite(heading):
            raise ValueError(f"heading must be a finite number of radians, got {heading}")
        body = {**clip.body, "frame": frame, "turn": turn, "heading": heading}
        return Guide.from_json(await self._call("POST", "/guides", body))

    async def guides(self) -> list[Guide]:
        """Every guide of the session, done and cancelled ones included."""
        return [Guide.from_json(g) for g in await self._call("GET", "/guides")]

    async def cancel_guide(self, guide_id: int) -> Guide:
        return Guide.from_json(await self._call("DELETE", f"/guides/{int(guide_id)}"))

    async def set_trajectory(self, trajectory: Trajectory) -> TrajectorySpan:
        """Steer the root along `trajectory`; Conflict (409) says the earliest frame."""
        return TrajectorySpan.from_json(await self._call("POST", "/trajectory", trajectory.body()))

    async def set_labels(
        self,
        *,
        action: LabelArg = KEEP,
        style: LabelArg = KEEP,
        guidance: float | None = None,
        frame: int | None = None,
        transition: Transition = "quick",
    ) -> LabelSet:
        """Switch the action and/or style (KEEP: as in force at that frame; None: no label)
        from session frame `frame` on, and/or set the guidance scale (at once). `transition`
        "quick": the buffer is relabelled from `frame` (None: at once) and the root paced at
        the new action's real speed; "planned": the change enters the buffer at `frame`
        (None: the next frame it takes in) and is planned over K frames. A frame already
        generated is moved to the earliest one that can change.

        LabelSet.frame: the first frame fully under the new labels. Conflict (409): the model
        takes no labels; Invalid (422): an unknown name, a guidance outside [0, 10].
        """
        body: dict[str, Any] = {}
        if action is not KEEP:
            body["action"] = action
        if style is not KEEP:
            body["style"] = style
        if guidance is not None:
            if not math.isfinite(guidance):
                raise ValueError(f"guidance must be a finite number, got {guidance}")
            body["guidance"] = guidance
        if frame is not None:
            body["frame"] = int(frame)
        if transition not in TRANSITIONS:
            raise ValueError(f"transition must be one of {TRANSITIONS}, got {transition!r}")
        if action is not KEEP or style is not KEEP:
            body["transition"] = transition
        return LabelSet.from_json(await self._call("PUT", "/labels", body))

    async def steer(
        self, velocity: GroundVector | None, facing: GroundVector | None = None
    ) -> ControlSet:
        """Command the root's ground velocity [x, z] (units/s, the world XZ plane) and the
        direction [x, z] the body faces (None: where it goes); both None hands the motion back
        to the model. For 30 commands a second, FrameStream.steer sends them on the stream.

        ControlSet.frame: the first frame that answers; None with `superseded` when a newer
        command replaced this one before it was applied (more than the server's
        TEDI_CONTROL_RATE a second: the newest wins). Invalid (422): a speed over the limit
        (the message says it; AsyncClient.control_info too); ValueError: not two finite numbers.
        """
        return ControlSet.from_json(
            await self._call("PUT", "/control", control_body(velocity, facing))
        )

    def frames(
        self,
        *,
        pace: Pace = "realtime",
        positions: bool = False,
        format: WireFormat = "msgpack",
        resume: int | None = None,
        count: int | None = None,
        max_retries: int = 5,
        retry_delay_s: float = 0.25,
        rig: str | None = None,
    ) -> FrameStream:
        """The session's frames, resumed across dropped connections (stream.py).

        resume: the last seq already seen, to start at the one after; count: stop after that
        many frames (None: until the session ends); rig: frames retargeted by the server onto
        a built-in rig ("vrm", "mixamo", "ue5") or the uploaded one ("session", upload_rig).
        """
        options = StreamOptions(
            pace, positions, format, max_retries, retry_delay_s, self.client.timeout_s, rig=rig
        )
        return self.client.stream(self.path, self.token, options, resume=resume, count=count)

    async def record(
        self,
        path: str | os.PathLike[str],
        count: int,
        *,
        pace: Pace = "fast",
        rig: str | TargetRig | None = None,
        names: Mapping[str, str] | None = None,
    ) -> Sequence[Frame]:
        """Read `count` frames and write them to `path`, a binary glTF file if it ends with
        .glb, else a BVH file (recording.py); returns the frames (on the model's skeleton).

        rig: write the file on a built-in rig ("vrm", "mixamo", "ue5") or a loaded one
        (tedi_client.rigs.load_rig), retargeted here (retarget.py); names: its joint map.
        """
        skeleton = await self.client.skeleton()
        retarget = None if rig is None else retarget_for(skeleton, rig, names)
        async with self.frames(pace=pace, count=count) as stream:
            frames = [frame async for frame in stream]
        write_recording(path, skeleton, frames, retarget)
        return frames

    async def upload_rig(
        self, rig: TargetRig, names: str | Mapping[str, str] | None = None
    ) -> dict[str, Any]:
        """PUT /sessions/{id}/rig: streams with rig="session" come on `rig` from now on.

        names: a built-in map's name, {model joint: rig joint}, or None (the built-in map
        naming most of the rig's joints). Returns what the server uses: joints, mapped, root,
        scale.
        """
        body = {
            "rig": rig_to_json(rig),
            "map": names if isinstance(names, str | None) else dict(names),
        }
        return dict(await self._call("PUT", "/rig", body))
