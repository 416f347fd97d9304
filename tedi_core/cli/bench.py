"""`tedi-bench`: speed benchmarks. Each benchmark is a subcommand; `model` times the denoiser.

A subcommand registers itself in `build_parser` with `_add_<name>(sub)`, which sets `run` to the
function that executes it; `main` only parses, dispatches and turns errors into exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import get_args

import torch

from tedi_core.bench.model import (
    Device,
    ModelBenchReport,
    ModelBenchRow,
    bench_model,
    check_targets,
)
from tedi_core.bench.sampler import bench_sampler, rows_to_dicts
from tedi_core.cli import add_version
from tedi_core.model.checkpoint import CheckpointError, load_model
from tedi_core.sampling.sampler import BACKENDS, PRECISIONS


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tedi-bench", description="Speed benchmarks of TEDi.")
    add_version(parser)
    sub = parser.add_subparsers(dest="command", required=True)
    _add_model(sub)
    _add_sampler(sub)
    _add_server(sub)
    _add_soak(sub)
    _add_response(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        code: int = args.run(args)
    except (CheckpointError, FileNotFoundError, ValueError) as err:
        print(f"tedi-bench: error: {err}", file=sys.stderr)
        return 2
    return code


def _add_model(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "model",
        help="time one forward pass of the denoiser per batch size and frames-per-step",
        description="Time forward passes of the network (eval, inference mode, the staircase "
        "level embedding cached) on a random buffer, for each batch size and frames-per-step, "
        "and count GFLOP per generated frame. Results on stdout, progress on stderr.",
    )
    p.add_argument("--checkpoint", help="model file (default: the bundled default model)")
    p.add_argument(
        "--batch",
        type=int,
        nargs="+",
        default=[1, 8, 32],
        metavar="B",
        help="batch sizes, i.e. concurrent sessions (default 1 8 32)",
    )
    p.add_argument(
        "--frames-per-step",
        type=int,
        nargs="+",
        metavar="S",
        help="frames popped per step, trained values only (default: all the model was trained for)",
    )
    p.add_argument("--steps", type=int, default=50, help="timed forward passes (default 50)")
    p.add_argument("--warmup", type=int, default=5, help="untimed passes first (default 5)")
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--device", choices=get_args(Device), default="cpu", help="default cpu")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(run=_run_model)


def _add_sampler(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "sampler",
        help="time whole streaming steps (network, inpainting, posterior) per stream count",
        description="Time RollingSampler.step on streams past their warm-up, for each stream "
        "count and frames-per-step: the frames per second a server loop can deliver.",
    )
    p.add_argument("--checkpoint", help="model file (default: the bundled default model)")
    p.add_argument(
        "--streams",
        type=int,
        nargs="+",
        default=[1, 8],
        metavar="B",
        help="concurrent streams (default 1 8)",
    )
    p.add_argument(
        "--frames-per-step",
        type=int,
        nargs="+",
        metavar="S",
        help="frames per step, trained values only (default: all trained)",
    )
    p.add_argument("--steps", type=int, default=50, help="timed steps (default 50)")
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")
    p.add_argument(
        "--precision",
        choices=PRECISIONS,
        default="float32",
        help="the network's arithmetic (default float32; bfloat16 runs it under autocast)",
    )
    p.add_argument(
        "--backend",
        choices=BACKENDS,
        default="torch",
        help="what runs the network: torch (eager, default) or onnx (ONNX Runtime with "
        "--threads intra-op threads, 1 if unset), as tedi-serve's TEDI_BACKEND",
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(run=_run_sampler)


def _add_server(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "server",
        help="start tedi-serve and N WebSocket clients on loopback; delivered fps, gaps, loss",
        description="Start a tedi-serve process, run N realtime clients for --seconds (fps per "
        "session, inter-arrival gaps, lost and duplicated frames, time to first frame, server "
        "CPU, server RSS idle and with N sessions), then five rounds of the raw batched sampler "
        "for N streams against N as-fast-as-possible clients (the server's frames/s against the "
        "raw sampler's: its overhead). TEDI_DEVICE, TEDI_PRECISION and TEDI_BACKEND set the "
        "server and the raw sampler alike, as for tedi-serve.",
    )
    p.add_argument("--sessions", type=int, default=8, help="concurrent sessions (default 8)")
    p.add_argument("--seconds", type=float, default=20.0, help="realtime phase (default 20)")
    p.add_argument(
        "--fast-seconds",
        type=float,
        default=15.0,
        help="the fast phases in all, split over 5 rounds that alternate with the raw sampler "
        "(default 15)",
    )
    p.add_argument("--checkpoint", help="model file (default: the bundled default model)")
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="the network's CPU threads in the server and the raw sampler (TEDI_THREADS; "
        "default 1; 0: the server's auto, every core for ONNX Runtime and one for torch)",
    )
    p.add_argument(
        "--frames-per-step", type=int, default=1, help="every session's frames per step (1)"
    )
    p.add_argument(
        "--seeded",
        action="store_true",
        help="clients send a seed, so sessions warm up from scratch instead of coming from the "
        "server's warm pool (TEDI_WARM_POOL) as a client's unseeded sessions do",
    )
    p.add_argument(
        "--action", help="every session asks for this action (a conditioned model; GET /labels)"
    )
    p.add_argument(
        "--guidance",
        type=float,
        help="every session's classifier-free guidance scale (w != 1 doubles its network rows)",
    )
    p.add_argument(
        "--steer-hz",
        type=float,
        metavar="HZ",
        help="every realtime client also steers its session over the WebSocket this many "
        "times a second (a turning stick, walk and run in turn every 3 s)",
    )
    p.add_argument(
        "--burst",
        action="store_true",
        help="the --sessions creations are a burst past the server's capacity: the ones it "
        "refuses (429) are counted with how fast they were answered, the admitted ones measured "
        "as usual (without it, a refusal fails the 'every session admitted' target)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_run_server)


def _add_soak(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "soak",
        help="N realtime sessions on a tedi-serve process for minutes: memory, step latency, loss",
        description="Start a tedi-serve process and N realtime clients for --minutes; every "
        "--sample-seconds record the server's RSS, the engine's step latency (mean, p99) and "
        "the slowest session's fps. Reports lost and duplicated frames and memory growth after "
        "the warm-up against its bound; --plot draws the series (docs/reliability.md).",
    )
    p.add_argument("--sessions", type=int, default=8, help="concurrent sessions (default 8)")
    p.add_argument("--minutes", type=float, default=10.0, help="length of the run (default 10)")
    p.add_argument("--sample-seconds", type=float, default=5.0, help="sampling period (5)")
    p.add_argument("--checkpoint", help="model file (default: the bundled default model)")
    p.add_argument("--threads", type=int, default=1, help="torch threads of the server (1)")
    p.add_argument(
        "--frames-per-step", type=int, default=1, help="every session's frames per step (1)"
    )
    p.add_argument(
        "--churn-seconds",
        type=float,
        metavar="S",
        help="sessions come and go: each lives S seconds on average (drawn from S/2 to 3S/2), "
        "then is deleted and the next one made (default: all live the whole run)",
    )
    p.add_argument(
        "--state-dir",
        metavar="DIR",
        help="a new or empty folder for the server's TEDI_STATE_DIR (crash recovery): its "
        "session files are counted, and none may be left at the end",
    )
    p.add_argument("--out", help="write the report with every sample to this JSON file")
    p.add_argument("--plot", help="draw RSS, step latency and fps over time to this PNG")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(run=_run_soak)


def _add_response(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "response",
        help="how fast a stream answers live commands and label switches (frames, jerk, skating)",
        description="Run walk->run, run->walk, walk->stand, stand->walk, a 90-degree turn and a "
        "reversal, by live command and by quick label switch, one stream each per seed, foot "
        "lock on: frames from the request to half-way and to 90 % of the new ground speed (or "
        "direction), peak jerk and foot skating over the 2 s after it against the real data, "
        "and the steady speed against the command (tedi_core/evaluation/response.py). Without "
        "--data the real references and the verdict are left out. Exit code 1 when a bar fails.",
    )
    p.add_argument("--checkpoint", help="a conditioned model file (default: the bundled one)")
    p.add_argument("--data", help="the data the model was trained on (real jerk and skating)")
    p.add_argument("--seeds", default="5", help="comma-separated stream seeds (default 5)")
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--json", action="store_true", help="print the whole report as JSON")
    p.add_argument("--out", help="also write the JSON report to this file")
    p.add_argument(
        "--markdown",
        metavar="FILE",
        help="write the summary as the kept 'Response' section of this page (docs/evaluation.md)",
    )
    p.add_argument(
        "--figures",
        metavar="DIR",
        help="draw the first seed's commanded cases there: response-paths.png (root paths from "
        "above), response-turn.png and response-stop.png (filmstrips of the 2 s after)",
    )
    p.set_defaults(run=_run_response)


def _run_response(args: argparse.Namespace) -> int:
    from tedi_core.data.dataset import load_corpus
    from tedi_core.data.motion import Motion
    from tedi_core.evaluation.markdown import replace_kept_section
    from tedi_core.evaluation.plots import path_plot
    from tedi_core.evaluation.render import filmstrip
    from tedi_core.evaluation.response import JERK_SPAN, LEAD, Case, markdown, response_bench

    if args.threads is not None:
        torch.set_num_threads(max(1, args.threads))
    try:
        seeds = tuple(int(s) for s in args.seeds.split(","))
    except ValueError:
        raise ValueError(
            f"--seeds takes integers separated by commas, got {args.seeds!r}"
        ) from None
    model = load_model(args.checkpoint)
    corpus = None if args.data is None else load_corpus(args.data, fps=model.config.fps)
    shown: dict[str, Motion] = {}

    def keep(case: Case, mode: str, seed: int, motion: Motion) -> None:
        if args.figures and mode == "command" and seed == seeds[0]:
            shown[case.name] = motion

    print(f"stepping {len(seeds)} seed(s) of every case as one batch...", file=sys.stderr)
    report = response_bench(
        model,
        seeds,
        corpus,
        on_case=lambda r: print(
            f"measured {r['case']} by {r['mode']}, seed {r['seed']}", file=sys.stderr, flush=True
        ),
        on_motion=keep,
    )
    if args.figures:
        folder = Path(args.figures)
        folder.mkdir(parents=True, exist_ok=True)
        names = [n for n in ("turn-90", "reversal", "walk-stand", "stand-walk") if n in shown]
        around = [(n, shown[n].slice(LEAD - 60, LEAD + 90)) for n in names]  # 2 s, 3 s
        path_plot(around, 60, folder / "response-paths.png")
        for name, file in (("turn-90", "response-turn.png"), ("walk-stand", "response-stop.png")):
            if name in shown:
                span = shown[name].slice(LEAD - 15, LEAD + JERK_SPAN)
                title = f"{name} by command, seed {seeds[0]}: 0.5 s before the request to 2 s after"
                filmstrip(span, folder / file, panels=10, title=title)
    report["threads"] = torch.get_num_threads()
    if args.markdown:
        options = [
            f"--{name.replace('_', '-')} {value}"
            for name, value in vars(args).items()
            if name in ("checkpoint", "data", "seeds", "threads", "figures") and value is not None
        ]
        command = " ".join(["tedi-bench response", *options, f"--markdown {args.markdown}"])
        replace_kept_section(Path(args.markdown), markdown(report, command), "tedi-bench response")
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=2) + "\n")
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print_response(report)
    return 0 if report["passed"] is not False else 1


def _print_response(report: dict[str, object]) -> None:
    """The worst over seeds of each case (bars in the header)."""
    print(
        f"{'case':>11} {'by':>8} {'half':>5} {'90%':>5} {'speed err':>9} {'jerk':>6} "
        f"{'skating':>8}  ok   (bars: half <= 15, 90% <= 45, err <= 0.15, x real <= 1.5)"
    )
    rows = report["summary"]
    assert isinstance(rows, list)

    def cell(row: dict[str, object], key: str, width: int) -> str:
        value = row.get(key)
        return f"{'-' if value is None else value:>{width}}"

    for r in rows:
        print(
            f"{r['case']:>11} {r['mode']:>8} {cell(r, 'half', 5)} {cell(r, 'ninety', 5)} "
            f"{cell(r, 'steady_error', 9)} {cell(r, 'jerk_ratio', 6)} "
            f"{cell(r, 'skating_ratio', 8)}  {'yes' if r['passed'] else 'NO'}"
        )


def _run_soak(args: argparse.Namespace) -> int:
    from tedi_server import soak  # the server package is optional to the core

    report = soak.soak(
        args.sessions,
        args.minutes,
        args.checkpoint,
        args.threads,
        args.frames_per_step,
        args.sample_seconds,
        log=lambda m: print(m, file=sys.stderr, flush=True),
        churn_s=args.churn_seconds,
        state_dir=args.state_dir,
    )
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=2) + "\n")
    if args.plot:
        soak.plot(report, args.plot)
    summary = {k: v for k, v in report.items() if k != "samples"}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        for key, value in summary.items():
            print(f"{key:>24}: {value}")
    return 0 if all(report["targets"].values()) else 1


def _run_server(args: argparse.Namespace) -> int:
    from tedi_server.bench import bench_server  # the server package is optional to the core

    report = bench_server(
        args.sessions,
        args.seconds,
        args.checkpoint,
        args.threads,
        args.fast_seconds,
        log=lambda m: print(m, file=sys.stderr, flush=True),
        frames_per_step=args.frames_per_step,
        seeded=args.seeded,
        action=args.action,
        guidance=args.guidance,
        steer_hz=args.steer_hz,
        burst=args.burst,
    )
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for key, value in report.items():
            print(f"{key:>24}: {value}")
    return 0


def _run_sampler(args: argparse.Namespace) -> int:
    if args.threads is not None:
        torch.set_num_threads(max(1, args.threads))
    model = load_model(args.checkpoint)
    rows = bench_sampler(
        model,
        args.streams,
        args.frames_per_step,
        args.steps,
        on_row=lambda r: print(f"measured {r}", file=sys.stderr, flush=True),
        precision=args.precision,
        backend=args.backend,
        threads=args.threads or 1,
    )
    if args.json:
        report = {
            "threads": torch.get_num_threads() if args.backend == "torch" else args.threads or 1,
            "precision": args.precision,
            "backend": args.backend,
            "results": rows_to_dicts(rows),
        }
        print(json.dumps(report, indent=2))
        return 0
    print(
        f"{'streams':>7} {'s':>3} {'p50 ms':>9} {'p99 ms':>9} {'fps total':>11} {'fps/stream':>11}"
    )
    for r in rows:
        print(
            f"{r.streams:>7} {r.frames_per_step:>3} {r.ms_per_step_p50:>9.2f} "
            f"{r.ms_per_step_p99:>9.2f} {r.frames_per_s_total:>11.1f} "
            f"{r.frames_per_s_per_stream:>11.1f}"
        )
    return 0


def _run_model(args: argparse.Namespace) -> int:
    if args.threads is not None:
        if args.threads < 1:
            raise ValueError(f"--threads must be positive, got {args.threads}")
        torch.set_num_threads(args.threads)
    if args.device == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda: no CUDA device is available")
    if args.checkpoint is not None and not Path(args.checkpoint).is_file():
        raise FileNotFoundError(f"no checkpoint file at {args.checkpoint}")
    model = load_model(args.checkpoint, device=args.device)
    report = bench_model(
        model,
        batches=args.batch,
        frames_per_step=args.frames_per_step,
        steps=args.steps,
        warmup=args.warmup,
        on_row=_progress,
    )
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        _print_table(report)
    return 0


def _progress(row: ModelBenchRow) -> None:
    print(
        f"measured batch {row.batch}, frames-per-step {row.frames_per_step}: "
        f"{row.ms_per_step_p50:.2f} ms per step",
        file=sys.stderr,
        flush=True,
    )


def _print_table(report: ModelBenchReport) -> None:
    print(
        f"{report.parameters:,} parameters, K={report.window}, {report.gflop_per_frame:.3f} "
        f"GFLOP per frame at s=1, {report.device}, {report.threads} threads, torch {report.torch}"
    )
    print(
        f"{'batch':>5} {'s':>3} {'p50 ms':>9} {'p99 ms':>9} {'fps total':>11} {'fps/session':>12}"
    )
    for r in report.results:
        print(
            f"{r.batch:>5} {r.frames_per_step:>3} {r.ms_per_step_p50:>9.2f} "
            f"{r.ms_per_step_p99:>9.2f} {r.frames_per_s_total:>11.1f} "
            f"{r.frames_per_s_per_session:>12.1f}"
        )
    checks = check_targets(report)
    if not checks:
        print("targets: not checked (measure batch 1 and 8 at frames-per-step 1)")
        return
    parts = [
        f"{c.target.name}: {'MET' if c.met else 'MISSED'} ({c.value:.0f} frames/s)" for c in checks
    ]
    verdict = "all hold" if all(c.met for c in checks) else "NOT all hold"
    print(f"targets {verdict}: " + "; ".join(parts))
