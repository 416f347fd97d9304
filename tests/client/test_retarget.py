"""Retargeting onto other rigs: the identity, bone directions, feet, the built-in maps and rigs,
and the bundled skeleton onto a user's A-pose rig with its own binds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tedi_client.bvh import quat_to_matrix
from tedi_client.records import Skeleton
from tedi_client.retarget import (
    BUILTIN_MAPS,
    Retarget,
    TargetRig,
    builtin_target,
    forward_kinematics,
    matrix_to_quat,
    quat_inv,
    quat_mul,
    quat_normalize,
    quat_rotate,
    read_name_map,
    retarget_for,
)

# carrier > hips (the root) > spine > head; hips > upleg > lowleg > foot, both sides
NAMES: tuple[str, ...] = ("carrier", "hips", "spine", "head", "upleg_l", "lowleg_l", "foot_l")
NAMES += ("upleg_r",)
NAMES += ("lowleg_r", "foot_r")
PARENTS = (-1, 0, 1, 2, 1, 4, 5, 1, 7, 8)
OFFSETS = np.array(
    [
        [2, 0, -3],
        [0, 90, 0],
        [0, 12, 1],
        [0, 25, 0],
        [9, -4, 0],
        [0, -42, 1],
        [0, -40, -2],
        [-9, -4, 0],
        [0, -42, 1],
        [0, -40, -2],
    ],
    dtype=np.float64,
)
LEGS = [4, 5, 6, 7, 8, 9]
SOURCE = Skeleton(NAMES, PARENTS, OFFSETS, root=1, fps=30.0, frames_per_step=(1,), contacts=())
TARGET_NAMES = {s: f"T_{s}" for s in NAMES[1:]}  # the carrier has no counterpart


def axis_angle(v: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors to (..., 4) quaternions (w, x, y, z)."""
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    axis = v / np.maximum(angle, 1e-12)
    return np.concatenate([np.cos(angle / 2), np.sin(angle / 2) * axis], axis=-1)


def smooth_motion(joints: int, n: int = 40, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) root path and (n, J, 4) locals: sums of slow sines, as rotation vectors."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)[:, None, None] / 30.0  # (n, 1, 1)
    amp, freq, phase = rng.normal(0, 0.4, (3, 3, joints, 3))
    rotvec = np.sum(amp * np.sin(2 * np.pi * (0.3 + np.abs(freq)) * t[..., None] + phase), axis=1)
    t1 = t[:, 0, 0]
    root = np.stack([40 * t1, 88 + 3 * np.sin(6 * t1), 5 * np.cos(2 * t1)], axis=-1)
    return root, axis_angle(rotvec)  # (n, 3), (n, J, 4)


def leg_target(extras: bool = False) -> TargetRig:
    """The source's shape without its carrier: legs x1.3, spine and head x0.8, other names.

    extras: a twist joint halving each thigh (upleg to lowleg) and a toe below each foot.
    """
    names = [f"T_{s}" for s in NAMES[1:]]
    parents = [p - 1 for p in PARENTS[1:]]
    offsets = OFFSETS[1:] * np.where(np.isin(np.arange(1, 10), LEGS), 1.3, 0.8)[:, None]
    offsets[0] = OFFSETS[1]
    if not extras:
        return TargetRig(tuple(names), tuple(parents), offsets, root=0)
    names, parents, rows = list(names), list(parents), list(offsets)
    for side in ("l", "r"):
        halve(names, parents, rows, names.index(f"T_lowleg_{side}"), f"T_twist_{side}")
        names.append(f"T_toe_{side}")
        parents.append(names.index(f"T_foot_{side}"))
        rows.append(np.array([0.0, -3.0, 12.0]))
    return TargetRig(tuple(names), tuple(parents), np.array(rows), root=0)


def halve(
    names: list[str], parents: list[int], rows: list[np.ndarray], joint: int, twist: str
) -> None:
    """A twist joint `twist` halfway along the bone to `joint`, which then hangs from it."""
    names.append(twist)
    parents.append(parents[joint])
    rows[joint] = rows[joint] / 2
    rows.append(rows[joint])
    parents[joint] = len(names) - 1


def rebind(rig: TargetRig, world: np.ndarray, rest: np.ndarray | None = None) -> TargetRig:
    """The rig's bind pose (rest locals `rest`, identity if None) with joint frames `world`.

    The bones keep their bind-pose world vectors; each joint's local frame turns to world[j],
    so the bind locals stop being identity and the offsets are seen in the turned frames.
    """
    base = np.tile([1.0, 0, 0, 0], (len(rig.names), 1)) if rest is None else rest
    _, pos = forward_kinematics(rig, np.zeros(3), base)  # (Jt, 3)
    local = np.empty_like(world)
    offsets = np.array(rig.offsets, dtype=np.float64)
    for j, p in enumerate(rig.parents):
        local[j] = world[j] if p < 0 else quat_mul(quat_inv(world[p]), world[j])
        if p >= 0:
            offsets[j] = quat_rotate(quat_inv(world[p]), pos[j] - pos[p])
    return TargetRig(rig.names, rig.parents, offsets, rig.root, local)


def a_pose(joints: int, legs: tuple[int, int], angle: float = 0.3) -> np.ndarray:
    """(J, 4) identity rest locals but the two thighs spread by `angle` about z."""
    rest = np.tile([1.0, 0, 0, 0], (joints, 1))
    rest[legs[0]] = axis_angle(np.array([0, 0, angle]))
    rest[legs[1]] = axis_angle(np.array([0, 0, -angle]))
    return rest


def grounded_motion() -> tuple[np.ndarray, np.ndarray]:
    """Smooth motion lifted so the source feet's lowest height is exactly 0."""
    root, rot = smooth_motion(len(NAMES))
    _, pos = forward_kinematics(SOURCE, root, rot)
    root = root - [0, pos[:, [6, 9], 1].min(), 0]
    return root, rot


def assert_follows(rt: Retarget, names: dict[str, str]) -> None:
    """Every mapped bone points the source bone's way; feet track the source's times scale."""
    root, rot = grounded_motion()
    troot, trot = rt.apply(root, rot)
    _, ps = forward_kinematics(SOURCE, root, rot)
    _, pt = forward_kinematics(rt.target, troot, trot)
    tidx = {s: rt.target.names.index(t) for s, t in names.items()}
    for s, t in tidx.items():
        p = PARENTS[NAMES.index(s)]
        if NAMES[p] not in tidx:
            continue
        vs = ps[:, NAMES.index(s)] - ps[:, p]
        vt = pt[:, t] - pt[:, tidx[NAMES[p]]]
        np.testing.assert_allclose(
            vt / np.linalg.norm(vt, axis=-1, keepdims=True),
            vs / np.linalg.norm(vs, axis=-1, keepdims=True),
            atol=1e-6,
        )
    assert rt.scale == pytest.approx(1.3)
    for foot in ("foot_l", "foot_r"):
        f, ft = NAMES.index(foot), tidx[foot]
        np.testing.assert_allclose(
            pt[:, ft] - pt[:, tidx["hips"]], 1.3 * (ps[:, f] - ps[:, 1]), atol=1e-6
        )
        np.testing.assert_allclose(pt[:, ft], 1.3 * ps[:, f], atol=1e-6)
    assert pt[:, [tidx["foot_l"], tidx["foot_r"]], 1].min() == pytest.approx(0.0, abs=1e-6)


def test_identity_map_onto_the_same_rig_returns_the_input() -> None:
    root, rot = smooth_motion(len(NAMES))
    rt = Retarget(SOURCE, TargetRig.from_rig(SOURCE), {n: n for n in NAMES})
    troot, trot = rt.apply(root, rot)
    assert rt.scale == 1.0
    np.testing.assert_allclose(troot, root, atol=1e-12)
    np.testing.assert_allclose(trot, rot, atol=1e-12)


def test_longer_legs_and_other_names_follow_the_source() -> None:
    assert_follows(Retarget(SOURCE, leg_target(), TARGET_NAMES), TARGET_NAMES)


def test_non_identity_bind_frames_follow_the_source() -> None:
    rng = np.random.default_rng(1)
    rig = leg_target()
    frames = axis_angle(rng.normal(0, 1.0, (len(rig.names), 3)))  # every joint's frame turned
    bound = rebind(rig, frames)
    assert not np.allclose(bound.rest_rotations()[:, 0], 1.0)
    assert_follows(Retarget(SOURCE, bound, TARGET_NAMES), TARGET_NAMES)


def test_a_pose_bind_onto_an_a_pose_source_rest_follows_the_source() -> None:
    rng = np.random.default_rng(2)
    rig = leg_target()
    bound = rebind(rig, axis_angle(rng.normal(0, 1.0, (len(rig.names), 3))), a_pose(9, (3, 6)))
    source_rest = a_pose(len(NAMES), (4, 7))
    rt = Retarget(SOURCE, bound, TARGET_NAMES, source_rest=source_rest)
    assert_follows(rt, TARGET_NAMES)


def test_extra_target_joints_keep_their_rest_and_the_feet_still_follow() -> None:
    rig = leg_target(extras=True)
    rt = Retarget(SOURCE, rig, TARGET_NAMES)
    assert_follows(rt, TARGET_NAMES)
    _, trot = rt.apply(*smooth_motion(len(NAMES)))
    extras = [rig.names.index(n) for n in ("T_twist_l", "T_toe_l", "T_twist_r", "T_toe_r")]
    np.testing.assert_array_equal(trot[:, extras], np.broadcast_to([1.0, 0, 0, 0], (40, 4, 4)))


def test_a_name_map_naming_a_missing_joint_raises() -> None:
    with pytest.raises(ValueError, match="lack"):
        Retarget(SOURCE, leg_target(), {"hips": "T_hips", "tail": "T_tail"})


def test_a_json_file_overrides_and_drops_entries(tmp_path: Path) -> None:
    path = tmp_path / "map.json"
    path.write_text('{"Hips": "Root", "Head": null, "Tail": "tail"}', encoding="utf-8")
    names = read_name_map(path, BUILTIN_MAPS["mixamo"])
    assert names["Hips"] == "Root" and "Head" not in names and names["Tail"] == "tail"
    assert names["Spine"] == "mixamorig:Spine"


def test_quaternions_round_trip_through_matrices() -> None:
    q = axis_angle(np.random.default_rng(3).normal(0, 2.0, (500, 3)))
    back = matrix_to_quat(quat_to_matrix(q))
    np.testing.assert_allclose(back * np.sign(back[:, :1] * q[:, :1]), q, atol=1e-12)
    v = np.array([0.3, -1.0, 2.0])
    np.testing.assert_allclose(quat_rotate(q, v), quat_to_matrix(q) @ v, atol=1e-12)


@pytest.mark.parametrize("rig", sorted(BUILTIN_MAPS))
def test_builtin_maps_name_only_joints_of_the_bundled_skeleton(rig: str) -> None:
    core = pytest.importorskip("tedi_core")
    try:
        names = core.load_model().skeleton.names
    except (OSError, ValueError) as err:  # no bundled checkpoint in this checkout
        pytest.skip(f"the bundled model cannot be loaded: {err}")
    mapping = BUILTIN_MAPS[rig]
    assert set(mapping) <= set(names)
    assert len(set(mapping.values())) == len(mapping)
    assert {"Hips", "Foot_L", "Foot_R", "Head"} <= set(mapping)


@pytest.fixture(scope="module")
def bundled() -> Skeleton:
    """The bundled model's skeleton (bones along their joints' x, as its BVH files have them)
    with the data's mean pose, as GET /skeleton serves them."""
    core = pytest.importorskip("tedi_core")
    from tedi_core.data.features import mean_pose
    from tedi_core.data.rotations import matrix_to_quat as to_quat

    try:
        model = core.load_model()
    except (OSError, ValueError) as err:  # no bundled checkpoint in this checkout
        pytest.skip(f"the bundled model cannot be loaded: {err}")
    skel = model.skeleton
    pose = to_quat(mean_pose(model.normalizer.mean, skel)).double().numpy()
    offsets = np.asarray(skel.offsets, dtype=np.float64)
    return Skeleton(
        tuple(skel.names), tuple(skel.parents), offsets, skel.root, 30.0, (1,), (), pose=pose
    )


def bundled_motion(skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """(60, 3) a root path, (60, J, 4) the mean pose turned by smooth motion at every joint."""
    assert skeleton.pose is not None
    root, turns = smooth_motion(skeleton.num_joints, n=60)
    turns = quat_normalize(turns * np.array([1.0, 0.4, 0.4, 0.4]))
    return root, quat_mul(skeleton.pose[None], turns)


def assert_paths_follow(rt: Retarget, source: Skeleton, joints: tuple[str, ...]) -> None:
    """Every mapped bone points the source bone's way, and the joints' paths (root included)
    are the source's times the retarget's scale."""
    root, rot = bundled_motion(source)
    troot, trot = rt.apply(root, rot)
    _, ps = forward_kinematics(source, root, rot)
    _, pt = forward_kinematics(rt.target, troot, trot)
    tix = {s: rt.target.names.index(t) for s, t in rt.names.items()}
    for s, t in tix.items():
        p = source.parents[source.names.index(s)]
        if p >= 0 and source.names[p] in tix:
            vs = ps[:, source.names.index(s)] - ps[:, p]
            vt = pt[:, t] - pt[:, tix[source.names[p]]]
            cos = np.sum(vs * vt, -1) / np.linalg.norm(vs, axis=-1) / np.linalg.norm(vt, axis=-1)
            assert cos.min() > 1 - 1e-9, s
    for name in joints:
        np.testing.assert_allclose(
            pt[:, tix[name]], rt.scale * ps[:, source.names.index(name)], atol=1e-6 * rt.scale * 100
        )


def test_the_builtin_rigs_stand_in_a_t_pose_facing_z(bundled: Skeleton) -> None:
    rig, names = builtin_target("vrm", bundled, bundled.pose)
    assert rig.rest is None  # identity binds, as VRM's normalized bones
    _, pos = forward_kinematics(rig, rig.offsets[rig.root], rig.rest_rotations())
    at = {n: pos[rig.names.index(n)] for n in rig.names}
    for side, sign in (("left", 1), ("right", -1)):
        arm = at[f"{side}Hand"] - at[f"{side}UpperArm"]
        assert sign * arm[0] > 0.99 * np.linalg.norm(arm)  # straight out to its side
        leg = at[f"{side}Foot"] - at[f"{side}UpperLeg"]
        assert -leg[1] > 0.99 * np.linalg.norm(leg)  # straight down
        assert at[f"{side}Toes"][2] > at[f"{side}Foot"][2]  # the feet point +z
    neck = at["head"] - at["neck"]
    assert neck[1] > 0.99 * np.linalg.norm(neck)
    feet = [at[f"{side}{part}"][1] for side in ("left", "right") for part in ("Foot", "Toes")]
    assert min(feet) == pytest.approx(0.0, abs=1e-9)  # the hips at standing height
    assert set(names) == set(BUILTIN_MAPS["vrm"])


@pytest.mark.parametrize("name", sorted(BUILTIN_MAPS))
def test_the_builtin_rigs_follow_the_bundled_skeleton_exactly(bundled: Skeleton, name: str) -> None:
    rt = retarget_for(bundled, name)
    assert rt.scale == pytest.approx(1.0)
    assert_paths_follow(rt, bundled, ("Hips", "Foot_L", "Foot_R", "Hand_L", "Hand_R", "Head"))
    # the source's rest (its pose matched to the T-pose) comes out as the rig's identity binds
    _, rest = rt.apply(np.zeros((1, 3)), rt._source_rest[None])
    np.testing.assert_allclose(np.abs(rest[0, :, 0]), 1.0, atol=1e-9)


def users_rig(bundled: Skeleton, extras: bool) -> TargetRig:
    """A Mixamo-named rig of the user's: metres, 1.2 times as tall, arms 40 degrees down (an
    A-pose), every joint's frame turned (non-identity binds); extras: a twist joint halving
    each forearm and an end joint below each head and toe."""
    rig, _ = builtin_target("mixamo", bundled, bundled.pose)
    offsets = rig.offsets * 0.012
    down = axis_angle(np.array([0.0, 0.0, -np.radians(40)]))
    for side in ("Left", "Right"):  # the forearm and hand hang 40 degrees lower
        turn = down if side == "Left" else quat_inv(down)
        for joint in ("ForeArm", "Hand"):
            j = rig.names.index(f"mixamorig:{side}{joint}")
            offsets[j] = quat_rotate(turn, offsets[j])
    names, parents, rows = list(rig.names), list(rig.parents), list(offsets)
    if extras:
        for side in ("Left", "Right"):
            hand = names.index(f"mixamorig:{side}Hand")
            halve(names, parents, rows, hand, f"mixamorig:{side}ForeArmTwist")
        for tip in ("Head", "LeftToeBase", "RightToeBase"):
            names.append(f"mixamorig:{tip}_End")
            parents.append(names.index(f"mixamorig:{tip}"))
            rows.append(np.array([0.0, 0.05, 0.05]))
    plain = TargetRig(tuple(names), tuple(parents), np.array(rows), rig.root)
    frames = axis_angle(np.random.default_rng(4).normal(0, 1.0, (len(names), 3)))
    return rebind(plain, frames)


@pytest.mark.parametrize("extras", [False, True])
def test_a_users_a_pose_rig_with_its_own_binds_follows_the_bundled_skeleton(
    bundled: Skeleton, extras: bool
) -> None:
    rig = users_rig(bundled, extras)
    assert not np.allclose(rig.rest_rotations()[:, 0], 1.0)
    rt = retarget_for(bundled, rig)  # the Mixamo map, found by the rig's names
    assert set(rt.names.values()) == set(BUILTIN_MAPS["mixamo"].values())
    assert rt.scale == pytest.approx(0.012)
    assert_paths_follow(rt, bundled, ("Hips", "Foot_L", "Foot_R", "Hand_L", "Hand_R", "Head"))
    root, rot = bundled_motion(bundled)
    troot, trot = rt.apply(root, rot)
    _, ps = forward_kinematics(bundled, root, rot)
    _, pt = forward_kinematics(rt.target, troot, trot)
    feet = [rig.names.index(f"mixamorig:{s}Foot") for s in ("Left", "Right")]
    lowest = ps[:, [bundled.names.index("Foot_L"), bundled.names.index("Foot_R")], 1].min()
    assert pt[:, feet, 1].min() == pytest.approx(0.012 * lowest, abs=1e-6)
    if extras:
        extra = [rig.names.index(n) for n in rig.names if n.endswith(("_End", "Twist"))]
        np.testing.assert_allclose(
            trot[:, extra], np.broadcast_to(rig.rest[extra], trot[:, extra].shape)
        )
