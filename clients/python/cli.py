"""tedi-client: record, watch and inspect the sessions of a TEDi Stream server.

    tedi-client record --seconds 20 --out walk.bvh --guide-clip wave@150 --fast
    tedi-client record --seconds 20 --out run.bvh --action run --style happy --guidance 2
    tedi-client watch --seconds 10
    tedi-client clips
    tedi-client labels
    tedi-client status SESSION_ID --token=TOKEN
    tedi-client switch SESSION_ID --token=TOKEN --action walk --frame 300

Tokens may begin with "-": pass them as --token=TOKEN, which is how this tool prints them.

Exit status: 0 done; 2 an error of the server, the connection or the input files (and a
malformed command line, as argparse does); 130 interrupted (record writes what it has).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

from tqdm import tqdm

from tedi_client.bvh import write_bvh
from tedi_client.client import DEFAULT_URL
from tedi_client.errors import Conflict, TediError
from tedi_client.frames import Frame
from tedi_client.inputs import KEEP, Clip, Trajectory
from tedi_client.sync import Client, Session

EXIT_ERROR = 2
EXIT_INTERRUPTED = 130


class InputError(Exception):
    """A local file given on the command line cannot be used."""


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "watch" and (args.session is None) != (args.token is None):
        parser.error("watch: give both --session and --token, or neither for a new session")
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
    return parser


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
        help="create a session, steer it, and record its frames to a BVH file",
        description="Create a session (optionally from a primer), schedule guides and a "
        "trajectory, record --seconds of frames to a BVH file of the model's skeleton, then "
        "delete the session (unless --keep).",
    )
    p.add_argument(
        "--seconds",
        type=float,
        required=True,
        help="length of the recording in stream time (it takes as long, unless --fast)",
    )
    p.add_argument("--out", required=True, metavar="FILE.bvh", help="BVH file to write")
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
    p.add_argument("--quiet", action="store_true", help="no progress bar and no notes")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(run=_record)


def _watch_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = commands.add_parser(
        "watch",
        help="print a stream's live frame rate and latency",
        description="Watch a session (--session and --token) or a new one, printing once a "
        "second the frames per second received and their latency: how late each frame arrived "
        "against the stream clock, where the earliest-arriving frame counts as on time.",
    )
    p.add_argument("--session", metavar="ID", help="an existing session (default: a new one)")
    p.add_argument(
        "--token", help="the existing session's token (write --token=T: it may begin with -)"
    )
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
        "change reaches the frame the buffer takes in next, and the stream plans it over the "
        "K frames before; --frame N makes it fully in force from session frame N (a frame "
        "already generated is refused with the earliest one allowed). A label not given is "
        "kept; an empty one (--style '') clears it. Prints from which frame the change holds.",
    )
    p.add_argument("session", metavar="ID", help="session id")
    p.add_argument(
        "--token", required=True, help="the session's token (write --token=T: it may begin with -)"
    )
    p.add_argument("--action", metavar="NAME", help="the new action ('': no label)")
    p.add_argument("--style", metavar="NAME", help="the new style ('': no label)")
    p.add_argument("--guidance", type=float, metavar="W", help="the new guidance scale, at once")
    p.add_argument("--frame", type=int, metavar="N", help="session frame of the change")
    p.add_argument("--json", action="store_true", help="print the answer as JSON")
    p.set_defaults(run=_switch)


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
    session = client.create_session(
        seed=args.seed,
        frames_per_step=args.frames_per_step,
        primer=steering.primer,
        action=args.action,
        style=args.style,
        guidance=args.guidance,
    )
    frames: list[Frame] = []
    try:
        _steer(session, steering, args.quiet)
        interrupted = _read(session, count, args, frames)
        if frames:
            write_bvh(args.out, skeleton, frames)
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


def _watch(client: Client, args: argparse.Namespace) -> int:
    created = args.session is None
    if created:
        session = client.create_session(
            seed=args.seed,
            frames_per_step=args.frames_per_step,
            action=args.action,
            style=args.style,
            guidance=args.guidance,
        )
        print(f"watching --session {session.id} --token={session.token}", file=sys.stderr)
    else:
        session = client.session(args.session, args.token)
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
    )
    if args.json:
        print(json.dumps(dataclasses.asdict(out)))
    else:
        print(
            f"action {out.action or '(none)'}, style {out.style or '(none)'}, guidance "
            f"{out.guidance:g}: in force from frame {out.frame} (planned from {out.planned_from})"
        )
    return 0


def _status(client: Client, args: argparse.Namespace) -> int:
    status = client.session(args.session, args.token).status()
    print(json.dumps(dataclasses.asdict(status), indent=2))
    return 0
