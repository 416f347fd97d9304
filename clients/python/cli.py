"""tedi-client: record, watch and inspect the sessions of a TEDi Stream server.

    tedi-client record --seconds 20 --out walk.bvh --guide-clip wave@150 --fast
    tedi-client record --seconds 20 --out run.bvh --action run --style happy --guidance 2
    tedi-client watch --seconds 10
    tedi-client clips
    tedi-client labels
    tedi-client status SESSION_ID --token=TOKEN
    tedi-client switch SESSION_ID --token=TOKEN --action walk --frame 300
    tedi-client drive clients/python/examples/drive.json --out drive.bvh
    tedi-client vmc --session SESSION_ID --token=TOKEN --port 39539

Tokens may begin with "-": pass them as --token=TOKEN, which is how this tool prints them.

Exit status: 0 done; 2 an error of the server, the connection or the input files (and a
malformed command line, as argparse does); 130 interrupted (record and drive write what they
have).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from tedi_client.client import DEFAULT_URL
from tedi_client.errors import Conflict, TediError
from tedi_client.frames import ErrorMessage, Frame
from tedi_client.inputs import KEEP, Clip, Trajectory
from tedi_client.recording import write_recording
from tedi_client.records import ControlInfo, Skeleton
from tedi_client.retarget import (
    BUILTIN_MAPS,
    Retarget,
    TargetRig,
    guess_name_map,
    read_name_map,
    retarget_for,
)
from tedi_client.rigs import load_rig
from tedi_client.sync import Client, FrameIterator, Session
from tedi_client.vmc import DEFAULT_HOST, DEFAULT_PORT, VmcPoser, VmcSender

EXIT_ERROR = 2
EXIT_INTERRUPTED = 130


class InputError(Exception):
    """A local file given on the command line cannot be used."""


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command in ("watch", "drive", "vmc") and (args.session is None) != (args.token is None):
        parser.error(
            f"{args.command}: give both --session and --token, or neither for a new session"
        )
    try:
        with Client(args.url, api_key=args.api_key, timeout_s=args.timeout) as client:
            return int(args.run(client, args))
    except (TediError, InputError) as err:
        extra = ""
        if isinstance(err, Conflict) and err.earliest_frame is not None:
            extra = f" (earliest frame: {err.earliest_frame})"
        print(f"tedi-client: error: {err}{extra}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tedi-client",
        description="Record, watch and inspect the sessions of a TEDi Stream server "
        "(the protocol: docs/protocol.md).",
        epilog="exit status: 0 done, 2 server, connection or input error, 130 interrupted",
    )
    parser.add_argument("--url", default=DEFAULT_URL, help="server URL (default: %(default)s)")
    parser.add_argument(
        "--api-key",
        metavar="KEY",
        default=os.environ.get("TEDI_API_KEY"),
        help="X-API-Key for creating sessions, when the server needs one (default: $TEDI_API_KEY)",
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=30.0,
        metavar="SECONDS",
        help="seconds per request and per connection attempt (default: %(default)s)",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _record_parser(commands)
    _watch_parser(commands)
    clips = commands.add_parser("clips", help="list the clips the server offers by name")
    clips.add_argument("--json", action="store_true", help="print JSON")
    clips.set_defaults(run=_clips)
    status = commands.add_parser("status", help="print a session's status as JSON")
    status.add_argument("session", metavar="ID", help="session id")
    status.add_argument(
        "--token", required=True, help="the session's token (write --token=T: it may begin with -)"
    )
    status.set_defaults(run=_status)
    labels = commands.add_parser(
        "labels", help="list the action and style labels the server's model knows"
    )
    labels.add_argument("--json", action="store_true", help="print JSON")
    labels.set_defaults(run=_labels)
    _switch_parser(commands)
    _drive_parser(commands)
    _vmc_parser(commands)
    return parser


def _existing_session_options(p: argparse.ArgumentParser) -> None:
    """--session and --token: a session already running, instead of a new one."""
    p.add_argument("--session", metavar="ID", help="an existing session (default: a new one)")
    p.add_argument(
        "--token", help="the existing session's token (write --token=T: it may begin with -)"
    )


def _new_session_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, help="random seed of a new session (default: drawn)")
    p.add_argument(
        "--frames-per-step",
        type=int,
        default=1,
        metavar="S",
        help="frames per forward pass, one the model was trained for (default: %(default)s)",
    )
    p.add_argument(
        "--action", metavar="NAME", help="action label of a new session (`labels` lists them)"
    )
    p.add_argument("--style", metavar="NAME", help="style label of a new session")
    p.add_argument(
        "--guidance",
        type=float,
        metavar="W",
        help="classifier-free guidance scale of a new session, 0 to 10 (default: the model's)",
    )


def _record_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = commands.add_parser(
        "record",
        help="create a session, steer it, and record its frames to a BVH or glTF file",
        description="Create a session (optionally from a primer), schedule guides and a "
        "trajectory, record --seconds of frames to a BVH (or .glb) file of the model's "
        "skeleton or, with --rig, of another rig, then delete the session (unless --keep).",
    )
    p.add_argument(
        "--seconds",
        type=float,
        required=True,
        help="length of the recording in stream time (it takes as long, unless --fast)",
    )
    p.add_argument(
        "--out", required=True, metavar="FILE.bvh", help="BVH file to write (.glb: binary glTF)"
    )
    primer = p.add_mutually_exclusive_group()
    primer.add_argument("--primer", metavar="FILE", help="BVH file the stream continues")
    primer.add_argument("--primer-clip", metavar="NAME", help="server clip the stream continues")
    p.add_argument(
        "--guide",
        action="append",
        default=[],
        type=_at_frame,
        metavar="FILE@FRAME",
        help="play a BVH file from session frame FRAME on (repeatable)",
    )
    p.add_argument(
        "--guide-clip",
        action="append",
        default=[],
        type=_at_frame,
        metavar="NAME@FRAME",
        help="play a server clip from session frame FRAME on (repeatable)",
    )
    p.add_argument(
        "--trajectory",
        metavar="FILE.json",
        help='root path: {"start": n, "xz": [[x, z], ...], "height": [y, ...]} (height optional)',
    )
    _new_session_options(p)
    p.add_argument(
        "--fast", action="store_true", help="as fast as the server generates, not in real time"
    )
    p.add_argument("--keep", action="store_true", help="keep the session and print its token")
    _rig_options(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar and no notes")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(run=_record)


def _rig_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--rig",
        metavar="NAME|FILE",
        help="write the recording on another rig: a built-in one (mixamo, vrm, ue5: T-pose, "
        "identity binds) or your character's .glb, .gltf, .bvh or rig .json",
    )
    p.add_argument(
        "--rig-map",
        metavar="FILE.json",
        help='joint names {"model joint": "rig joint" or null} over the built-in map that '
        "fits the rig",
    )


def _retarget_of(args: argparse.Namespace, skeleton: Skeleton) -> Retarget | None:
    """The retarget --rig and --rig-map ask for (None: no --rig); InputError says what is
    wrong with them."""
    if args.rig is None:
        if args.rig_map is not None:
            raise InputError("--rig-map needs --rig")
        return None
    try:
        rig = args.rig if args.rig in BUILTIN_MAPS else load_rig(args.rig)
        names = None
        if args.rig_map is not None:
            names = read_name_map(args.rig_map, _base_map(skeleton, rig))
        return retarget_for(skeleton, rig, names)
    except OSError as err:
        raise InputError(f"cannot read {err.filename}: {err.strerror}") from err
    except ValueError as err:
        raise InputError(f"--rig: {err}") from err


def _base_map(skeleton: Skeleton, rig: str | TargetRig) -> dict[str, str]:
    """The map --rig-map overrides: the built-in rig's, or the built-in one that fits the
    loaded rig best (none: an empty map, which --rig-map then fills)."""
    if isinstance(rig, str):
        return BUILTIN_MAPS[rig]
    try:
        return guess_name_map(skeleton, rig)
    except ValueError:
        return {}


def _watch_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = commands.add_parser(
        "watch",
        help="print a stream's live frame rate and latency",
        description="Watch a session (--session and --token) or a new one, printing once a "
        "second the frames per second received and their latency: how late each frame arrived "
        "against the stream clock, where the earliest-arriving frame counts as on time.",
    )
    _existing_session_options(p)
    p.add_argument(
        "--seconds", type=float, help="stop after this much stream time (default: at Ctrl-C)"
    )
    p.add_argument("--fast", action="store_true", help="pace=fast instead of realtime")
    _new_session_options(p)
    p.add_argument("--json", action="store_true", help="print one JSON object per report")
    p.set_defaults(run=_watch)


def _switch_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = commands.add_parser(
        "switch",
        help="change a running session's action, style or guidance",
        description="Switch the labels of a session of a conditioned model. By default the "
        "switch is quick: the buffer is relabelled at once and the root paced at the new "
        "action's real speed; --planned makes the change reach the frame the buffer takes in "
        "next instead, planned over the K frames before. --frame N makes it fully in force "
        "from session frame N (a frame already generated is moved to the earliest one that "
        "can change). A label not given is kept; an empty one (--style '') clears it. Prints "
        "from which frame the change holds.",
    )
    p.add_argument("session", metavar="ID", help="session id")
    p.add_argument(
        "--token", required=True, help="the session's token (write --token=T: it may begin with -)"
    )
    p.add_argument("--action", metavar="NAME", help="the new action ('': no label)")
    p.add_argument("--style", metavar="NAME", help="the new style ('': no label)")
    p.add_argument("--guidance", type=float, metavar="W", help="the new guidance scale, at once")
    p.add_argument("--frame", type=int, metavar="N", help="session frame of the change")
    p.add_argument(
        "--planned", action="store_true", help="plan the change over the buffer (slow, smooth)"
    )
    p.add_argument("--json", action="store_true", help="print the answer as JSON")
    p.set_defaults(run=_switch)


def _drive_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = commands.add_parser(
        "drive",
        help="steer a session live from a script of velocity commands",
        description="Stream a session (--session and --token, or a new one, deleted at the "
        "end) in real time and send each command of SCRIPT at its time, on the stream's "
        "WebSocket (or with PUT /control with --rest), until the last command's t + --tail "
        "seconds of stream time. SCRIPT is a JSON list, t in seconds from the start and "
        "increasing: "
        '[{"t": seconds, "velocity": [vx, vz] | null, "facing": [fx, fz] | null}, ...], '
        "velocities in the skeleton's units per second (cm/s for the bundled model) in the "
        "world XZ plane, null velocity and facing handing the motion back to the model; an "
        "example is clients/python/examples/drive.json. Prints for each command its t, the "
        "velocity asked and the root's measured ground speed: the mean over the last 0.5 s "
        "before the next command (or the end).",
    )
    p.add_argument("script", metavar="SCRIPT", help="JSON file of timed commands")
    p.add_argument(
        "--tail",
        type=float,
        default=3.0,
        metavar="SECONDS",
        help="seconds to stream after the last command (default: %(default)s)",
    )
    p.add_argument(
        "--rest", action="store_true", help="send with PUT /control instead of the WebSocket"
    )
    p.add_argument(
        "--out", metavar="FILE.bvh", help="also record the frames to a BVH (or .glb) file"
    )
    _existing_session_options(p)
    _new_session_options(p)
    _rig_options(p)
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(run=_drive)


def _at_frame(text: str) -> tuple[str, int]:
    name, at, frame = text.rpartition("@")
    if not at or not name or not frame.lstrip("-").isdigit():
        raise argparse.ArgumentTypeError(f"expected NAME@FRAME or FILE@FRAME, got {text!r}")
    return name, int(frame)


# -- record ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Steering:
    """What record sends before reading frames, read from the command line's files."""

    primer: Clip | None
    guides: list[tuple[Clip, int]] = field(default_factory=list)
    trajectory: Trajectory | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Steering:
        try:
            primer = None
            if args.primer is not None:
                primer = Clip.file(args.primer)
            elif args.primer_clip is not None:
                primer = Clip.named(args.primer_clip)
            guides = [(Clip.file(path), frame) for path, frame in args.guide]
            guides += [(Clip.named(name), frame) for name, frame in args.guide_clip]
            trajectory = None if args.trajectory is None else Trajectory.from_file(args.trajectory)
        except OSError as err:
            raise InputError(f"cannot read {err.filename}: {err.strerror}") from err
        except ValueError as err:
            raise InputError(str(err)) from err
        return cls(primer, sorted(guides, key=lambda g: g[1]), trajectory)


def _record(client: Client, args: argparse.Namespace) -> int:
    steering = Steering.from_args(args)
    skeleton = client.skeleton()
    count = round(args.seconds * skeleton.fps)
    if count < 1:
        raise InputError(f"--seconds {args.seconds} is less than one frame")
    retarget = _retarget_of(args, skeleton)
    session = _new_session(client, args, steering.primer)
    frames: list[Frame] = []
    try:
        _steer(session, steering, args.quiet)
        interrupted = _read(session, count, args, frames)
        if frames:
            write_recording(args.out, skeleton, frames, retarget)
    finally:
        if not args.keep:
            _delete_quietly(session)
    _summarize(args, session, frames, skeleton.fps)
    return EXIT_INTERRUPTED if interrupted else 0


def _summarize(args: argparse.Namespace, session: Session, frames: list[Frame], fps: float) -> None:
    summary: dict[str, object] = {
        "out": args.out if frames else None,
        "frames": len(frames),
        "seconds": len(frames) / fps,
        "first_seq": frames[0].seq if frames else None,
        "session": session.id,
    }
    if args.keep:
        summary["token"] = session.token
    if args.json:
        print(json.dumps(summary))
        return
    kept = f" (kept: --session {session.id} --token={session.token})" if args.keep else ""
    done = f"wrote {args.out}: {len(frames)} frames" if frames else "recorded no frames"
    print(f"{done} ({len(frames) / fps:.1f} s) of session {session.id}{kept}")


def _steer(session: Session, steering: Steering, quiet: bool) -> None:
    for clip, frame in steering.guides:
        guide = session.add_guide(clip, frame)
        if not quiet:
            print(f"guide {clip.label}: frames {guide.start}..{guide.last}", file=sys.stderr)
    if steering.trajectory is not None:
        span = session.set_trajectory(steering.trajectory)
        if not quiet:
            print(f"trajectory: frames {span.start}..{span.last}", file=sys.stderr)


def _read(session: Session, count: int, args: argparse.Namespace, out: list[Frame]) -> bool:
    """Append `count` frames to `out` with a progress bar; True if interrupted by Ctrl-C."""
    pace = "fast" if args.fast else "realtime"
    with (
        tqdm(total=count, unit="frame", desc="recording", disable=args.quiet) as bar,
        session.frames(pace=pace, count=count) as stream,
    ):
        try:
            for frame in stream:
                out.append(frame)
                bar.update()
        except KeyboardInterrupt:
            return True
    return False


def _delete_quietly(session: Session) -> None:
    try:
        session.delete()
    except TediError as err:  # the recording stands; say why the session may linger
        print(f"tedi-client: note: session {session.id} not deleted: {err}", file=sys.stderr)


# -- watch ----------------------------------------------------------------------------------
@dataclass
class Meter:
    """Frames per second and latency, per report period.

    A frame's skew is its arrival time minus its stream time (seq / fps). Clocks differ, so
    latency is measured against the smallest skew seen: the earliest-arriving frame counts as
    on time, and a frame's latency is how much later than that it came.
    """

    fps: float  # the stream's frame rate
    period_s: float = 1.0
    on_time: float | None = None  # the smallest skew so far
    skews: list[float] = field(default_factory=list)  # of this period's frames
    started: float = field(default_factory=time.monotonic)

    def add(self, frame: Frame) -> None:
        skew = frame.received - frame.seq / self.fps
        self.on_time = skew if self.on_time is None else min(self.on_time, skew)
        self.skews.append(skew)

    def report(
        self, frame: Frame, reconnects: int, final: bool = False
    ) -> dict[str, float | int] | None:
        """The period's figures once a period has passed (or at the end), then a new period."""
        now = time.monotonic()
        if not self.skews or (now - self.started < self.period_s and not final):
            return None
        assert self.on_time is not None  # set with the first frame
        late_ms = [1000 * (skew - self.on_time) for skew in self.skews]
        figures = {
            "seq": frame.seq,
            "t": round(frame.seq / self.fps, 3),
            "fps": round(len(late_ms) / (now - self.started), 1),
            "latency_ms": round(sum(late_ms) / len(late_ms), 1),
            "max_latency_ms": round(max(late_ms), 1),
            "reconnects": reconnects,
        }
        self.skews.clear()
        self.started = now
        return figures


def _new_session(client: Client, args: argparse.Namespace, primer: Clip | None = None) -> Session:
    """A session made from the options --seed, --frames-per-step, --action, --style and
    --guidance (and a primer)."""
    return client.create_session(
        seed=args.seed,
        frames_per_step=args.frames_per_step,
        primer=primer,
        action=args.action,
        style=args.style,
        guidance=args.guidance,
    )


def _session_of(client: Client, args: argparse.Namespace, doing: str) -> tuple[Session, bool]:
    """The session --session and --token name, or a new one from the options (said on
    stderr, as `doing --session ID --token=T`); and whether it was created here."""
    if args.session is not None:
        return client.session(args.session, args.token), False
    session = _new_session(client, args)
    print(f"{doing} --session {session.id} --token={session.token}", file=sys.stderr)
    return session, True


def _watch(client: Client, args: argparse.Namespace) -> int:
    session, created = _session_of(client, args, "watching")
    fps = client.skeleton().fps
    count = None if args.seconds is None else max(1, round(args.seconds * fps))
    meter = Meter(fps)
    frame = None
    try:
        with session.frames(pace="fast" if args.fast else "realtime", count=count) as stream:
            for frame in stream:
                meter.add(frame)
                _print_report(meter.report(frame, stream.reconnects), args.json)
            if frame is not None:
                _print_report(meter.report(frame, stream.reconnects, final=True), args.json)
    except KeyboardInterrupt:
        pass
    finally:
        if created:
            _delete_quietly(session)
    return 0


def _print_report(figures: dict[str, float | int] | None, as_json: bool) -> None:
    if figures is not None:
        print(json.dumps(figures) if as_json else _watch_line(figures), flush=True)


def _watch_line(f: dict[str, float | int]) -> str:
    return (
        f"seq {f['seq']:>7}  t {f['t']:>9.2f} s  {f['fps']:>6.1f} fps  "
        f"latency {f['latency_ms']:>6.1f} ms (max {f['max_latency_ms']:.1f})  "
        f"reconnects {f['reconnects']}"
    )


# -- clips and status -----------------------------------------------------------------------
def _clips(client: Client, args: argparse.Namespace) -> int:
    clips = client.clips()
    if args.json:
        print(json.dumps([dataclasses.asdict(c) for c in clips]))
    elif not clips:
        print("no clips on this server (tedi-serve offers the files of TEDI_CLIPS_DIR)")
    else:
        width = max(len(c.name) for c in clips)
        for c in clips:
            print(f"{c.name:<{width}}  {c.frames:>6} frames  {c.seconds:>7.2f} s  {c.source}")
    return 0


def _labels(client: Client, args: argparse.Namespace) -> int:
    labels = client.labels()
    if args.json:
        print(json.dumps(dataclasses.asdict(labels)))
    elif not labels.conditioned:
        print("this server's model takes no action or style labels")
    else:
        print(f"actions: {', '.join(labels.actions) or '(none)'}")
        print(f"styles: {', '.join(labels.styles) or '(none)'}")
        print(f"guidance: {labels.guidance:g} (default)")
    return 0


def _switch(client: Client, args: argparse.Namespace) -> int:
    if args.action is None and args.style is None and args.guidance is None:
        raise InputError("switch: give --action, --style or --guidance")
    session = client.session(args.session, args.token)
    out = session.set_labels(
        action=KEEP if args.action is None else args.action or None,
        style=KEEP if args.style is None else args.style or None,
        guidance=args.guidance,
        frame=args.frame,
        transition="planned" if args.planned else "quick",
    )
    if args.json:
        print(json.dumps(dataclasses.asdict(out)))
    else:
        pace = "" if out.pace is None else f", root paced at {out.pace:.1f} units/s"
        print(
            f"action {out.action or '(none)'}, style {out.style or '(none)'}, guidance "
            f"{out.guidance:g}: in force from frame {out.frame} (planned from {out.planned_from})"
            f"{pace}"
        )
    return 0


# -- drive ----------------------------------------------------------------------------------
SPEED_WINDOW_S = 0.5  # a command's ground speed is measured over this much before the next


@dataclass(frozen=True)
class DriveCommand:
    """One entry of a drive script: from `t` seconds of stream time on, this command."""

    t: float
    velocity: tuple[float, float] | None
    facing: tuple[float, float] | None

    @property
    def speed(self) -> float | None:
        return None if self.velocity is None else math.hypot(*self.velocity)


def read_script(path: str) -> list[DriveCommand]:
    """The commands of a drive script file; InputError saying what is wrong, and where."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as err:
        raise InputError(f"cannot read {err.filename}: {err.strerror}") from err
    except ValueError as err:
        raise InputError(f"{path}: not JSON: {err}") from err
    shape = '[{"t": seconds, "velocity": [vx, vz] | null, "facing": [fx, fz] | null}, ...]'
    if not isinstance(data, list) or not data:
        raise InputError(f"{path}: a drive script is a non-empty list {shape}")
    out: list[DriveCommand] = []
    for n, entry in enumerate(data, 1):
        try:
            command = _script_entry(entry)
        except ValueError as err:
            raise InputError(f"{path}: command {n}: {err}") from err
        if out and command.t <= out[-1].t:
            raise InputError(
                f"{path}: command {n}: t {command.t:g} does not come after {out[-1].t:g} "
                "(sort the script by t, one command per time)"
            )
        out.append(command)
    return out


def _script_entry(entry: Any) -> DriveCommand:
    if not isinstance(entry, dict):
        raise ValueError(
            f'expected {{"t": seconds, "velocity": ..., "facing": ...}}, got {entry!r}'
        )
    unknown = set(entry) - {"t", "velocity", "facing"}
    if unknown:
        raise ValueError(f"unknown fields {sorted(unknown)} (a command has t, velocity, facing)")
    if "t" not in entry:
        raise ValueError("no t (its time in seconds from the start)")
    t = entry["t"]
    if not _number(t) or not math.isfinite(t) or t < 0:
        raise ValueError(f"t must be a number of seconds >= 0, got {t!r}")
    velocity = _script_pair("velocity", entry.get("velocity"))
    facing = _script_pair("facing", entry.get("facing"))
    if facing is not None and facing == (0.0, 0.0):
        raise ValueError("facing must be a direction, not [0, 0]")
    return DriveCommand(float(t), velocity, facing)


def _script_pair(name: str, value: Any) -> tuple[float, float] | None:
    if value is None:
        return None
    if not isinstance(value, list) or len(value) != 2 or not all(_number(v) for v in value):
        raise ValueError(f"{name} must be [x, z], two numbers, or null, got {value!r}")
    x, z = float(value[0]), float(value[1])
    if not (math.isfinite(x) and math.isfinite(z)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return x, z


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _check_speeds(path: str, script: list[DriveCommand], info: ControlInfo, units: str) -> None:
    """InputError for a command faster than the server takes (before any is sent)."""
    for n, command in enumerate(script, 1):
        if command.speed is not None and command.speed > info.max_speed:
            raise InputError(
                f"{path}: command {n}: velocity {list(command.velocity or ())} is "
                f"{command.speed:.4g} {units}/s, over the server's limit {info.max_speed:.4g}"
            )


@dataclass
class Sent:
    """A command of the script as it went, and the ground speed measured after it."""

    command: DriveCommand
    index: int  # of the last frame received when it was sent (-1: before the first)
    sent_at: int | None  # that frame's seq
    frame: int | None = None  # --rest: the first frame that answers it
    action: str | None = None  # --rest: the action in force from `frame`
    ramp_frames: int | None = None  # --rest
    error: str | None = None  # the server refused it (on the WebSocket)
    speed: float | None = None  # measured (units/s); None: under two frames to measure
    done: bool = False  # measured
    error_before: ErrorMessage | None = None  # the stream's last error when it went

    def summary(self) -> dict[str, object]:
        c = self.command
        return {
            "t": c.t,
            "velocity": None if c.velocity is None else list(c.velocity),
            "facing": None if c.facing is None else list(c.facing),
            "asked_speed": c.speed,
            "speed": None if self.speed is None else round(self.speed, 2),
            "sent_at": self.sent_at,
            "frame": self.frame,
            "action": self.action,
            "ramp_frames": self.ramp_frames,
            "error": self.error,
        }


def ground_speed(frames: Sequence[Frame], fps: float) -> float | None:
    """The root's mean ground speed over `frames` (units/s): its path in the XZ plane over
    their time; None for fewer than two frames."""
    if len(frames) < 2:
        return None
    xz = [(float(f.root[0]), float(f.root[2])) for f in frames]
    path = sum(math.dist(a, b) for a, b in itertools.pairwise(xz))
    return path * fps / (len(frames) - 1)


def _drive(client: Client, args: argparse.Namespace) -> int:
    script = read_script(args.script)
    if not (math.isfinite(args.tail) and args.tail >= 0):
        raise InputError(f"--tail must be a number of seconds >= 0, got {args.tail}")
    info = client.control_info()
    units = info.units or "units"
    _check_speeds(args.script, script, info, units)
    skeleton = client.skeleton()
    retarget = _retarget_of(args, skeleton)
    fps = skeleton.fps
    count = max(1, round((script[-1].t + args.tail) * fps) + 1)
    session, created = _session_of(client, args, "driving")
    frames: list[Frame] = []
    sent: list[Sent] = []
    try:
        interrupted = _drive_frames(session, script, count, fps, args, frames, sent, units)
        if args.out is not None and frames:
            write_recording(args.out, skeleton, frames, retarget)
    finally:
        if created:
            _delete_quietly(session)
    summary = {
        "session": session.id,
        "via": "rest" if args.rest else "websocket",
        "units": units,
        "frames": len(frames),
        "seconds": len(frames) / fps,
        "first_seq": frames[0].seq if frames else None,
        "out": args.out if args.out is not None and frames else None,
        "commands": [s.summary() for s in sent],
    }
    if args.json:
        print(json.dumps(summary))
    else:
        wrote = f"; wrote {args.out}" if summary["out"] is not None else ""
        print(
            f"drove session {session.id}: {len(frames)} frames ({len(frames) / fps:.1f} s){wrote}"
        )
    return EXIT_INTERRUPTED if interrupted else 0


def _drive_frames(
    session: Session,
    script: list[DriveCommand],
    count: int,
    fps: float,
    args: argparse.Namespace,
    frames: list[Frame],
    sent: list[Sent],
    units: str,
) -> bool:
    """Stream `count` frames into `frames`, sending each command once its t of stream time
    has come and measuring the one before; True if interrupted by Ctrl-C."""
    with session.frames(pace="realtime", count=count) as stream:
        try:
            for frame in stream:
                frames.append(frame)
                elapsed = (len(frames) - 1) / fps
                while len(sent) < len(script) and script[len(sent)].t <= elapsed + 1e-9:
                    _measured(sent, frames, fps, units, stream, args.json)
                    sent.append(_send(session, stream, script[len(sent)], frames, args.rest))
        except KeyboardInterrupt:
            return True
        finally:
            _measured(sent, frames, fps, units, stream, args.json)
    return False


def _send(
    session: Session, stream: FrameIterator, command: DriveCommand, frames: list[Frame], rest: bool
) -> Sent:
    out = Sent(command, len(frames) - 1, frames[-1].seq if frames else None)
    if rest:
        answer = session.steer(command.velocity, command.facing)
        out.frame, out.action, out.ramp_frames = answer.frame, answer.action, answer.ramp_frames
    else:
        out.error_before = stream.last_error
        stream.steer(command.velocity, command.facing)
    return out


def _measured(
    sent: list[Sent],
    frames: list[Frame],
    fps: float,
    units: str,
    stream: FrameIterator,
    quiet: bool,
) -> None:
    """Measure the latest command sent, up to the last frame received, and print its line
    (unless `quiet`); an error message received since it went is its error."""
    if not sent or sent[-1].done:
        return
    last = sent[-1]
    last.done = True
    start = max(last.index, len(frames) - 1 - round(SPEED_WINDOW_S * fps), 0)
    last.speed = ground_speed(frames[start:], fps)
    error = stream.last_error
    if error is not last.error_before and error is not None and error.about == "control":
        last.error = error.message
    if not quiet:
        print(_drive_line(last, units), flush=True)


def _drive_line(sent: Sent, units: str) -> str:
    c = sent.command
    asked = "the model's" if c.velocity is None else f"{c.speed:.1f} {units}/s"
    velocity = "null" if c.velocity is None else f"[{c.velocity[0]:g}, {c.velocity[1]:g}]"
    facing = "free" if c.facing is None else f"[{c.facing[0]:g}, {c.facing[1]:g}]"
    speed = "-" if sent.speed is None else f"{sent.speed:.1f} {units}/s"
    line = f"t {c.t:7.2f} s  velocity {velocity} ({asked})  facing {facing}  ground speed {speed}"
    if sent.frame is not None:
        line += f"  from frame {sent.frame}"
        line += f" ({sent.action})" if sent.action is not None else ""
    if sent.error is not None:
        line += f"  refused: {sent.error}"
    return line


def _status(client: Client, args: argparse.Namespace) -> int:
    status = client.session(args.session, args.token).status()
    print(json.dumps(dataclasses.asdict(status), indent=2))
    return 0


# -- vmc ------------------------------------------------------------------------------------
def _vmc_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = commands.add_parser(
        "vmc",
        help="relay a session's frames to a VMC receiver (VSeeFace, VirtualMotionCapture, ...)",
        description="Stream a session (--session and --token, or a new one, deleted at the "
        "end) in real time and send each frame to --host:--port as a VMC protocol bundle "
        "(OSC over UDP): the VRM humanoid's bones, retargeted from the model's skeleton, in "
        "Unity's axes and metres (clients/python/vmc.py). Runs until Ctrl-C or --seconds.",
    )
    _existing_session_options(p)
    p.add_argument(
        "--host", default=DEFAULT_HOST, help="the VMC receiver's host (default: %(default)s)"
    )
    p.add_argument(
        "--port",
        type=_udp_port,
        default=DEFAULT_PORT,
        help="the VMC receiver's UDP port (default: %(default)s)",
    )
    p.add_argument(
        "--seconds", type=float, help="stop after this much stream time (default: at Ctrl-C)"
    )
    _new_session_options(p)
    p.set_defaults(run=_vmc)


def _udp_port(text: str) -> int:
    if not text.isdigit() or not 0 < int(text) < 65536:
        raise argparse.ArgumentTypeError(f"expected a UDP port, 1 to 65535, got {text!r}")
    return int(text)


def _vmc(client: Client, args: argparse.Namespace) -> int:
    skeleton = client.skeleton()
    try:
        poser = VmcPoser.for_skeleton(skeleton)
    except ValueError as err:
        raise InputError(
            f"vmc: the server's skeleton does not fit the VRM humanoid: {err}"
        ) from err
    where = f"{args.host}:{args.port}"
    try:
        sender = VmcSender(poser, args.host, args.port)
    except OSError as err:
        raise InputError(f"vmc: cannot send to {where}: {err}") from err
    count = None if args.seconds is None else max(1, round(args.seconds * skeleton.fps))
    session, created = _session_of(client, args, "relaying")
    print(f"VMC to {where}: {len(poser.bones)} bones ({', '.join(poser.bones)})", file=sys.stderr)
    try:
        with session.frames(pace="realtime", count=count) as stream:
            for frame in stream:
                sender.send(frame)
    except KeyboardInterrupt:
        pass
    except OSError as err:  # from the UDP socket: the stream's own end in TediErrors
        raise InputError(f"vmc: cannot send to {where}: {err}") from err
    finally:
        sender.close()
        if created:
            _delete_quietly(session)
    seconds = sender.sent / skeleton.fps
    print(f"relayed {sender.sent} frames ({seconds:.1f} s) of session {session.id} to {where}")
    return 0
