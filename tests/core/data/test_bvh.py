"""Tests for tedi_core.data.bvh: shared-clip round trips, malformed files, channel bookkeeping."""

from __future__ import annotations

import contextlib
import pickle
import random
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tedi_core.data.bvh import Bvh, BvhError, BvhJoint, format_bvh, parse_bvh, read_bvh, write_bvh

BAD_BVH = Path(__file__).parent / "bad_bvh"
ROUND_TRIP_ATOL = 1e-4

# A two-joint skeleton with 6 + 3 channels; bad_bvh/ holds broken variants of it.
GOOD = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Spine
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 5 0
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 90 0 0 0 0 1 2 3
1 91 0 0 0 0 4 5 6
"""
GOOD_MOTION = [[0, 90, 0, 0, 0, 0, 1, 2, 3], [1, 91, 0, 0, 0, 0, 4, 5, 6]]

# One skeleton exercising every channel layout: positions after rotations, 0 and 1 channels.
MIXED = """HIERARCHY
ROOT root
{
  OFFSET 1 2 3
  CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
  JOINT three
  {
    OFFSET 0 1 0
    CHANNELS 3 Xrotation Zrotation Yrotation
    JOINT none
    {
      OFFSET 0 2 0
      CHANNELS 0
      End Site
      {
        OFFSET 0 0.5 0
      }
    }
  }
  JOINT six
  {
    OFFSET -1 0 0
    CHANNELS 6 Zrotation Yrotation Xrotation Zposition Xposition Yposition
    JOINT one
    {
      OFFSET 0 0 1
      CHANNELS 1 Yrotation
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.01
0 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15
100 101 102 103 104 105 106 107 108 109 110 111 112 113 114 115
"""

# file name -> (line the error names, fragment of its message)
EXPECTED: dict[str, tuple[int | None, str]] = {
    "binary_garbage.bvh": (3, "binary data"),
    "channels_count_mismatch.bvh": (9, "CHANNELS 6 is followed by 3 names"),
    "channels_count_not_number.bvh": (9, 'CHANNELS count must be 0 to 6, got "three"'),
    "channels_missing.bvh": (9, 'expected CHANNELS, got "End"'),
    "channels_repeated.bvh": (9, 'channel "Zrotation" listed twice'),
    "channels_too_many.bvh": (9, 'CHANNELS count must be 0 to 6, got "7"'),
    "channels_unknown_name.bvh": (9, 'unknown channel "Xrot"'),
    "duplicate_joint_name.bvh": (6, 'duplicate joint name "Hips" (first at line 2)'),
    "empty.bvh": (None, "file is empty"),
    "end_site_offset_nan.bvh": (12, '"nan" is not a finite number'),
    "end_without_site.bvh": (10, '"End" must be followed by "Site"'),
    "frame_time_missing.bvh": (18, 'expected "Frame Time:", got "0 90 0'),
    "frame_time_negative.bvh": (18, "Frame Time must be a positive number"),
    "frame_time_text.bvh": (18, 'Frame Time must be a positive number, got "fast"'),
    "frame_time_zero.bvh": (18, 'Frame Time must be a positive number, got "0"'),
    "frames_missing.bvh": (17, 'expected "Frames:", got "Frame Time: 0.0333333"'),
    "frames_negative.bvh": (17, 'Frames must be a whole number, got "-2"'),
    "frames_not_number.bvh": (17, 'Frames must be a whole number, got "two"'),
    "latin1_joint_name.bvh": (6, "not UTF-8 text (byte 0xfc)"),
    "missing_closing_brace.bvh": (15, 'expected JOINT, End Site or "}", got "MOTION"'),
    "missing_motion.bvh": (15, "missing MOTION section"),
    "missing_offset.bvh": (8, 'expected OFFSET, got "CHANNELS"'),
    "misspelt_motion.bvh": (16, 'expected MOTION, got "MOTON"'),
    "motion_comma_decimal.bvh": (20, '"4,5" is not a number'),
    "motion_extra_lines.bvh": (20, 'more frame lines than "Frames: 1" declares'),
    "motion_fewer_frames.bvh": (20, "file ends after 2 of the 3 frames"),
    "motion_header_eof.bvh": (16, 'expected "Frames:", got end of file'),
    "motion_inf.bvh": (19, 'non-finite value "-inf"'),
    "motion_nan.bvh": (20, 'non-finite value "NaN"'),
    "motion_overflow.bvh": (20, 'non-finite value "1e999"'),
    "motion_short_last_line.bvh": (20, "expected 9 values (one per channel), got 4"),
    "motion_text.bvh": (20, '"abc" is not a number'),
    "motion_underscore_number.bvh": (19, '"9_0" is not a number'),
    "motion_wrong_count.bvh": (19, "expected 9 values (one per channel), got 10"),
    "motion_wrong_count_crlf.bvh": (19, "expected 9 values (one per channel), got 10"),
    "no_root.bvh": (2, 'expected ROOT, got "JOINT"'),
    "not_hierarchy.bvh": (1, 'expected HIERARCHY, got "HIERACHY"'),
    "offset_text.bvh": (8, '"ten" is not a finite number'),
    "offset_two_numbers.bvh": (8, "OFFSET needs 3 numbers, got 2"),
    "root_without_name.bvh": (2, "ROOT without a name"),
    "truncated_hierarchy.bvh": (9, 'expected JOINT, End Site or "}", got end of file'),
    "two_end_sites.bvh": (14, 'joint "Spine" has a second End Site'),
    "two_roots.bvh": (16, "a second ROOT: only one skeleton per file is supported"),
    "unknown_keyword.bvh": (6, 'expected JOINT, End Site or "}", got "JONT"'),
    "whitespace_only.bvh": (None, "file is empty"),
}


def read_clips(paths: list[Path]) -> list[tuple[Path, Bvh]]:
    if not paths:
        pytest.skip("shared data absent: no BVH files there (set TEDI_SHARED_DATA)")
    return [(path, read_bvh(path)) for path in paths]


@pytest.fixture(scope="module")
def bandai_clips(bandai_files: list[Path]) -> list[tuple[Path, Bvh]]:
    return read_clips(bandai_files)


@pytest.fixture(scope="module")
def cmu_clips(cmu_files: list[Path]) -> list[tuple[Path, Bvh]]:
    return read_clips(cmu_files)


def assert_same_clip(actual: Bvh, expected: Bvh, atol: float = 0.0) -> None:
    assert actual.joints == expected.joints
    assert actual.frame_time == pytest.approx(expected.frame_time, rel=1e-7)
    np.testing.assert_allclose(actual.motion, expected.motion, rtol=0, atol=atol)


def assert_round_trips(bvh: Bvh) -> None:
    assert_same_clip(parse_bvh(format_bvh(bvh)), bvh, atol=ROUND_TRIP_ATOL)


# ------------------------------------------------------------------------- shared clips


@pytest.mark.slow
def test_every_bandai_namco_clip_round_trips(bandai_clips: list[tuple[Path, Bvh]]) -> None:
    for path, bvh in bandai_clips:
        assert len(bvh.joints) == 22, path
        assert all(len(joint.channels) == 6 for joint in bvh.joints), path
        assert bvh.fps == pytest.approx(30.0, rel=1e-4), path
        assert bvh.motion.shape == (bvh.num_frames, 22 * 6), path
        assert_round_trips(bvh)


def test_cmu_clips_with_crlf_and_mixed_channels_round_trip(
    cmu_clips: list[tuple[Path, Bvh]],
) -> None:
    for path, bvh in cmu_clips:
        assert b"\r\n" in path.read_bytes()
        assert len(bvh.joints) == 31
        assert {len(joint.channels) for joint in bvh.joints} == {3, 6}
        assert bvh.fps == pytest.approx(120.0, rel=1e-3)
        assert_round_trips(bvh)


def test_cmu_root_reports_positions_and_zyx_rotations(cmu_clips: list[tuple[Path, Bvh]]) -> None:
    for _, bvh in cmu_clips:
        assert bvh.names[0] == "Hips"
        assert bvh.position_columns(0) == (0, 1, 2)
        assert bvh.rotation_order(0) == "ZYX"
        assert bvh.position_columns(1) is None
        assert bvh.channel_start[1] == 6


# ------------------------------------------------------------------------- malformed input


def test_every_bad_file_has_an_expected_error() -> None:
    assert sorted(path.name for path in BAD_BVH.iterdir()) == sorted(EXPECTED)


@pytest.mark.parametrize("name", sorted(path.name for path in BAD_BVH.iterdir()))
def test_malformed_file_raises_bvh_error_naming_its_line(name: str) -> None:
    line, fragment = EXPECTED[name]
    with pytest.raises(BvhError) as caught:
        read_bvh(BAD_BVH / name)
    err = caught.value
    assert (err.line, err.source) == (line, str(BAD_BVH / name))
    assert fragment in err.message
    where = f"{BAD_BVH / name}" if line is None else f"{BAD_BVH / name}, line {line}"
    assert str(err) == f"{where}: {err.message}"


def test_error_message_reads_source_line_then_problem() -> None:
    text = GOOD.replace("\t\tOFFSET 0 10 0\n", "")
    with pytest.raises(BvhError) as caught:
        parse_bvh(text, source="clip.bvh")
    assert str(caught.value) == 'clip.bvh, line 8: expected OFFSET, got "CHANNELS"'
    assert isinstance(caught.value, ValueError)


def test_bvh_error_survives_pickling() -> None:
    err = BvhError("bad", 3, "a.bvh")
    again = pickle.loads(pickle.dumps(err))
    assert (str(again), again.line, again.source) == ("a.bvh, line 3: bad", 3, "a.bvh")


def test_binary_garbage_raises_bvh_error(tmp_path: Path) -> None:
    path = tmp_path / "garbage.bvh"
    path.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(BvhError, match="binary data"):
        read_bvh(path)


def test_non_utf8_bytes_raise_bvh_error_with_their_line(tmp_path: Path) -> None:
    path = tmp_path / "latin1.bvh"
    path.write_bytes(b"HIERARCHY\r\nROOT \xff\xfe\r\n")
    with pytest.raises(BvhError, match=r"line 2: not UTF-8"):
        read_bvh(path)


def test_empty_file_raises_bvh_error_without_a_line(tmp_path: Path) -> None:
    path = tmp_path / "empty.bvh"
    path.write_bytes(b"")
    with pytest.raises(BvhError) as caught:
        read_bvh(path)
    assert caught.value.line is None
    assert str(caught.value) == f"{path}: file is empty"


def test_truncating_a_good_file_anywhere_raises_only_bvh_error() -> None:
    for end in range(len(GOOD.rstrip())):
        try:
            parse_bvh(GOOD[:end])
        except BvhError:
            continue
        # a cut inside the last frame's final number still leaves a valid clip
        assert end > GOOD.rindex("\n", 0, len(GOOD) - 1)


def test_corrupting_one_character_raises_only_bvh_error() -> None:
    rng = random.Random(0)
    for _ in range(500):
        at = rng.randrange(len(GOOD))
        text = GOOD[:at] + rng.choice("x{}\n -.9e\x00\ufffd") + GOOD[at + 1 :]
        with contextlib.suppress(BvhError):
            parse_bvh(text)


# ------------------------------------------------------------------------- accepted syntax


def test_crlf_file_parses_identically_to_lf(tmp_path: Path) -> None:
    crlf, lf = tmp_path / "crlf.bvh", tmp_path / "lf.bvh"
    crlf.write_bytes(GOOD.replace("\n", "\r\n").encode())
    lf.write_bytes(GOOD.encode())
    assert_same_clip(read_bvh(crlf), read_bvh(lf))


def test_spaces_blank_lines_and_header_whitespace_are_accepted() -> None:
    text = (
        GOOD.replace("\t", "    ")
        .replace("Frames: 2", "  Frames :\t2  ")
        .replace("Frame Time: 0.0333333", "\nFrame   Time:0.0333333")
        .replace("0 90 0", "\t0\t 90   0")
    )
    bvh = parse_bvh(text + "\n\n   \n")
    assert_same_clip(bvh, parse_bvh(GOOD))
    np.testing.assert_array_equal(bvh.motion, GOOD_MOTION)


def test_utf8_byte_order_mark_is_ignored(tmp_path: Path) -> None:
    path = tmp_path / "bom.bvh"
    path.write_bytes(b"\xef\xbb\xbf" + GOOD.encode())
    assert_same_clip(read_bvh(path), parse_bvh(GOOD))


def test_exotic_float_formats_parse_exactly() -> None:
    text = GOOD.replace("0 90 0 0 0 0 1 2 3", "1 -0 1.5e-06 1E+03 .5 +2. -.25 3e0 7")
    text = text.replace("OFFSET 0 10 0", "OFFSET -1.5E-2 .25 +4.")
    bvh = parse_bvh(text)
    np.testing.assert_array_equal(bvh.motion[0], [1, -0.0, 1.5e-06, 1e3, 0.5, 2, -0.25, 3, 7])
    assert np.signbit(bvh.motion[0, 1])
    assert bvh.joints[1].offset == (-0.015, 0.25, 4.0)


@pytest.mark.parametrize("number", ["١", "1_0", "0x1", "1e", "nan"])
def test_offsets_accept_only_plain_finite_ascii_decimals(number: str) -> None:
    with pytest.raises(BvhError, match=f'line 8: "{number}" is not a finite number'):
        parse_bvh(GOOD.replace("OFFSET 0 10 0", f"OFFSET 0 {number} 0"))


def test_zero_frame_clip_parses_and_round_trips() -> None:
    bvh = parse_bvh(GOOD.split("Frames:")[0] + "Frames: 0\nFrame Time: 0.04\n")
    assert bvh.motion.shape == (0, 9)
    assert_round_trips(bvh)


# ------------------------------------------------------------------------- channel layout


def test_each_joint_reports_its_own_rotation_order() -> None:
    bvh = parse_bvh(MIXED)
    assert [bvh.rotation_order(j) for j in range(5)] == ["YXZ", "XZY", "", "ZYX", "Y"]


def test_channel_start_and_position_columns_follow_file_order() -> None:
    bvh = parse_bvh(MIXED)
    assert bvh.names == ["root", "three", "none", "six", "one"]
    np.testing.assert_array_equal(bvh.parents, [-1, 0, 1, 0, 3])
    np.testing.assert_array_equal(bvh.channel_start, [0, 6, 9, 9, 15])
    assert bvh.num_channels == 16
    assert bvh.position_columns(0) == (0, 1, 2)
    assert bvh.position_columns(3) == (13, 14, 12)  # file order is Z, X, Y position
    assert bvh.position_columns(1) is None
    np.testing.assert_array_equal(bvh.offsets[3], [-1, 0, 0])
    assert bvh.joints[2].end_site == (0.0, 0.5, 0.0)
    assert bvh.joints[4].end_site is None


def test_joint_channels_is_a_view_of_that_joints_columns() -> None:
    bvh = parse_bvh(MIXED)
    six = bvh.joint_channels(3)
    np.testing.assert_array_equal(six, [[9, 10, 11, 12, 13, 14], [109, 110, 111, 112, 113, 114]])
    assert np.shares_memory(six, bvh.motion)
    assert bvh.joint_channels(2).shape == (2, 0)
    np.testing.assert_array_equal(bvh.joint_channels(4), [[15], [115]])


def test_cached_skeleton_arrays_are_read_only() -> None:
    bvh = parse_bvh(MIXED)
    with pytest.raises(ValueError, match="read-only"):
        bvh.parents[0] = 3


def test_with_motion_keeps_hierarchy_and_replaces_frames() -> None:
    bvh = parse_bvh(GOOD)
    frames = np.arange(3 * 9, dtype=np.float64).reshape(3, 9)
    longer = bvh.with_motion(frames)
    assert longer.joints == bvh.joints
    assert (longer.num_frames, longer.frame_time) == (3, bvh.frame_time)
    np.testing.assert_array_equal(longer.motion, frames)
    assert bvh.with_motion(frames, frame_time=0.5).fps == 2.0
    np.testing.assert_array_equal(bvh.motion, GOOD_MOTION)


def test_with_motion_rejects_a_wrong_channel_count() -> None:
    with pytest.raises(ValueError, match=r"shape \(N, 9\)"):
        parse_bvh(GOOD).with_motion(np.zeros((3, 8)))


# ------------------------------------------------------------------------- construction


def joint(name: str, parent: int, channels: tuple[str, ...] = ()) -> BvhJoint:
    return BvhJoint(name, parent, (0.0, 0.0, 0.0), channels)


def test_joint_stores_offsets_as_float_tuples() -> None:
    loose: dict[str, Any] = {"offset": [1, np.float32(2), 3], "channels": ["Xrotation"]}
    made = BvhJoint("a", -1, end_site=[0, 1, 0], **loose)  # type: ignore[arg-type]
    assert made == BvhJoint("a", -1, (1.0, 2.0, 3.0), ("Xrotation",), (0.0, 1.0, 0.0))
    assert all(type(value) is float for value in made.offset)


def test_constructor_rejects_joints_out_of_depth_first_order() -> None:
    joints = (joint("a", -1), joint("b", 0), joint("c", 0), joint("d", 1))
    with pytest.raises(ValueError, match="depth-first"):
        Bvh(joints, 0.1, np.zeros((1, 0)))


@pytest.mark.parametrize(
    ("joints", "frame_time", "motion", "match"),
    [
        ((joint("a", 0),), 0.1, np.zeros((1, 0)), "root"),
        ((joint("a", -1), joint("a", 0)), 0.1, np.zeros((1, 0)), "unique"),
        ((joint("a", -1),), 0.0, np.zeros((1, 0)), "frame_time"),
        ((joint("a", -1, ("Xrotation",)),), 0.1, np.zeros((1, 2)), r"shape \(N, 1\)"),
        ((joint("a", -1, ("Xrotation",)),), 0.1, np.full((1, 1), np.nan), "non-finite"),
    ],
)
def test_constructor_rejects_inconsistent_clips(
    joints: tuple[BvhJoint, ...], frame_time: float, motion: np.ndarray, match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        Bvh(joints, frame_time, motion)


@pytest.mark.parametrize(
    ("name", "channels", "match"),
    [
        ("a b{", (), "cannot be written"),
        ("", (), "cannot be written"),
        ("a", ("Xrot",), "unknown channel"),
        ("a", ("Xrotation", "Xrotation"), "listed twice"),
    ],
)
def test_joint_rejects_unwritable_names_and_bad_channels(
    name: str, channels: tuple[str, ...], match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        joint(name, -1, channels)


# ------------------------------------------------------------------------- writing


def test_format_bvh_writes_standard_tab_indented_text() -> None:
    expected = (
        "HIERARCHY\nROOT Hips\n{\n"
        "\tOFFSET 0.0 0.0 0.0\n"
        "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
        "\tJOINT Spine\n\t{\n"
        "\t\tOFFSET 0.0 10.0 0.0\n"
        "\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n"
        "\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 0.0 5.0 0.0\n\t\t}\n"
        "\t}\n}\n"
        "MOTION\nFrames: 2\nFrame Time: 0.0333333\n"
        "0.00 90.00 0.00 0.00 0.00 0.00 1.00 2.00 3.00\n"
        "1.00 91.00 0.00 0.00 0.00 0.00 4.00 5.00 6.00\n"
    )
    assert format_bvh(parse_bvh(GOOD), precision=2) == expected


def test_format_bvh_writes_frame_time_with_eight_significant_digits() -> None:
    text = format_bvh(parse_bvh(GOOD).with_motion(np.zeros((1, 9)), frame_time=1 / 30))
    assert "\nFrame Time: 0.033333333\n" in text


def test_mixed_skeleton_round_trips_exactly_in_structure() -> None:
    assert_round_trips(parse_bvh(MIXED))


def test_write_then_read_reproduces_the_clip_with_lf_endings(tmp_path: Path) -> None:
    bvh = parse_bvh(MIXED).with_motion(np.random.default_rng(0).normal(size=(4, 16)) * 100)
    path = tmp_path / "out.bvh"
    write_bvh(path, bvh)
    assert b"\r" not in path.read_bytes()
    assert_same_clip(read_bvh(path), bvh, atol=ROUND_TRIP_ATOL)


def test_negative_precision_is_rejected() -> None:
    with pytest.raises(ValueError, match="precision"):
        format_bvh(parse_bvh(GOOD), precision=-1)
