"""What the model knows: its skeleton, its labels and the clips usable by name.

    GET /skeleton    the hierarchy clients build their rig from
    GET /labels      the action and style names (none: an unconditioned model)
    GET /clips       clips usable as primers and guides
    GET /control     what a live command takes: the speed limit and the gaits' speeds

None needs a token: they are the same for every session.
"""

from __future__ import annotations

import asyncio

from fastapi import APIRouter

from tedi_core.data.skeleton import CONTACT_NAMES
from tedi_core.sampling.command import MAX_SPEED
from tedi_server.routes.deps import StateDep
from tedi_server.schemas import ClipOut, ControlInfo, JointOut, LabelsOut, SkeletonOut

router = APIRouter(tags=["model"])


@router.get("/skeleton", response_model=SkeletonOut)
async def skeleton(state: StateDep) -> SkeletonOut:
    """The hierarchy clients build their rig from, and its conventions (units, axes,
    quaternion order: conventions.py); frames list joints in this order."""
    skel = state.model.skeleton
    return SkeletonOut(
        joints=[
            JointOut(name=n, parent=p, offset=tuple(float(v) for v in skel.offsets[j]))
            for j, (n, p) in enumerate(zip(skel.names, skel.parents, strict=True))
        ],
        root=skel.root,
        fps=state.model.config.fps,
        frames_per_step=sorted(state.engine.samplers),
        contacts=list(CONTACT_NAMES),
        units=state.units,
        model_hash=state.model_hash,
        pose=[tuple(q) for q in state.rigs.pose.tolist()],
        rigs=list(state.rigs.builtin),
    )


@router.get("/labels", response_model=LabelsOut)
async def model_labels(state: StateDep) -> LabelsOut:
    """The action and style names the model knows (none: it takes no labels)."""
    engine, vocab = state.engine, state.model.config.vocabulary
    return LabelsOut(
        conditioned=engine.conditioned,
        actions=list(vocab.actions),
        styles=list(vocab.styles),
        guidance=engine.samplers[min(engine.samplers)].guidance,
    )


@router.get("/control", response_model=ControlInfo)
async def control_info(state: StateDep) -> ControlInfo:
    """What PUT /sessions/{id}/control takes: the fastest velocity and each gait's real speed
    (units per second of the skeleton's units; a gait is picked by the commanded speed)."""
    model = state.model
    size = model.skeleton.size()
    gaits = state.engine.samplers[min(state.engine.samplers)].gaits
    return ControlInfo(
        max_speed=MAX_SPEED * size,
        gaits={} if gaits is None else {name: speed * size for name, speed in gaits.gaits},
        size=size,
        fps=model.config.fps,
    )


@router.get("/clips", response_model=list[ClipOut])
async def clips(state: StateDep) -> list[ClipOut]:
    """Clips usable by name as primers and guides."""
    fps = state.model.config.fps
    listing = await asyncio.to_thread(state.clips.listing)
    return [ClipOut(name=e.name, frames=n, seconds=n / fps, source=e.source) for e, n in listing]
