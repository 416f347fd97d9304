"""tedi-serve: the streaming server on the bundled default model (or any checkpoint).

Every option falls back to its TEDI_* environment variable (server/settings.py, README).
"""

from __future__ import annotations

import argparse
import logging
import sys

import uvicorn

from tedi_server.app import create_app
from tedi_server.settings import Settings


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="tedi-serve",
        description="Serve endless motion streams: REST to create and steer sessions, one "
        "WebSocket per client for the frames. Options override TEDI_* environment "
        "variables; see the README for every setting and docs/protocol.md for the API.",
    )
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
    uvicorn.run(
        app,
        host=settings.host,
        port=settings.port,
        log_level=args.log_level,
        ws="websockets-sansio",
        access_log=args.access_log,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
