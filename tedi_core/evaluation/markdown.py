"""docs/evaluation.md, written from the report's figures (report.py) and the definitions."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

COLUMNS = (  # key, header, format
    ("fid_kinetic", "FID kin", ".2f"),
    ("fid_geometric", "FID geo", ".2f"),
    ("diversity_kinetic", "Div kin", ".2f"),
    ("diversity_geometric", "Div geo", ".2f"),
    ("foot_skate", "Skate", ".3f"),
    ("jerk_mean", "Jerk", ".0f"),
    ("jerk_p95", "Jerk p95", ".0f"),
    ("pj", "PJ seams", ".0f"),
    ("auj", "AUJ seams", ".0f"),
    ("speed_ratio_min", "Speed min", ".2f"),
    ("speed_ratio_worst_minute", "Speed worst min", ".2f"),
    ("speed_ratio_last_minute", "Speed last min", ".2f"),
    ("variance_ratio_min", "Var min", ".2f"),
    ("variance_ratio_worst_minute", "Var worst min", ".2f"),
    ("variance_ratio_last_minute", "Var last min", ".2f"),
    ("diverge_s", "Diverge s", ".1f"),
    ("divergence_last_minute", "Seed distance", ".2f"),
)

DEFINITIONS = """\
## Metric definitions

All lengths are in skeleton sizes (`Skeleton.size()`: the longest bone chain from the root to a
leaf, about a leg, roughly 1 m on these skeletons), time in seconds. Joints are found by name and
hierarchy (`tedi_core/evaluation/bodyparts.py`), never by index. The reference is the training
files; the real row scores the held-out files against it, so it is the floor every other row is
read against.

- **FID kin / FID geo**: Frechet distance between Gaussians fitted to per-window feature vectors
  of the generated motion and of the reference (windows of 4 s, hop 2 s), every feature
  normalised by the reference's mean and std. *Kinetic* features follow AIST++ and Bailando:
  per body joint, the mean horizontal kinetic energy 0.5 (v_x^2 + v_z^2), the mean vertical one
  0.5 v_y^2 and the mean acceleration magnitude. *Geometric* features are relational pose
  features in the spirit of Mueller et al. 2005 (as AIST++ uses them): per frame, hand above head
  or shoulder, hand in front, hands or feet apart, foot raised, knee or elbow bent, crouched, one
  foot in front of the other, plus the knee and elbow angles, feet and hands distance, root and
  hand heights; a window's vector holds each flag's fraction of frames and each value's mean.
  0 is the reference's own distribution; lower is better.
- **Div kin / Div geo**: mean Euclidean distance between pairs of those normalised window
  vectors (up to 1,000 windows). Read it against the real row: far below means repetitive.
- **Skate**: the fraction of on-ground foot-joint frames (within 0.03 sizes of the joint's
  resting height on two frames running) whose horizontal speed exceeds 0.2 sizes/s
  (`tedi_core/evaluation/metrics.py: foot_skate`). Lower is better; the real row is the floor.
- **Jerk, Jerk p95**: third finite difference of root-relative body joint positions times
  fps^3, mean over joints, per frame (`tedi_core/evaluation/metrics.py: jerk`); mean and 95th
  percentile over every frame.
- **PJ seams, AUJ seams** (after FlowMDM's peak jerk and area under the jerk): at every seam of
  the outpainting baseline (every K/2 frames), PJ is the largest jerk in the 10 jerk frames
  around the seam and AUJ is the sum over those frames of |jerk - real mean jerk| / fps; both are
  averaged over seams and seeds. The same frame numbers are measured for every method: TEDi has
  no seams, so its value there is what seamless motion reads.
- **Speed min / last min, Var min / last min** (the collapse curves): per 60-frame window, the
  mean root-relative joint speed and the variance over time of root-relative joint positions
  (the paper's windowed variance, with the static joints above the root left out and the root's
  own travel removed, so a frozen character reads as frozen however it glides), each divided
  by the real data's median clip value and averaged over seeds. *min* is the lowest window over
  the whole generation, *worst min* the lowest mean over a whole minute (a pause is not a
  collapse, a minute of stillness is: real clips have still windows too, hence the real row's
  window minimum of about 0), *last min* the mean of the last 60 s. A frozen pose reads 0; 1
  is the real median; the bar is 0.5, read on the worst minute.
- **Diverge s**: streams of every seed start from the same primer; the divergence curve is the
  mean distance between their heading-aligned root-relative poses frame by frame. The figure is
  the first time it reaches half the reference's mean distance between two random poses
  (never: not within the run); **Seed distance** is that distance over the last minute, as a
  fraction of the reference's (1: as far apart as two random real poses).
- **Guides**: joint error is the mean root-relative joint distance to the guide clip over the
  frames it covers; PJ into guide is the largest jerk in the 10 frames before its first frame.
  **Trajectory**: mean and largest distance between the requested and the generated root path.
"""


KEPT_PREFIX = "<!-- kept: written by "  # sections tedi-eval report keeps, one per writer
KEPT_END = "<!-- end kept -->"


def kept_start(writer: str) -> str:
    """The line that opens the kept section `writer` writes (a command or a script)."""
    return f"{KEPT_PREFIX}{writer} -->"


KEPT_START = kept_start("bench/labels.py")


def kept_section(path: Path) -> list[str]:
    """Every kept section of `path`, markers included, in the order they stand ([] if none)."""
    if not path.exists():
        return []
    out: list[str] = []
    inside = False
    for line in path.read_text().splitlines():
        inside = inside or line.startswith(KEPT_PREFIX)
        if inside:
            out.append(line)
        if line == KEPT_END:
            inside = False
    return out


def replace_kept_section(path: Path, section: list[str], writer: str = "bench/labels.py") -> None:
    """Write `section` (without markers) into `path` as `writer`'s kept section, where it
    stands or else before the metric definitions, replacing what was there."""
    start = kept_start(writer)
    lines = path.read_text().splitlines()
    at = None
    if start in lines:
        at = lines.index(start)
        end = lines.index(KEPT_END, at) + 1
        end += end < len(lines) and lines[end] == ""  # the blank line written after it
        del lines[at:end]
    if at is None:
        at = (
            lines.index("## Metric definitions") if "## Metric definitions" in lines else len(lines)
        )
    lines[at:at] = [start, *section, KEPT_END, ""]
    path.write_text("\n".join(lines) + "\n")


BASELINE_CONFIG = "tedi_core/configs/small.toml"  # the shipped model's config


def write_markdown(report: dict[str, Any], path: Path) -> None:
    rows = report["rows"]
    kept = kept_section(path)
    lines = [
        "# Evaluation: TEDi against fixed-window outpainting, its ablation and real data",
        "",
        "Written by `tedi-eval report` (do not edit by hand: rerun it). Command:",
        "",
        *_command(report["checkpoints"], report["threads"]),
        "",
        f"Every generated row: {report['seeds']} seeds x {report['minutes']:g} min at "
        f"{report['fps']:g} fps from one walking primer (K = {report['window']}); "
        f"{report['seam_frames']} seams per stream. TEDi rows without a suffix sample as the "
        f"checkpoint advises ({_advice(report)}); *raw* rows use T = 1 (the exact posterior) and "
        "no output smoothing, as the baselines do. "
        f"Run time {report['wall_seconds'] / 60:.1f} "
        f"min with {report['threads']} torch thread(s). Checkpoints: "
        + ", ".join(f"{k}: `{v}`" for k, v in report["checkpoints"].items())
        + ". All figures also in `docs/figures/evaluation.json`.",
        "",
        "## Main table",
        "",
        *_table(rows),
        "",
        *_verdicts(rows),
        "",
        "![collapse curves](figures/eval-collapse.png)",
        "",
        "![jerk around seams](figures/eval-seams.png)",
        "",
        "## Filmstrips (a pose every 3 s, seed 0)",
        "",
        *[f"![{Path(f).stem}]({f})" for f in report["filmstrips"]],
        "",
        "## Control (TEDi, s = 1)",
        "",
        *_control(report["control"], report["reference"]),
        "",
        *_pace(report.get("pace")),
        "## How the baselines were trained",
        "",
        *_baselines(report.get("baselines")),
        "",
        *([*kept, ""] if kept else []),
        DEFINITIONS,
    ]
    path.write_text("\n".join(lines) + "\n")


def _command(checkpoints: dict[str, str], threads: int) -> list[str]:
    """The command that wrote the report: its checkpoints as given (the bundled TEDi model
    takes no --tedi)."""
    flags = [f"--{role} {path}" for role, path in checkpoints.items() if path != "bundled default"]
    return [
        "    tedi-eval report --data ../shared/data/bandai-namco --out docs \\",
        f"        {' '.join(flags)} --threads {threads}",
    ]


def _pace(pace: dict[str, Any] | None) -> list[str]:
    """The pace table of a conditioned model (report.py's `_pace`), with its heading."""
    if not pace:
        return []
    lines = [
        "## Pace per locomotion action (TEDi, s = 1, labelled)",
        "",
        f"One stream per action (seed 0, {pace['seconds']:g} s, cold start, the checkpoint's "
        "advice, foot lock on), against the median of the real clips of that action. The "
        '10-minute streams, minute by minute, are under "Action and style control".',
        "",
        "| action | ground speed / real | real (sizes/s) | joint speed / real | real (sizes/s) "
        "| jerk / real |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for action, a in pace["actions"].items():
        lines.append(
            f"| {action} | {a['ground_ratio']:.2f} | {a['real_ground']:.2f} | "
            f"{a['joints_ratio']:.2f} | {a['real_joints']:.2f} | {a['jerk_ratio']:.2f} |"
        )
    return [*lines, ""]


def _baselines(baselines: dict[str, Any] | None) -> list[str]:
    """What the three checkpoints were trained with, and the baselines' commands."""
    baselines = baselines or {}
    lines = [
        "Same data, data pipeline and network as the shipped model; only the noise levels",
        "differ (the TEDi row is the shipped model):",
        "",
        "| checkpoint | parameters (M) | steps | batch | p_random | curriculum steps |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for role, b in baselines.items():
        lines.append(
            f"| {role} | {b['parameters_m']} | {b['steps']} | {b['batch_size']} | "
            f"{b['p_random']} | {b['curriculum_steps']} |"
        )
    out, stair = baselines.get("outpaint", {}), baselines.get("ablation", {})
    return [
        *lines,
        "",
        "    tedi-train --data ../shared/data/bandai-namco --out runs/eval-outpaint \\",
        f"        --config {BASELINE_CONFIG} --threads 1 --steps {out.get('steps')} \\",
        f"        --p-random 1 --curriculum-steps {out.get('curriculum_steps')}",
        "    tedi-train --data ../shared/data/bandai-namco --out runs/eval-staircase \\",
        f"        --config {BASELINE_CONFIG} --threads 1 --steps {stair.get('steps')} --p-random 0",
        "",
        "The first draws one level per window for every sample (standard DDPM, every frame at the",
        "same level); the second only ever sees the inference staircases (the paper's ablation).",
    ]


def _advice(report: dict[str, Any]) -> str:
    advice = report["sampling"]["TEDi, s = 1"]["advice"]
    return ", ".join(f"{k} {v}" for k, v in advice.items()) or "none"


def _fmt(value: Any, spec: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float) and math.isinf(value):
        return "never"
    return format(max(value, 0.0) if spec == ".2f" and value > -1e-3 else value, spec)


def _table(rows: dict[str, dict[str, Any]]) -> list[str]:
    head = "| method | " + " | ".join(h for _, h, _ in COLUMNS) + " |"
    rule = "|---|" + "---:|" * len(COLUMNS)
    body = [
        f"| {name} | " + " | ".join(_fmt(row.get(k), f) for k, _, f in COLUMNS) + " |"
        for name, row in rows.items()
    ]
    return [head, rule, *body]


def _verdicts(rows: dict[str, dict[str, Any]]) -> list[str]:
    outpaint = rows.get("outpainting, fixed window, raw")
    out = []
    for name in ("TEDi, s = 1", "TEDi, s = 1, raw"):
        tedi = rows.get(name)
        if tedi and outpaint:
            better = tedi["pj"] < outpaint["pj"]
            out.append(
                f"- Peak jerk at the seams: {name} {tedi['pj']:.0f} against outpainting "
                f"{outpaint['pj']:.0f}: {'beats' if better else 'does NOT beat'} the baseline."
            )
    for name, row in rows.items():
        if name.startswith("real"):
            continue
        worst = min(row["speed_ratio_worst_minute"], row["variance_ratio_worst_minute"])
        low = min(row["speed_ratio_min"], row["variance_ratio_min"])
        verdict = "stays above" if worst >= 0.5 else "falls below"
        out.append(
            f"- {name}: worst minute {worst:.2f} of the real line (lowest 2-s window {low:.2f}): "
            f"minute by minute it {verdict} half the real line over the whole generation."
        )
    return out


def _control(control: dict[str, Any], ref: dict[str, Any]) -> list[str]:
    lines = ["| guide clip (at frame 150) | joint error | PJ into guide |", "|---|---:|---:|"]
    for name, g in control["guides"].items():
        lines.append(f"| {name} | {g['joint_error']:.2f} | {g['pj_into_guide']:.0f} |")
    t = control["trajectory"]
    lines += [
        "",
        f"Real jerk: mean {ref['jerk_mean']:.0f}, 95th percentile {ref['jerk_p95']:.0f}. "
        f"Trajectory (quarter circle, {t['path_length']:.1f} sizes): path error mean "
        f"{t['path_error_mean']:.2f}, max {t['path_error_max']:.2f} sizes.",
    ]
    return lines
