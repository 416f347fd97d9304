"""`tedi-export`: a model in the files a game engine loads. `onnx` writes DIR/denoiser.onnx (the
whole x0 estimate) and DIR/denoiser.json (everything else a port needs), tedi_core/portable/
export.py; docs/in-engine.md walks a port through them."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from tedi_core.cli import add_version
from tedi_core.model.checkpoint import CheckpointError, load_model
from tedi_core.portable.export import GRAPH, SIDECAR, export_denoiser


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tedi-export", description="Export a TEDi model for engines without torch."
    )
    add_version(parser)
    sub = parser.add_subparsers(dest="command", required=True)
    onnx = sub.add_parser(
        "onnx",
        help=f"write DIR/{GRAPH} and DIR/{SIDECAR}",
        description=f"Write DIR/{GRAPH}: the whole x0 estimate (network, target "
        "parametrisation, heading frame) from inputs x (B, C, K) float32, levels (B, K) int64 "
        "and, for a conditioned model, labels (B, 2, K) int64, to x0 (B, C, K); ONNX opset 18, "
        f"B dynamic. And DIR/{SIDECAR}: the staircases, the posterior tables, the normaliser, "
        "the feature layout, the skeleton, the sampling advice, the label vocabulary, the "
        "margin. Both files are written atomically; DIR is created if needed. The reference "
        "sampler tedi_core/portable/sampler.py runs them with numpy and ONNX Runtime alone.",
    )
    onnx.add_argument("--checkpoint", help="model checkpoint (default: the bundled model)")
    onnx.add_argument("--out", required=True, metavar="DIR", help="folder to write the files in")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        model = load_model(args.checkpoint)
        written = export_denoiser(model, args.out)
    except FileNotFoundError as err:
        print(f"tedi-export: error: no such file: {err.filename}", file=sys.stderr)
        return 2
    except (CheckpointError, OSError, ValueError) as err:
        print(f"tedi-export: error: {err}", file=sys.stderr)
        return 2
    config = model.config
    labels = (
        f"{len(config.vocabulary.actions)} actions, {len(config.vocabulary.styles)} styles"
        if config.unet.conditioned
        else "unconditioned"
    )
    size = written.graph.stat().st_size / 1e6
    print(
        f"tedi-export: wrote {written.graph} ({size:.1f} MB) and {written.sidecar}: "
        f"K={config.window}, C={model.layout.channels}, s={list(config.frames_per_step)}, "
        f"target {config.target}, {config.root_frame} root frame, {labels}"
    )
    return 0
