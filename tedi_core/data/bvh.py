"""BVH (Biovision Hierarchy) reading and writing for any skeleton.

A BVH file has two parts. HIERARCHY nests ``ROOT``/``JOINT`` blocks, each with an ``OFFSET``
(the joint's rest position relative to its parent) and a ``CHANNELS`` line naming the motion
columns it owns, and optionally an ``End Site`` (a leaf offset with no channels). MOTION gives
``Frames: N``, ``Frame Time: dt`` and then N lines of numbers, one per frame, whose columns are
the joints' channels concatenated in file (depth-first) order.

Shapes: J joints, N frames, C = total channel count (the sum of every joint's channel count).
The hierarchy is small and parsed with a token loop that tracks line numbers; the motion block is
parsed by numpy in one call. Lines are only looped over to locate the problem in a malformed file.
Every malformed input raises :class:`BvhError` with the line at fault.
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, NamedTuple, NoReturn, TypeVar

import numpy as np
import numpy.typing as npt

_CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_MAX_CHANNELS = len(_CHANNEL_NAMES)
_FLOAT = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_NON_FINITE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)
_UINT = re.compile(r"[0-9]+")
_MOTION = re.compile(r"^[ \t]*MOTION[ \t]*$", re.MULTILINE)
_FRAMES = re.compile(r"Frames\s*:\s*(.*)")
_FRAME_TIME = re.compile(r"Frame\s+Time\s*:\s*(.*)")
_Array = TypeVar("_Array", bound="np.ndarray[Any, Any]")
_EOF = ""  # text of the token that ends the hierarchy when the file has no MOTION line


class BvhError(ValueError):
    """The one error for malformed BVH: ``str(err)`` reads ``'a.bvh, line 12: expected ...'``."""

    def __init__(self, message: str, line: int | None = None, source: str | None = None) -> None:
        super().__init__(message, line, source)
        self.message = message
        self.line = line
        self.source = source

    def __str__(self) -> str:
        where = [self.source] if self.source else []
        if self.line is not None:
            where.append(f"line {self.line}")
        return f"{', '.join(where)}: {self.message}" if where else self.message


def _channel_problem(channels: tuple[str, ...]) -> str | None:
    """Why ``channels`` is not a valid CHANNELS list, or None when it is."""
    if len(channels) > _MAX_CHANNELS:
        return f"at most {_MAX_CHANNELS} channels per joint, got {len(channels)}"
    for position, name in enumerate(channels):
        if name not in _CHANNEL_NAMES:
            return f'unknown channel "{name}" (expected one of {", ".join(_CHANNEL_NAMES)})'
        if name in channels[:position]:
            return f'channel "{name}" listed twice'
    return None


def _vector3(values: tuple[float, float, float]) -> tuple[float, float, float]:
    """``values`` as a tuple of three Python floats (callers may pass lists or numpy scalars)."""
    if len(values) != 3:
        raise ValueError(f"an offset needs 3 numbers, got {len(values)}")
    x, y, z = (float(value) for value in values)
    return x, y, z


@dataclass(frozen=True)
class BvhJoint:
    """One ROOT or JOINT block."""

    name: str  # no braces, no line breaks, single spaces at most
    parent: int  # index into Bvh.joints, -1 for the root
    offset: tuple[float, float, float]  # rest position relative to the parent
    channels: tuple[str, ...]  # 0 to 6 channel names, in file order
    end_site: tuple[float, float, float] | None = None  # offset of an End Site child, if any

    def __post_init__(self) -> None:
        object.__setattr__(self, "offset", _vector3(self.offset))
        if self.end_site is not None:
            object.__setattr__(self, "end_site", _vector3(self.end_site))
        object.__setattr__(self, "channels", tuple(self.channels))
        if not self.name or " ".join(self.name.split()) != self.name or set("{}") & set(self.name):
            raise ValueError(f"joint name {self.name!r} cannot be written to a BVH file")
        problem = _channel_problem(self.channels)
        if problem is not None:
            raise ValueError(f'joint "{self.name}": {problem}')


@dataclass(frozen=True, eq=False)
class Bvh:
    """A skeleton and its frames. Joints are in depth-first file order (parents first)."""

    joints: tuple[BvhJoint, ...]
    frame_time: float  # seconds per frame
    motion: npt.NDArray[np.float64]  # (N, C), columns in file order

    def __post_init__(self) -> None:
        object.__setattr__(self, "joints", tuple(self.joints))
        object.__setattr__(self, "frame_time", float(self.frame_time))
        object.__setattr__(self, "motion", np.asarray(self.motion, dtype=np.float64))
        _check_depth_first(self.joints)
        if len(set(self.names)) != len(self.joints):
            raise ValueError("joint names must be unique")
        if not (math.isfinite(self.frame_time) and self.frame_time > 0):
            raise ValueError(f"frame_time must be a positive number, got {self.frame_time}")
        columns = sum(len(joint.channels) for joint in self.joints)
        if self.motion.ndim != 2 or self.motion.shape[1] != columns:
            raise ValueError(f"motion must have shape (N, {columns}), got {self.motion.shape}")
        if not np.isfinite(self.motion).all():
            raise ValueError("motion contains non-finite values")

    @property
    def names(self) -> list[str]:
        return [joint.name for joint in self.joints]

    @cached_property
    def parents(self) -> npt.NDArray[np.int64]:
        """(J,) parent index of each joint, -1 for the root."""
        return _frozen(np.array([joint.parent for joint in self.joints], dtype=np.int64))

    @cached_property
    def offsets(self) -> npt.NDArray[np.float64]:
        """(J, 3) rest offset of each joint relative to its parent."""
        return _frozen(np.array([joint.offset for joint in self.joints], dtype=np.float64))

    @cached_property
    def channel_start(self) -> npt.NDArray[np.int64]:
        """(J,) first motion column of each joint."""
        counts = [len(joint.channels) for joint in self.joints]
        return _frozen(np.cumsum([0, *counts[:-1]], dtype=np.int64))

    @property
    def num_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def num_channels(self) -> int:
        return int(self.motion.shape[1])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def joint_channels(self, j: int) -> npt.NDArray[np.float64]:
        """(N, len(joints[j].channels)) view of joint j's motion columns."""
        start = int(self.channel_start[j])
        return self.motion[:, start : start + len(self.joints[j].channels)]

    def rotation_order(self, j: int) -> str:
        """Axes of joint j's rotation channels in file order, e.g. "ZXY"; "" if it has none."""
        return "".join(name[0] for name in self.joints[j].channels if name.endswith("rotation"))

    def position_columns(self, j: int) -> tuple[int, int, int] | None:
        """Motion columns of joint j's X, Y and Z position, or None unless it has all three."""
        channels = self.joints[j].channels
        if not {"Xposition", "Yposition", "Zposition"} <= set(channels):
            return None
        start = int(self.channel_start[j])
        x, y, z = (start + channels.index(f"{axis}position") for axis in "XYZ")
        return x, y, z

    def with_motion(self, motion: npt.ArrayLike, frame_time: float | None = None) -> Bvh:
        """The same hierarchy with new (N', C) frames, keeping frame_time unless given."""
        new_time = self.frame_time if frame_time is None else frame_time
        return Bvh(self.joints, new_time, np.asarray(motion, dtype=np.float64))


def _frozen(array: _Array) -> _Array:
    """Make a cached array read-only so callers cannot edit a frozen Bvh through it."""
    array.setflags(write=False)
    return array


def _check_depth_first(joints: tuple[BvhJoint, ...]) -> None:
    """Raise ValueError unless joints form one tree listed in depth-first order."""
    if not joints or joints[0].parent != -1:
        raise ValueError("the first joint must be the root (parent -1)")
    path = [0]  # the root-to-joint chain of the previous joint
    for index, joint in enumerate(joints[1:], start=1):
        while path and path[-1] != joint.parent:
            path.pop()
        if not path:
            raise ValueError(f'joint {index} "{joint.name}" breaks depth-first order')
        path.append(index)


# ---------------------------------------------------------------------------------------- reading


class _Token(NamedTuple):
    text: str
    line: int


class _Cursor:
    """One-token lookahead over the hierarchy; the final token repeats once reached."""

    def __init__(self, tokens: Iterator[_Token]) -> None:
        self._tokens = tokens
        self._peeked = next(tokens)

    def peek(self) -> _Token:
        return self._peeked

    def next(self) -> _Token:
        token = self._peeked
        self._peeked = next(self._tokens, token)
        return token

    def expect(self, text: str, shown: str | None = None) -> _Token:
        token = self.next()
        if token.text != text:
            raise _unexpected(shown or text, token)
        return token

    def rest_of_line(self, line: int) -> list[_Token]:
        """The tokens left on ``line``, stopping at a brace."""
        words = []
        while self._peeked.line == line and self._peeked.text not in ("{", "}", _EOF):
            words.append(self.next())
        return words


def _unexpected(expected: str, token: _Token) -> BvhError:
    got = "end of file" if token.text == _EOF else f'"{token.text}"'
    return BvhError(f"expected {expected}, got {got}", token.line)


def _hierarchy_tokens(header: str, last: _Token) -> Iterator[_Token]:
    for number, line in enumerate(header.split("\n"), start=1):
        for text in line.replace("{", " { ").replace("}", " } ").split():
            yield _Token(text, number)
    yield last


def _parse_hierarchy(cursor: _Cursor) -> tuple[BvhJoint, ...]:
    """Parse from HIERARCHY up to and including the MOTION keyword (or the end of the file)."""
    cursor.expect("HIERARCHY")
    root = cursor.expect("ROOT")
    joints: list[BvhJoint] = []
    first_seen: dict[str, int] = {}
    open_joints = [_open_joint(cursor, root, -1, joints, first_seen)]
    while open_joints:
        token = cursor.next()
        if token.text == "JOINT":
            open_joints.append(_open_joint(cursor, token, open_joints[-1], joints, first_seen))
        elif token.text == "End":
            _parse_end_site(cursor, token, open_joints[-1], joints)
        elif token.text == "}":
            open_joints.pop()
        else:
            raise _unexpected('JOINT, End Site or "}"', token)
    token = cursor.next()
    if token.text == "ROOT":
        raise BvhError("a second ROOT: only one skeleton per file is supported", token.line)
    if token.text not in ("MOTION", _EOF):
        raise _unexpected("MOTION", token)
    return tuple(joints)


def _open_joint(
    cursor: _Cursor,
    keyword: _Token,
    parent: int,
    joints: list[BvhJoint],
    first_seen: dict[str, int],
) -> int:
    """Parse a joint's name, "{", OFFSET and CHANNELS; append it and return its index."""
    words = cursor.rest_of_line(keyword.line)
    if not words:
        raise BvhError(f"{keyword.text} without a name", keyword.line)
    name = " ".join(word.text for word in words)
    if name in first_seen:
        raise BvhError(
            f'duplicate joint name "{name}" (first at line {first_seen[name]})', keyword.line
        )
    first_seen[name] = keyword.line
    cursor.expect("{", '"{"')
    offset = _parse_offset(cursor)
    joints.append(BvhJoint(name, parent, offset, _parse_channels(cursor)))
    return len(joints) - 1


def _parse_offset(cursor: _Cursor) -> tuple[float, float, float]:
    keyword = cursor.expect("OFFSET")
    words = cursor.rest_of_line(keyword.line)
    if len(words) != 3:
        raise BvhError(f"OFFSET needs 3 numbers, got {len(words)}", keyword.line)
    x, y, z = (_finite_float(word) for word in words)
    return x, y, z


def _finite_float(token: _Token) -> float:
    value = float(token.text) if _FLOAT.fullmatch(token.text) else math.nan
    if not math.isfinite(value):
        raise BvhError(f'"{token.text}" is not a finite number', token.line)
    return value


def _parse_channels(cursor: _Cursor) -> tuple[str, ...]:
    keyword = cursor.expect("CHANNELS")
    words = [word.text for word in cursor.rest_of_line(keyword.line)]
    if not words or not _UINT.fullmatch(words[0]) or int(words[0]) > _MAX_CHANNELS:
        got = f'"{words[0]}"' if words else "nothing"
        raise BvhError(f"CHANNELS count must be 0 to {_MAX_CHANNELS}, got {got}", keyword.line)
    count, channels = int(words[0]), tuple(words[1:])
    if len(channels) != count:
        raise BvhError(f"CHANNELS {count} is followed by {len(channels)} names", keyword.line)
    problem = _channel_problem(channels)
    if problem is not None:
        raise BvhError(problem, keyword.line)
    return channels


def _parse_end_site(cursor: _Cursor, end: _Token, joint: int, joints: list[BvhJoint]) -> None:
    site = cursor.next()
    if site.text != "Site" or site.line != end.line:
        raise BvhError('"End" must be followed by "Site" on the same line', end.line)
    if joints[joint].end_site is not None:
        raise BvhError(f'joint "{joints[joint].name}" has a second End Site', end.line)
    cursor.expect("{", '"{"')
    offset = _parse_offset(cursor)
    cursor.expect("}", '"}"')
    joints[joint] = dataclasses.replace(joints[joint], end_site=offset)


def _next_line(text: str, pos: int, line: int) -> tuple[str, int, int, int] | None:
    """The next non-blank line from ``pos``: (stripped text, its line, next pos, next line)."""
    while pos < len(text):
        end = text.find("\n", pos)
        end = len(text) if end < 0 else end
        content, at = text[pos:end].strip(), line
        pos, line = end + 1, line + 1
        if content:
            return content, at, pos, line
    return None


def _header_field(
    text: str, pos: int, line: int, pattern: re.Pattern[str], label: str
) -> tuple[str, int, int, int]:
    """Value of the next non-blank line, which must match: (value, line, next pos, next line)."""
    found = _next_line(text, pos, line)
    if found is None:
        raise BvhError(f'expected "{label}", got end of file', max(line - 1, 1))
    content, at, pos, line = found
    match = pattern.fullmatch(content)
    if match is None:
        shown = content if len(content) <= 40 else content[:37] + "..."
        raise BvhError(f'expected "{label}", got "{shown}"', at)
    return match.group(1), at, pos, line


def _parse_motion(
    text: str, pos: int, line: int, columns: int
) -> tuple[float, npt.NDArray[np.float64]]:
    """Parse Frames, Frame Time and the (N, columns) frames that follow the MOTION line."""
    value, at, pos, line = _header_field(text, pos, line, _FRAMES, "Frames:")
    if not _UINT.fullmatch(value):
        raise BvhError(f'Frames must be a whole number, got "{value}"', at)
    frames = int(value)
    value, at, pos, line = _header_field(text, pos, line, _FRAME_TIME, "Frame Time:")
    frame_time = float(value) if _FLOAT.fullmatch(value) else math.nan
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise BvhError(f'Frame Time must be a positive number, got "{value}"', at)
    return frame_time, _parse_frames(text[pos:], line, frames, columns)


def _parse_frames(
    block: str, first_line: int, frames: int, columns: int
) -> npt.NDArray[np.float64]:
    """(frames, columns) values of the number block, whose first line is ``first_line``."""
    blank = not block or block.isspace()
    if blank and (frames == 0 or columns == 0):
        return np.zeros((frames, columns), dtype=np.float64)
    if blank or columns == 0:
        _locate_frame_error(block, first_line, frames, columns)
    try:
        values = np.loadtxt(io.StringIO(block), dtype=np.float64, comments=None, ndmin=2)
    except ValueError:
        _locate_frame_error(block, first_line, frames, columns)
    if values.shape != (frames, columns) or not np.isfinite(values).all():
        _locate_frame_error(block, first_line, frames, columns)
    return values


def _locate_frame_error(block: str, first_line: int, frames: int, columns: int) -> NoReturn:
    """Raise a BvhError naming the first bad line of a number block that failed to parse."""
    seen, last = 0, first_line
    for line, raw in enumerate(block.split("\n"), start=first_line):
        words = raw.split()
        if not words:
            continue
        if seen == frames:
            raise BvhError(f'more frame lines than "Frames: {frames}" declares', line)
        if len(words) != columns:
            raise BvhError(f"expected {columns} values (one per channel), got {len(words)}", line)
        for word in words:
            if _NON_FINITE.fullmatch(word) or (_FLOAT.fullmatch(word) and math.isinf(float(word))):
                raise BvhError(f'non-finite value "{word}"', line)
            if not _FLOAT.fullmatch(word):
                raise BvhError(f'"{word}" is not a number', line)
        seen, last = seen + 1, line
    if seen < frames:
        raise BvhError(f'file ends after {seen} of the {frames} frames "Frames:" declares', last)
    raise BvhError("malformed frame data", first_line)


def _decode(data: bytes) -> str:
    if b"\x00" in data:
        at = data.index(b"\x00")
        raise BvhError("binary data (NUL byte), not a BVH text file", data.count(b"\n", 0, at) + 1)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        line = data.count(b"\n", 0, err.start) + 1
        raise BvhError(f"not UTF-8 text (byte 0x{data[err.start]:02x})", line) from None


def _parse(text: str) -> Bvh:
    text = text.removeprefix("\ufeff")
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    if not text or text.isspace():
        raise BvhError("file is empty")
    if "\x00" in text:
        raise BvhError("binary data (NUL character), not a BVH text file")
    motion = _MOTION.search(text)
    if motion is None:
        last = _Token(_EOF, text.count("\n", 0, len(text.rstrip())) + 1)
        _parse_hierarchy(_Cursor(_hierarchy_tokens(text, last)))
        raise BvhError("missing MOTION section", last.line)
    motion_line = text.count("\n", 0, motion.start()) + 1
    header = text[: motion.start()]
    joints = _parse_hierarchy(_Cursor(_hierarchy_tokens(header, _Token("MOTION", motion_line))))
    columns = sum(len(joint.channels) for joint in joints)
    frame_time, frames = _parse_motion(text, motion.end() + 1, motion_line + 1, columns)
    return Bvh(joints, frame_time, frames)


def parse_bvh(text: str, source: str | None = None) -> Bvh:
    """Parse BVH text (LF or CRLF). ``source`` names the file in error messages."""
    try:
        return _parse(text)
    except BvhError as err:
        raise BvhError(err.message, err.line, source) from None


def read_bvh(path: str | os.PathLike[str]) -> Bvh:
    """Read a BVH file. Malformed content raises BvhError; a missing file raises OSError."""
    source = os.fspath(path)
    data = Path(path).read_bytes()
    try:
        text = _decode(data)
    except BvhError as err:
        raise BvhError(err.message, err.line, source) from None
    return parse_bvh(text, source)


# ---------------------------------------------------------------------------------------- writing


def _format_vector(values: tuple[float, float, float]) -> str:
    """Shortest round-trip text, so the hierarchy re-reads exactly."""
    return " ".join(repr(float(value)) for value in values)


def _open_lines(joint: BvhJoint, depth: int) -> list[str]:
    indent = "\t" * depth
    keyword = "ROOT" if joint.parent < 0 else "JOINT"
    channels = " ".join([f"CHANNELS {len(joint.channels)}", *joint.channels])
    return [
        f"{indent}{keyword} {joint.name}",
        f"{indent}{{",
        f"{indent}\tOFFSET {_format_vector(joint.offset)}",
        f"{indent}\t{channels}",
    ]


def _close_lines(joint: BvhJoint, depth: int) -> list[str]:
    indent = "\t" * depth
    lines = []
    if joint.end_site is not None:
        offset = _format_vector(joint.end_site)
        lines = [
            f"{indent}\tEnd Site",
            f"{indent}\t{{",
            f"{indent}\t\tOFFSET {offset}",
            f"{indent}\t}}",
        ]
    return [*lines, f"{indent}}}"]


def _format_hierarchy(joints: tuple[BvhJoint, ...]) -> list[str]:
    lines = ["HIERARCHY"]
    open_joints: list[int] = []
    for index, joint in enumerate(joints):
        while open_joints and open_joints[-1] != joint.parent:
            closed = open_joints.pop()
            lines += _close_lines(joints[closed], len(open_joints))
        lines += _open_lines(joint, len(open_joints))
        open_joints.append(index)
    while open_joints:
        closed = open_joints.pop()
        lines += _close_lines(joints[closed], len(open_joints))
    return lines


def _format_frames(motion: npt.NDArray[np.float64], precision: int) -> str:
    """(N, C) motion as N lines of C '%.{precision}f' numbers, formatted in one operation."""
    frames, columns = int(motion.shape[0]), int(motion.shape[1])
    row = " ".join([f"%.{precision}f"] * columns) + "\n"
    return (row * frames) % tuple(motion.ravel().tolist())


def format_bvh(bvh: Bvh, precision: int = 6) -> str:
    """Standard BVH text (LF, tab indents); motion with ``precision`` decimals."""
    if precision < 0:
        raise ValueError(f"precision must be >= 0, got {precision}")
    lines = _format_hierarchy(bvh.joints)
    lines += ["MOTION", f"Frames: {bvh.num_frames}", f"Frame Time: {bvh.frame_time:.8g}"]
    return "\n".join(lines) + "\n" + _format_frames(bvh.motion, precision)


def write_bvh(path: str | os.PathLike[str], bvh: Bvh, precision: int = 6) -> None:
    """Write ``bvh`` as a UTF-8 BVH file with LF line endings."""
    Path(path).write_text(format_bvh(bvh, precision), encoding="utf-8", newline="\n")
