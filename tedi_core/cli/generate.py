"""`tedi-generate`: write a generated motion to BVH or NPZ, from a primer or from a cold start.

Guides (`--guide FILE.bvh@FRAME`) and a trajectory (`--trajectory FILE.json`) steer the stream
(tedi_core/sampling/inpainting.py); with a conditioned model `--action`, `--style` and
`--switch N:ACTION[:STYLE]` choose its labels (tedi_core/sampling/sampler.py, "Labels") and
`--guidance` the classifier-free guidance scale. Planted feet are held by the foot lock
(tedi_core/sampling/footlock.py) unless `--no-foot-lock`.
A `.glb` output is binary glTF in metres (tedi_client/gltf.py); `--rig` writes the BVH or glTF
on another rig (tedi_client/retarget.py: a built-in one, or a character's file). A `.npz` output
holds `features` (N, C) raw, as generated, `root_positions` (N, 3), `rotations_quat` (N, J, 4)
local rotations as w, x, y, z (after the foot lock), `fps` and `joint_names` (J,).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from torch import Tensor
from tqdm import tqdm

from tedi_core.cli import add_version
from tedi_core.data.bvh import BvhError, read_bvh, write_bvh
from tedi_core.data.motion import Motion
from tedi_core.data.primer import primer_from_bvh
from tedi_core.data.rotations import matrix_to_quat
from tedi_core.evaluation.metrics import summary
from tedi_core.evaluation.render import filmstrip
from tedi_core.model.advice import check_guidance
from tedi_core.model.checkpoint import CheckpointError, TediModel, load_model
from tedi_core.sampling.footlock import FootLockConfig
from tedi_core.sampling.generate import decode_generated, generate_features
from tedi_core.sampling.inpainting import Guide, Trajectory, trajectory_from_json

DEFAULT_SECONDS = 20.0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tedi-generate",
        description="Generate an endless-style motion with the rolling TEDi buffer and write it "
        "as BVH (or NPZ when --out ends with .npz). Prints sanity figures (NaN, root height, "
        "joint speed per window, foot skate).",
    )
    add_version(parser)
    parser.add_argument(
        "--out", required=True, help="BVH file to write, .npz for arrays, .glb for binary glTF"
    )
    parser.add_argument("--checkpoint", help="model checkpoint (default: the bundled model)")
    parser.add_argument("--primer", help="BVH clip of the model's skeleton to continue from")
    length = parser.add_mutually_exclusive_group()
    length.add_argument("--seconds", type=float, help=f"length (default {DEFAULT_SECONDS:g})")
    length.add_argument("--frames", type=int, help="length in frames, instead of --seconds")
    parser.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    parser.add_argument(
        "--frames-per-step",
        type=int,
        default=1,
        help="frames popped per forward pass, as trained (default 1)",
    )
    parser.add_argument(
        "--guide",
        action="append",
        default=[],
        metavar="FILE.bvh@FRAME",
        help="a clip of the model's skeleton to perform from output frame FRAME (repeatable)",
    )
    parser.add_argument(
        "--trajectory",
        metavar="FILE.json",
        help='root path to follow: {"start": n, "xz": [[x, z], ...], "height": [...]}',
    )
    parser.add_argument(
        "--temperature",
        type=float,
        help="noise scale on the hot buffer levels (default: the model's advice, 1.25 for the "
        "bundled model; 1 is the exact posterior)",
    )
    parser.add_argument(
        "--smoothing",
        type=int,
        help="output smoothing half-width in frames, using the buffer's lookahead, with the "
        "model's filter (default: the model's advice, 6 frames of a 5 Hz low-pass for the "
        "bundled model; 0: the raw predictions)",
    )
    parser.add_argument(
        "--action", help="action label of every frame (a conditioned model's; default: none)"
    )
    parser.add_argument(
        "--style", help="style label of every frame (a conditioned model's; default: none)"
    )
    parser.add_argument(
        "--switch",
        action="append",
        default=[],
        metavar="N:ACTION[:STYLE]",
        help="from output frame N on, the frames carry ACTION (and STYLE; omitted: the style "
        "in force is kept; an empty name: no label); the buffer plans the change over the K "
        "frames before N (repeatable)",
    )
    parser.add_argument(
        "--guidance",
        type=float,
        help="classifier-free guidance scale in [0, 10] (default: the model's advice, else 1; "
        "a scale other than 1 costs a second network pass per step while labels are set)",
    )
    parser.add_argument(
        "--no-foot-lock",
        action="store_true",
        help="write the legs as generated: no contact-driven foot lock (on by default, it keeps "
        "planted feet in place; guide frames are never changed)",
    )
    parser.add_argument(
        "--rig",
        metavar="NAME|FILE",
        help="write the BVH or .glb on another rig: mixamo, vrm or ue5 (T-pose, identity "
        "binds), or a character's .glb, .gltf, .bvh or rig .json (not for .npz)",
    )
    parser.add_argument("--filmstrip", metavar="PNG", help="also draw the motion as a filmstrip")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        model = load_model(args.checkpoint)
        fps = model.config.fps
        primer = None
        if args.primer:
            primer = primer_from_bvh(read_bvh(args.primer), model.skeleton, fps)
        frames = output_frames(args.frames, args.seconds, fps)
        guides = [load_guide(spec, model) for spec in args.guide]
        labels, switches = label_plan(args.action, args.style, args.switch, model)
        if args.guidance is not None:
            check_guidance(args.guidance)
        trajectory = load_trajectory(args.trajectory) if args.trajectory else None
        with tqdm(total=frames, desc="generating", unit="frame", file=sys.stderr) as bar:
            features = generate_features(
                model,
                frames,
                args.seed,
                primer,
                args.frames_per_step,
                on_step=bar.update,
                guides=guides,
                trajectory=trajectory,
                temperature=args.temperature,
                smoothing=args.smoothing,
                labels=labels,
                switches=switches,
                guidance=args.guidance,
            )
        lock = None if args.no_foot_lock else FootLockConfig()
        motion = decode_generated(model, features, primer, lock, guides)
        if args.rig is not None:
            if args.out.endswith(".npz"):
                raise ValueError("--rig writes a BVH or .glb file, not .npz")
            write_on_rig(args.out, motion, model, args.rig)
        elif args.out.endswith(".npz"):
            write_npz(args.out, features, motion)
        elif args.out.lower().endswith(".glb"):
            write_glb(args.out, motion, str(model.metadata.get("units", "cm")))
        else:
            write_bvh(args.out, motion.to_bvh())
        if args.filmstrip:
            filmstrip(
                motion,
                args.filmstrip,
                panels=12,
                rows=2,
                title=f"{args.primer or 'cold start'}, seed {args.seed}",
            )
    except (BvhError, CheckpointError, FileNotFoundError, ValueError) as err:
        print(f"tedi-generate: error: {err}", file=sys.stderr)
        return 2
    figures = {
        "out": args.out,
        "seed": args.seed,
        "primer": args.primer,
        "foot_lock": not args.no_foot_lock,
        **({"action": args.action, "style": args.style} if labels is not None else {}),
        **summary(motion),
    }
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        for key, value in figures.items():
            print(f"{key}: {value}")
    return 0


def output_frames(frames: int | None, seconds: float | None, fps: float) -> int:
    if frames is None:
        return max(1, round((DEFAULT_SECONDS if seconds is None else seconds) * fps))
    if frames < 1:
        raise ValueError(f"--frames must be at least 1, got {frames}")
    return frames


def load_guide(spec: str, model: TediModel) -> Guide:
    """`FILE.bvh@FRAME` -> the clip's features as a Guide starting at output frame FRAME."""
    path, sep, frame = spec.rpartition("@")
    if not sep or not path or not frame.lstrip("-").isdigit():
        raise ValueError(f"--guide {spec!r}: expected FILE.bvh@FRAME, FRAME an integer")
    try:
        clip = primer_from_bvh(read_bvh(path), model.skeleton, model.config.fps)
    except ValueError as err:  # BvhError is a ValueError too
        raise ValueError(f"--guide {path}: {err}") from err
    return Guide(clip.features, int(frame))


def label_plan(
    action: str | None, style: str | None, specs: Sequence[str], model: TediModel
) -> tuple[Tensor | None, list[tuple[int, Tensor]]]:
    """The (2,) ids of --action/--style (None: none given) and each --switch as (frame, ids),
    sorted by frame; ValueError (LabelError) naming the labels the model knows."""
    vocab = model.config.vocabulary
    if action is None and style is None and not specs:
        return None, []
    labels = vocab.encode(action, style)
    switches, current = [], labels
    for frame, name, style_name in sorted(parse_switch(spec) for spec in specs):
        ids = current.clone()
        ids[0] = vocab.id("action", name)
        if style_name is not None:
            ids[1] = vocab.id("style", style_name)
        switches.append((frame, ids))
        current = ids
    return labels, switches


def parse_switch(spec: str) -> tuple[int, str, str | None]:
    """`N:ACTION[:STYLE]` -> (N, ACTION, STYLE or None when omitted)."""
    frame, sep, rest = spec.partition(":")
    if not sep or not frame.isdigit():
        raise ValueError(f"--switch {spec!r}: expected N:ACTION[:STYLE], N a frame >= 0")
    action, sep, style = rest.partition(":")
    return int(frame), action, style if sep else None


def load_trajectory(path: str) -> Trajectory:
    try:
        data = json.loads(Path(path).read_text())
        return trajectory_from_json(data)
    except ValueError as err:  # json.JSONDecodeError is a ValueError
        raise ValueError(f"--trajectory {path}: {err}") from err


def write_npz(path: str, features: Tensor, motion: Motion) -> None:
    np.savez(
        path,
        features=features.float().numpy(),
        root_positions=motion.root_positions.numpy(),
        rotations_quat=matrix_to_quat(motion.rotations).numpy(),
        fps=np.float64(motion.fps),
        joint_names=np.array(motion.skeleton.names),
    )


def write_on_rig(path: str, motion: Motion, model: TediModel, rig: str) -> None:
    """The motion retargeted onto `rig` (a built-in rig's name or a rig file), written by the
    client's recording writer (tedi_client/recording.py: .glb, else BVH)."""
    from tedi_client.frames import Frame  # the client distribution: only this path needs it
    from tedi_client.recording import write_recording
    from tedi_client.records import Skeleton as ClientSkeleton
    from tedi_client.retarget import BUILTIN_MAPS, retarget_for
    from tedi_client.rigs import load_rig
    from tedi_core.data.features import mean_pose

    skel = motion.skeleton
    source = ClientSkeleton(
        names=tuple(skel.names),
        parents=tuple(skel.parents),
        offsets=np.asarray(skel.offsets, dtype=np.float64),
        root=skel.root,
        fps=motion.fps,
        frames_per_step=tuple(model.config.frames_per_step),
        contacts=(),
        units=str(model.metadata.get("units", "cm")),
        pose=matrix_to_quat(mean_pose(model.normalizer.mean, skel)).double().numpy(),
    )
    target = rig if rig in BUILTIN_MAPS else load_rig(rig)
    quats = matrix_to_quat(motion.rotations).float().numpy()  # (N, J, 4) w, x, y, z
    root = motion.root_positions.float().numpy()  # (N, 3)
    none = np.zeros(0, np.float32)
    frames = [
        Frame(i, i / motion.fps, root[i], quats[i], none, None, 0.0) for i in range(len(quats))
    ]
    write_recording(path, source, frames, retarget_for(source, target))


def write_glb(path: str, motion: Motion, units: str) -> None:
    """The motion as binary glTF, in metres, by the client's writer (tedi_client/gltf.py)."""
    from tedi_client.gltf import motion_glb  # the client distribution: only this path needs it

    quats = matrix_to_quat(motion.rotations).double().numpy()  # (N, J, 4) w, x, y, z
    root = motion.root_positions.double().numpy()  # (N, 3)
    Path(path).write_bytes(motion_glb(motion.skeleton, root, quats, motion.fps, units))


if __name__ == "__main__":
    sys.exit(main())
