"""The HTTP and WebSocket routes, one router per resource (docs/protocol.md sections 3 and 4).

`sessions` creates, reads, deletes and snapshots sessions and streams their frames; `control`
steers a live session (primer, guides, trajectory, labels); `rigs` takes a session's own
rig (frames retargeted onto it); `model` says what the model knows
(skeleton, labels, clips); `health` is for probes and Prometheus; `admin` drains a replica
into another (drain.py). `deps` holds the dependencies they share.
"""

from __future__ import annotations

from fastapi import APIRouter

from tedi_server.routes import admin, control, health, model, rigs, sessions

ROUTERS: tuple[APIRouter, ...] = (
    sessions.router,
    control.router,
    rigs.router,
    model.router,
    health.router,
    admin.router,
)
