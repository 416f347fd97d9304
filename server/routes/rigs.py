"""A session's own rig: upload it once, then stream on it with ?rig=session (rigs.py).

    PUT    /sessions/{id}/rig    the rig (joints, offsets, binds) and the joint name map
    DELETE /sessions/{id}/rig    forget it

The rig is part of the session's snapshot (as uploaded), so it moves with the session: after
a drain, a crash's recovery or a snapshot restored elsewhere, ?rig=session streams on.
"""

from __future__ import annotations

from fastapi import APIRouter, Response

from tedi_server import errors
from tedi_server.errors import ApiError
from tedi_server.routes.deps import SESSION_ERRORS, SessionDep, StateDep
from tedi_server.schemas import RigInput, RigSet

router = APIRouter(prefix="/sessions/{session_id}", tags=["control"])


@router.put("/rig", response_model=RigSet, responses=errors.responses(*SESSION_ERRORS))
async def set_rig(state: StateDep, session: SessionDep, body: RigInput) -> RigSet:
    """Retarget this session's streams that ask ?rig=session onto this rig from now on."""
    try:
        rig = state.rigs.uploaded(body.model_dump())
    except ValueError as err:
        raise ApiError(422, f"rig: {err}") from None
    session.rig = rig
    session.touch()
    retarget = rig.retarget
    return RigSet(
        joints=len(retarget.target.names),
        mapped=retarget.names,
        root=retarget.target.names[retarget.target.root],
        scale=retarget.scale,
    )


@router.delete("/rig", status_code=204, responses=errors.responses(*SESSION_ERRORS))
async def delete_rig(session: SessionDep) -> Response:
    """Forget the uploaded rig (streams on it go on; new ones with ?rig=session are refused)."""
    session.rig = None
    return Response(status_code=204)
