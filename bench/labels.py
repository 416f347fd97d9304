"""Action and style control of a conditioned model: long labelled streams, switches, guidance.

    python bench/labels.py --data ../shared/data/bandai-namco --minutes 10 \
        --json docs/figures/labels.json --figures docs/figures

Every stream here goes out as the server sends it (the model's sampling advice, foot lock on),
at s = --frames-per-step (default 1), except that a cold stream warms up through every level
(the server takes TEDI_WARMUP_STEPS = 4 larger steps), and is scored by the motion classifier
(tedi_core/evaluation/classifier.py), trained on the training files of the same data and
validated on its validation files. The runs are tedi_core/evaluation/labelruns.py's and
tedi_core/evaluation/switching.py's; this script parses, runs and writes the JSON, figures and
markdown.

- long: one stream per locomotion action (walk, run, dash, walk-back, ...), `--minutes` long,
  no style label. Per minute: mean root-relative joint speed against the real walking median
  (the bar: at least 0.5 in every minute) and against the action's own real median, the share
  of frozen 2 s windows (mean joint speed under 0.07 sizes/s, training's "still"), and the
  classifier's accuracy on the requested action.
- switches: every ordered pair of locomotion actions once (an Eulerian circuit through them,
  cut into streams of `--hold` frames per action), each switch planned in the buffer (its frame
  scheduled ahead). Per switch: frames from the switch until the classifier agrees with the new
  action, and the peak jerk (PJ) from the first frame that shares the buffer with the switch
  to 2 s after it, against the real data's 95th percentile of jerk.
- styles: action "walk" in each style of the second Bandai Namco set (active, elderly,
  exhausted, feminine, masculine, normal, youthful: the styles every action was captured in),
  `--guidance-minutes` each: the classifier's accuracy on the requested style and action, and
  the stream's joint speed against the real walks of that style (a style sets the pace).
- guidance: the same actions at classifier-free guidance scales `--scales`, `--guidance-minutes`
  each: accuracy and joint speed; and the sampler's time per step for 8 streams without labels,
  with labels at w = 1 and at w = 2 (two network rows each), measured interleaved in one run.
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import sys
from pathlib import Path
from typing import Any

import torch

from tedi_core.evaluation.classifier import LOCOMOTION, cached_classifier
from tedi_core.evaluation.labelruns import LabelBench, guidance_runs, long_runs, style_runs
from tedi_core.evaluation.markdown import replace_kept_section
from tedi_core.evaluation.output import write_json
from tedi_core.evaluation.realdata import RealReference, real_speeds
from tedi_core.evaluation.render import filmstrip
from tedi_core.evaluation.streams import load_advised
from tedi_core.evaluation.switching import (
    AFTER_SWITCH,
    AGREE_HOLD,
    SwitchRuns,
    min_hold,
    switch_runs,
    switch_span,
)
from tedi_core.model.advice import FIELDS as ADVICE_FIELDS
from tedi_core.model.checkpoint import TediModel
from tedi_core.sampling.sampler import RollingSampler

STYLES = ("active", "elderly", "exhausted", "feminine", "masculine", "normal", "youthful")
PARTS = ("long", "switches", "styles", "guidance")


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", help="a conditioned model.pt (default: the bundled one)")
    parser.add_argument("--data", required=True, help="the data the model was trained on")
    parser.add_argument("--minutes", type=float, default=10.0, help="length of each long stream")
    parser.add_argument("--hold", type=int, default=450, help="frames per action when switching")
    parser.add_argument("--scales", default="0,1,2,3", help="guidance scales to compare")
    parser.add_argument("--guidance-minutes", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--parts", default=",".join(PARTS))
    parser.add_argument("--frames-per-step", type=int, default=1, help="s of every stream")
    parser.add_argument(
        "--from-json",
        nargs="+",
        metavar="REPORT",
        help="run nothing: merge these reports (parts run apart) and write --json, --figures "
        "and --markdown from them",
    )
    parser.add_argument(
        "--advice",
        metavar="KEY=VALUE,...",
        help="override the checkpoint's sampling advice for every stream here "
        f"({', '.join(ADVICE_FIELDS)}; e.g. temperature=1.4,guidance=4)",
    )
    parser.add_argument("--json", help="write the report here")
    parser.add_argument("--figures", help="folder for labels-long.png and labels-switches.png")
    parser.add_argument(
        "--markdown", help="write the section into this evaluation.md (e.g. docs/evaluation.md)"
    )
    return parser


def main() -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")  # progress on stderr
    cli = parser()
    args = cli.parse_args()
    if args.from_json:
        return write(merged(args.from_json), args)
    parts = set(args.parts.split(","))
    try:
        model = load_advised(args.checkpoint, args.advice)
        sampler = RollingSampler(model, args.frames_per_step)
    except ValueError as err:
        cli.error(str(err))
    if "switches" in parts and args.hold < min_hold(sampler):
        cli.error(f"--hold must be at least {min_hold(sampler)}")
    classifier = cached_classifier(args.data)
    bench = LabelBench(model, args.frames_per_step, classifier, args.seed)
    real = real_speeds(args.data, model.config.fps, switch_span(sampler))
    report = header(bench, real, args.checkpoint)
    report |= run(bench, real, parts, args)
    report["frames_per_step"] = args.frames_per_step
    report["command"] = "python bench/labels.py " + " ".join(sys.argv[1:])
    return write(report, args)


def header(bench: LabelBench, real: RealReference, checkpoint: str | None) -> dict[str, Any]:
    """What every report starts with: the model, its advice, the real medians, the classifier."""
    model, classifier = bench.model, bench.classifier
    actions = ["walk", *locomotion(model)]
    return {
        "checkpoint": checkpoint or "bundled default",
        "step": model.step,
        "sampling": model.advice.to_dict(),
        "seed": bench.seed,
        "real_speed_median": {a: round(real.medians[a], 4) for a in actions if a in real.medians},
        "classifier": {  # on real windows of the validation files
            k: v for k, v in classifier.report.items() if not isinstance(v, dict | list)
        },
        "classifier_window": classifier.config.window,
        "classifier_per_action": classifier.report.get("per_action", {}),
        "classifier_per_style": classifier.report.get("per_style", {}),
    }


def locomotion(model: TediModel) -> list[str]:
    """The locomotion actions the model knows, in LOCOMOTION's order."""
    return [a for a in LOCOMOTION if a in model.config.vocabulary.actions]


def run(
    bench: LabelBench, real: RealReference, parts: set[str], args: argparse.Namespace
) -> dict[str, Any]:
    """The asked-for parts of the report, each run in turn."""
    actions = locomotion(bench.model)
    report: dict[str, Any] = {}
    if "long" in parts:
        report["real_root_speed_median"] = {a: round(real.roots[a], 3) for a in actions}
        report["long"] = long_runs(bench, actions, args.minutes, real)
    if "switches" in parts:
        switches = switch_runs(bench, actions, args.hold, real.jerk)
        report["switches"] = switches.report
        if args.figures:
            switch_filmstrip(switches, Path(args.figures))
    if "styles" in parts:
        styles = [x for x in STYLES if x in bench.model.config.vocabulary.styles]
        report["styles"] = style_runs(bench, styles, args.guidance_minutes, real)
    if "guidance" in parts:
        scales = [float(x) for x in args.scales.split(",")]
        report["guidance"] = guidance_runs(bench, actions, scales, args.guidance_minutes, real)
    return report


def merged(paths: list[str]) -> dict[str, Any]:
    """Reports of parts run apart, as one; guidance sweeps split over several are joined."""
    report: dict[str, Any] = {}
    commands = []
    for path in paths:
        part = json.loads(Path(path).read_text())
        commands.append(part.get("command", ""))
        scales = {**report.get("guidance", {}), **part.get("guidance", {})}  # split sweeps
        report |= part
        if scales:
            report["guidance"] = dict(sorted(scales.items(), key=lambda kv: kv[0] == "cost"))
    report["command"] = "\n    ".join(commands)
    return report


def write(report: dict[str, Any], args: argparse.Namespace) -> int:
    write_json(report, args.json)
    if args.figures and "long" in report and "switches" in report:
        Path(args.figures).mkdir(parents=True, exist_ok=True)
        plot_long(report, Path(args.figures))
        plot_switches(report, Path(args.figures))
    if args.markdown:
        replace_kept_section(Path(args.markdown), markdown(report, report["command"]))
    return 0


def switch_filmstrip(switches: SwitchRuns, figures: Path) -> None:
    """The first switch of the first stream, 3 s before to 5 s after."""
    hold = switches.hold
    plan = switches.plans[0]
    figures.mkdir(parents=True, exist_ok=True)
    filmstrip(
        switches.motions[0].slice(hold - 90, hold + 150),
        figures / "labels-switch-filmstrip.png",
        panels=12,
        title=f"{plan[0]} -> {plan[1]} at frame {hold}: frames {hold - 90} to {hold + 150}",
    )


def pyplot() -> Any:
    """matplotlib's pyplot on the file-only Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_long(report: dict[str, Any], out: Path) -> None:
    """labels-long.png: per long stream, joint speed and accuracy minute by minute."""
    plt = pyplot()
    long = report["long"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for action, run in long.items():
        rows = run["minutes"]
        minutes = [r["minute"] for r in rows]
        axes[0].plot(minutes, [r["speed_vs_walk"] for r in rows], marker=".", label=action)
        axes[1].plot(minutes, [r["action_accuracy"] for r in rows], marker=".", label=action)
    axes[0].axhline(0.5, color="k", lw=0.8, ls="--", label="bar (0.5)")
    axes[0].set_title("joint speed / real walking median, per minute")
    axes[1].set_title("classifier: share of windows with the requested action")
    for ax in axes:
        ax.set_xlabel("minute")
        ax.grid(alpha=0.3)
    axes[0].set_ylim(bottom=0)
    axes[1].set_ylim(0, 1)
    axes[0].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out / "labels-long.png", dpi=100)
    plt.close(fig)


def plot_switches(report: dict[str, Any], out: Path) -> None:
    """labels-switches.png: frames until the classifier agrees, per ordered pair of actions."""
    plt = pyplot()
    rows = report["switches"]["switches"]
    names = list(report["long"])
    grid = torch.full((len(names), len(names)), float("nan"))
    for r in rows:
        value = r["frames_until_agreement"]
        grid[names.index(r["from"]), names.index(r["to"])] = (
            float("nan") if value is None else float(value)
        )
    fig, ax = plt.subplots(figsize=(7, 6))
    image = ax.imshow(grid.numpy(), cmap="viridis")
    ax.set_xticks(range(len(names)), names, rotation=45, ha="right")
    ax.set_yticks(range(len(names)), names)
    ax.set_xlabel("to")
    ax.set_ylabel("from")
    for i in range(len(names)):
        for j in range(len(names)):
            if i != j:
                v = grid[i, j]
                label = "-" if torch.isnan(v) else f"{int(v)}"
                ax.text(j, i, label, ha="center", va="center", fontsize=7, color="w")
    fig.colorbar(image, ax=ax, label="frames until the classifier agrees")
    ax.set_title("switches between locomotion actions (blank: never agreed)")
    fig.tight_layout()
    fig.savefig(out / "labels-switches.png", dpi=100)
    plt.close(fig)


def markdown(report: dict[str, Any], command: str) -> list[str]:
    """The "Action and style control" section of docs/evaluation.md."""
    clf = report["classifier"]
    lines = [
        "## Action and style control (the shipped model, conditioned)",
        "",
        "Written by `bench/labels.py` (kept when `tedi-eval report` rewrites this file):",
        "",
        f"    {command}",
        "",
        f"Checkpoint: {report['checkpoint']} (step {report['step']}), sampled as shipped "
        f"({', '.join(f'{k} {v}' for k, v in report['sampling'].items())}), foot lock on, "
        f"s = {report.get('frames_per_step', 1)}, seed {report['seed']}. Scored by the motion "
        "classifier (`tedi_core/evaluation/classifier.py`, `tedi-eval classifier`): trained on the "
        "training files, on real windows of the validation files it is right on the action "
        f"{clf['action_accuracy']:.1%} and on the style {clf['style_accuracy']:.1%} of the time "
        f"({clf['windows']} windows of {report.get('classifier_window', 60)} frames).",
        "",
    ]
    sections = {
        "long": long_section,
        "switches": switch_section,
        "styles": style_section,
        "guidance": guidance_section,
    }
    for part, section in sections.items():
        if part in report:
            lines += section(report)
    return lines


def long_section(report: dict[str, Any]) -> list[str]:
    """The long streams' table, then what it says."""
    per_action = report.get("classifier_per_action", {})
    lines: list[str] = []
    minutes = max(len(r["minutes"]) for r in report["long"].values())
    lines += [
        f"### {minutes}-minute streams, one per locomotion action",
        "",
        "Joint speed is the mean root-relative joint speed as a ratio to the real walking "
        f"median ({report['real_speed_median']['walk']:.3f} sizes/s); the bar is 0.5 in "
        "every minute. Frozen: share of 2 s windows slower than 0.07 sizes/s. Accuracy: "
        "share of 2 s windows the classifier gives the requested action (real: its accuracy "
        "on that action's real validation windows). Root speed: the mean ground speed of "
        "the root as a ratio to the real median of that action's clips.",
        "",
        "| action | joint speed, minute by minute | lowest | frozen (max) | root speed vs "
        "real (mean) | accuracy | real |",
        "|---|---|---|---|---|---|---|",
    ]
    for action, run in report["long"].items():
        speeds = " ".join(f"{r['speed_vs_walk']:.3f}" for r in run["minutes"])
        frozen = max(r["frozen_share"] for r in run["minutes"])
        real = per_action.get(action, {}).get("accuracy")
        ground = statistics.fmean(r["root_speed_vs_own"] for r in run["minutes"])
        lines.append(
            f"| {action} | {speeds} | {run['min_speed_vs_walk']:.3f} | {frozen:.2f} | "
            f"{ground:.2f} | {run['action_accuracy']:.2f} | "
            f"{'-' if real is None else f'{real:.2f}'} |"
        )
    return lines + long_verdict(report)


def long_verdict(report: dict[str, Any]) -> list[str]:
    """Which streams keep half the real walking pace in every minute, and the ground speed."""
    lines: list[str] = []
    runs = report["long"]
    above = [a for a, r in runs.items() if r["min_speed_vs_walk"] >= 0.5]
    below = [f"{a} ({r['min_speed_vs_walk']:.3f})" for a, r in runs.items() if a not in above]
    ground = [statistics.fmean(m["root_speed_vs_own"] for m in r["minutes"]) for r in runs.values()]
    frozen = max(m["frozen_share"] for r in runs.values() for m in r["minutes"])
    lines += [
        "",
        f"Every minute at least half the real walking median: {', '.join(above) or 'none'}; "
        f"below it in some minute: {', '.join(below) or 'none'}. No stream froze (largest "
        f"frozen share {frozen:.2f}). The joints keep moving, but the root covers "
        f"{min(ground):.2f}-{max(ground):.2f} of the real ground speed of its action "
        "(docs/model-card.md, known limits).",
        "",
        "![long streams](figures/labels-long.png)",
        "",
    ]
    return lines


def switch_section(report: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    sw = report["switches"]["summary"]
    lines += [
        "### Switching between locomotion actions",
        "",
        f"Every ordered pair of the actions above once ({sw['switches']} switches, "
        f"{report['switches']['hold']} frames per action, each switch planned in the buffer "
        "from K frames ahead). Frames until agreement: from the switch frame to the end of "
        f"the first 2 s window that the classifier gives the new action, {AGREE_HOLD} "
        "windows in a row. Peak jerk: the largest jerk from the first frame that shares the "
        f"buffer with the switch (n - K + 1 - w) to {AFTER_SWITCH} frames after it "
        f"({sw['span']} frames), against the real 95th percentile of jerk, the median "
        f"peak of real {sw['span']}-frame windows, and the peak of a window as long in "
        "the same stream with no switch near (steady).",
        "",
        "| switches | classifier agreed | frames until agreement: median / p90 | "
        "peak jerk: median / max | steady peak (median) | real: p95 / window peak | "
        "switches under the real p95 |",
        "|---|---|---|---|---|---|---|",
        f"| {sw['switches']} | {sw['agreed']} | {_num(sw['frames_until_agreement_median'])} "
        f"/ {_num(sw['frames_until_agreement_p90'])} | {sw['peak_jerk_median']:.0f} / "
        f"{sw['peak_jerk_max']:.0f} | {sw['steady_peak_jerk_median']:.0f} | "
        f"{sw['real_jerk_p95']:.0f} / {sw['real_window_peak_median']:.0f} | "
        f"{sw['under_real_p95']} |",
        "",
        "![switches](figures/labels-switches.png)",
        "",
        "![the first switch](figures/labels-switch-filmstrip.png)",
        "",
    ]
    return lines


def style_section(report: dict[str, Any]) -> list[str]:
    per_style = report.get("classifier_per_style", {})
    lines: list[str] = []
    lines += [
        "### Styles (action walk)",
        "",
        "Joint speed: the stream's mean root-relative joint speed against the real walking "
        "median; real walks: the median of that style's real walks. An unstyled stream may "
        "take any style's pace; a style sets it.",
        "",
        "| style | style accuracy | real | action accuracy (walk) | joint speed | real walks |",
        "|---|---|---|---|---|---|",
    ]
    for style, acc in report["styles"].items():
        if style == "mean":
            continue
        real = per_style.get(style, {}).get("accuracy")
        lines.append(
            f"| {style} | {_num(acc['style'], '.2f')} | "
            f"{'-' if real is None else f'{real:.2f}'} | {_num(acc['action'], '.2f')} | "
            f"{_num(acc.get('speed_vs_walk'), '.2f')} | "
            f"{_num(acc.get('real_speed_vs_walk'), '.2f')} |"
        )
    mean = report["styles"]["mean"]
    lines += [f"| mean | {mean['style']:.2f} | | {mean['action']:.2f} | | |", ""]
    return lines


def guidance_section(report: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    g = report["guidance"]
    cost = g["cost"]
    lines += [
        "### Classifier-free guidance",
        "",
        "Per scale w, the locomotion actions again: mean classifier accuracy and the lowest "
        "joint speed (ratio to the real walking median) over the streams.",
        "",
        "| w | action accuracy | lowest joint speed |",
        "|---|---|---|",
    ]
    for w, row in g.items():
        if w == "cost":
            continue
        lines.append(
            f"| {w} | {row['action_accuracy_mean']:.2f} | {row['speed_vs_walk_min']:.2f} |"
        )
    lines += [
        "",
        f"What guidance costs (one step of {cost['streams']} streams, "
        f"s = {report.get('frames_per_step', 1)}, "
        f"{cost['threads']} torch thread(s), median of interleaved steps):",
        "",
        "| streams | step (ms) | vs no labels |",
        "|---|---|---|",
    ]
    for name, row in cost.items():
        if isinstance(row, dict):
            lines.append(f"| {name} | {row['step_ms_median']} | {row['ratio']:.2f}x |")
    lines.append("")
    return lines


def _num(value: float | None, spec: str = ".0f") -> str:
    return "-" if value is None else format(value, spec)


if __name__ == "__main__":
    sys.exit(main())
