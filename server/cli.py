"""tedi-serve: the streaming server on the bundled default model (or any checkpoint).
tedi-drain: move a running replica's sessions to another replica (drain.py, docs/deploy.md).

Every option falls back to its TEDI_* environment variable (server/settings.py, README).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from typing import Any

import httpx
import uvicorn

from tedi_core.cli import add_version
from tedi_server.app import create_app
from tedi_server.settings import Settings


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="tedi-serve",
        description="Serve endless motion streams: REST to create and steer sessions, one "
        "WebSocket per client for the frames. Options override TEDI_* environment "
        "variables; see the README for every setting and docs/protocol.md for the API.",
    )
    add_version(parser)
    parser.add_argument("--host", help="address to listen on (TEDI_HOST, default 127.0.0.1)")
    parser.add_argument("--port", type=int, help="port to listen on (TEDI_PORT, default 8000)")
    parser.add_argument("--model", help="checkpoint file (TEDI_MODEL, default: bundled model)")
    parser.add_argument(
        "--device",
        help="torch device: auto, cpu, cuda, cuda:1 (TEDI_DEVICE, default auto: cuda if "
        "available, else cpu)",
    )
    parser.add_argument("--threads", type=int, help="torch CPU threads (TEDI_THREADS)")
    parser.add_argument("--clips-dir", help="extra folder of BVH clips (TEDI_CLIPS_DIR)")
    parser.add_argument("--log-level", default="info", help="uvicorn log level (default info)")
    parser.add_argument(
        "--access-log",
        action="store_true",
        help="log every request (off by default: browser WebSocket URLs carry session tokens)",
    )
    args = parser.parse_args(argv)
    overrides = {
        k: v
        for k, v in {
            "host": args.host,
            "port": args.port,
            "model": args.model,
            "device": args.device,
            "threads": args.threads,
            "clips_dir": args.clips_dir,
        }.items()
        if v is not None
    }
    try:
        settings = Settings(**overrides)
        app = create_app(settings)
    except (ValueError, OSError) as err:
        print(f"tedi-serve: {err}", file=sys.stderr)
        return 2
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    model = app.state.tedi.model
    print(
        f"TEDi Stream: model step {model.step}, K={model.config.window}, "
        f"{model.config.fps:g} fps, device {settings.device}; "
        f"API docs at http://{settings.host}:{settings.port}/docs",
        flush=True,
    )
    uvicorn.run(app, **uvicorn_options(settings, args.log_level, args.access_log))
    return 0


WS_MAX_SIZE_MARGIN = 4096  # bytes uvicorn takes above TEDI_MAX_MESSAGE_BYTES (see below)


def uvicorn_options(settings: Settings, log_level: str, access_log: bool) -> dict[str, Any]:
    """uvicorn.run's options for these settings (the tests' live servers use them too).

    `ws_max_size` is the server's own message limit plus a small margin: a message between the
    two reaches the stream, which closes it with 1009 and its own reason; a larger one is
    refused by uvicorn's WebSocket parser from its frame header, also with 1009, before it
    buffers the payload (uvicorn's default would take 16 MiB first).
    """
    return {
        "host": settings.host,
        "port": settings.port,
        "log_level": log_level,
        "ws": "websockets-sansio",
        "ws_max_size": settings.max_message_bytes + WS_MAX_SIZE_MARGIN,
        # not negotiated: float32 frames barely deflate, for CPU on both sides
        # (docs/protocol.md, "The WebSocket stream"), and the Python client never asks for it
        "ws_per_message_deflate": False,
        "access_log": access_log,
    }


def drain_main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="tedi-drain",
        description="Drain a replica: it stops taking sessions and moves every live one, with "
        "its id, token and recent frames, to another replica; their clients reconnect with "
        "resume through the load balancer and go on with no gap. Prints the report as JSON; "
        "exits 1 if a session could not be moved (it then stays on the drained replica).",
    )
    add_version(parser)
    parser.add_argument(
        "--from",
        dest="source",
        default="http://127.0.0.1:8000",
        help="the replica to drain (default http://127.0.0.1:8000: run it beside that replica)",
    )
    parser.add_argument(
        "--to", required=True, help="the replica taking the sessions, as the drained one sees it"
    )
    parser.add_argument("--admin-key", help="the replicas' TEDI_ADMIN_KEY (default: that variable)")
    parser.add_argument("--timeout", type=float, default=600.0, help="seconds in all (600)")
    args = parser.parse_args(argv)
    key = args.admin_key or os.environ.get("TEDI_ADMIN_KEY")
    if not key:
        print("tedi-drain: give --admin-key or set TEDI_ADMIN_KEY", file=sys.stderr)
        return 2
    try:
        r = httpx.post(
            f"{args.source.rstrip('/')}/admin/drain",
            json={"to": args.to.rstrip("/")},
            headers={"X-Admin-Key": key},
            timeout=args.timeout,
        )
    except httpx.HTTPError as err:
        print(f"tedi-drain: {args.source}: {err}", file=sys.stderr)
        return 2
    if r.status_code != 200:
        print(f"tedi-drain: {args.source} answered {r.status_code}: {r.text}", file=sys.stderr)
        return 2
    report = r.json()
    print(json.dumps(report, indent=2))
    return 1 if report["failed"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
