"""The evaluation report: report.md (a table of every metric), metrics.json, plots."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from trainer.policy.metrics import MethodMetrics, fmt
from trainer.policy.plots import (
    plot_angular_histogram,
    plot_choice_frequency,
    plot_heatmap,
    plot_training_curves,
)
from trainer.policy.results import EvalReport, SplitReport


@dataclass(frozen=True)
class ReportFiles:
    markdown: Path
    metrics_json: Path
    plots: tuple[Path, ...]


def _row(m: MethodMetrics, n_pitch: int) -> str:
    yp = (f"({m.most_chosen_yaw_bucket}, {m.most_chosen_pitch_bucket}) "
          f"{100 * m.most_chosen_share:.0f}%")
    cells = [
        m.method,
        fmt(m.mean_reward, 2),
        fmt(m.regret, 2),
        fmt(m.normalised_score),
        fmt(m.top1_hit_rate),
        fmt(m.topk_hit_rate),
        fmt(m.spearman),
        f"{m.angular_difference_mean_deg:.1f} +- {m.angular_difference_std_deg:.1f}",
        yp,
        fmt(m.coverage_gain),
    ]
    return "| " + " | ".join(cells) + " |"


def split_table(s: SplitReport, n_pitch: int) -> list[str]:
    k = s.methods[0].top_k if s.methods else 5
    m0 = s.methods[0]
    lines = [
        f"## {s.name}: {s.description}",
        "",
        f"{s.n_states} states of {', '.join(s.objects)}. Oracle (best action in the table) "
        f"mean reward {m0.oracle_reward:.2f}; a random action {m0.random_reward:.2f} "
        "(expected).",
        "",
        "| method | mean reward | regret | normalised score | top-1 hit | "
        f"top-{k} hit | Spearman | angle to initial view (deg) | most chosen (yaw, pitch) "
        "share | coverage gain |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|---:|",
    ]
    lines += [_row(m, n_pitch) for m in s.methods]
    return [*lines, ""]


def render_markdown(report: EvalReport, plots: dict[str, Path]) -> str:
    p = report.paper
    lines = [
        "# Policy evaluation",
        "",
        f"- model: `{report.model}` ({report.mode} mode, {report.cycles_done} cycles, "
        f"alpha = {report.alpha})",
        f"- tables: `{report.db}`; view store: "
        + (f"`{report.view_store}`" if report.view_store else "none"),
        f"- training objects: {', '.join(report.training_objects)}",
        f"- action grid: {report.n_yaw} yaw x {report.n_pitch} pitch buckets",
        "",
        "Metrics: mean reward of the chosen action (reward = V(initial U view) - V(initial));",
        "regret = oracle - mean reward; normalised score = (method - random) / "
        "(oracle - random);",
        "top-k hit: the chosen action is among the k best of the table (ties count);",
        "Spearman: rank correlation of the method's action scores with the true rewards, "
        "mean over states;",
        "angle: between the viewing directions of the initial view and the chosen view "
        "(mean +- std);",
        "coverage gain: fraction of the object's surface (union of all its views, "
        "voxelised) newly covered by the chosen view.",
        "",
    ]
    if "training" in plots:
        lines += ["## Training", "", f"![training curves]({plots['training'].name})", ""]
    for s in report.splits:
        lines += split_table(s, report.n_pitch)
    lines += [
        "## Compared with the paper",
        "",
        f"The paper reports a mean angular difference of {p.angular_difference_mean_deg} +- "
        f"{p.angular_difference_std_deg} deg between initial view and NBV over "
        f"{p.angular_difference_tests} tests (ShapeNet objects), and the action (yaw "
        f"{p.most_chosen_yaw_bucket}, pitch {p.most_chosen_pitch_bucket}) chosen in "
        f"{100 * p.most_chosen_share:.0f}% of its tests.",
        "",
        "| split | states | angle (deg) | most chosen (yaw, pitch) | share |",
        "|---|---:|---:|---|---:|",
    ]
    for s in report.splits:
        try:
            m = s.method(report.policy_name)
        except KeyError:
            continue
        lines.append(
            f"| {s.name} | {s.n_states} | {m.angular_difference_mean_deg:.1f} +- "
            f"{m.angular_difference_std_deg:.1f} | ({m.most_chosen_yaw_bucket}, "
            f"{m.most_chosen_pitch_bucket}) | {100 * m.most_chosen_share:.0f}% |"
        )
    lines.append(
        f"| paper | {p.angular_difference_tests} | {p.angular_difference_mean_deg} +- "
        f"{p.angular_difference_std_deg} | ({p.most_chosen_yaw_bucket}, "
        f"{p.most_chosen_pitch_bucket}) | {100 * p.most_chosen_share:.0f}% |"
    )
    lines.append("")
    hist = [k for k in plots if k.startswith("angles_")]
    freq = [k for k in plots if k.startswith("choices_")]
    for k in hist + freq:
        lines += [f"![{k}]({plots[k].name})", ""]
    heat = [k for k in plots if k.startswith("heatmap_")]
    if heat:
        lines += [
            "## Action-value heatmaps",
            "",
            "Yaw rows x pitch columns, yaw rolled so that the initial view (blue square) is "
            "in the middle row (yaw wraps around); green circle: the policy's NBV; red star: "
            "the best action in the table; grey: masked buckets.",
            "",
        ]
        lines += [f"![{k}]({plots[k].name})" for k in heat]
        lines.append("")
    if report.notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in report.notes] + [""]
    return "\n".join(lines)


def write_report(report: EvalReport, out_dir: Path) -> ReportFiles:
    """Write report.md, metrics.json and the plots into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    plots: dict[str, Path] = {}
    if report.history:
        plots["training"] = plot_training_curves(report.history, out_dir / "training_curves.png")
    for s in report.splits:
        try:
            s.method(report.policy_name)
        except KeyError:
            continue
        plots[f"angles_{s.name}"] = plot_angular_histogram(
            s, report.policy_name, report.paper, out_dir / f"angles_{s.name}.png"
        )
        plots[f"choices_{s.name}"] = plot_choice_frequency(
            s.method(report.policy_name).choice_counts, report.n_yaw, report.n_pitch,
            f"policy choices ({s.name})", out_dir / f"choices_{s.name}.png",
        )
    for i, sample in enumerate(report.samples):
        plots[f"heatmap_{i}"] = plot_heatmap(
            sample, report.n_yaw, report.n_pitch, out_dir / f"heatmap_{i}.png"
        )
    md = out_dir / "report.md"
    md.write_text(render_markdown(report, plots))
    js = out_dir / "metrics.json"
    js.write_text(report.to_json())
    return ReportFiles(md, js, tuple(plots.values()))
