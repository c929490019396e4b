"""The episode's summary: a Markdown table of the steps and a plot of V and points."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

PLOT_FILE = "progress.png"


def plot_progress(path: Path, steps: Sequence[Any], title: str) -> Path:
    """V (left axis) and the union's point count (right axis) per step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = [s.step for s in steps]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(x, [s.value for s in steps], "o-", color="tab:blue", label="V")
    ax.set_xlabel("step")
    ax.set_ylabel("topological value V", color="tab:blue")
    ax2 = ax.twinx()
    ax2.plot(x, [s.points for s in steps], "s--", color="tab:orange", label="points")
    ax2.set_ylabel("points in the union", color="tab:orange")
    ax.set_title(title)
    ax.set_xticks(x)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _fmt(x: float | None, spec: str = "+.2f") -> str:
    return "-" if x is None else format(x, spec)


def write_summary(out: Path, episode_id: str, steps: Sequence[Any], reason: str,
                  doc: dict[str, Any]) -> Path:
    """``summary.md`` (and ``progress.png``) in ``out``."""
    if steps:
        plot_progress(out / PLOT_FILE, steps, f"episode {episode_id} ({doc.get('policy')})")
    lines = [
        f"# Episode {episode_id}",
        "",
        f"- object: {doc.get('object')}; policy: {doc.get('policy')}"
        + (f" ({doc.get('model')})" if doc.get("model") else ""),
        f"- recording: `{doc.get('session_dir')}` (every capture carries session id "
        f"`{episode_id}`)",
        f"- grid {doc.get('grid')}, radii {doc.get('radii_m')} m, voxel {doc.get('voxel_m')} m, "
        f"alpha {doc.get('alpha')}",
        f"- ended: {reason}",
        "",
        "| step | view | ticks (yaw, pitch) | capture | predicted R | realised R | beta0 | "
        "beta1 | V | points | registration | decision s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in steps:
        lines.append(
            f"| {s.step} | {s.action} | ({s.yaw_ticks}, {s.pitch_ticks}) | {s.index} | "
            f"{_fmt(s.predicted_reward)} | {_fmt(s.realised_reward)} | {s.beta0} | "
            f"{s.beta1} | {s.value:.2f} | {s.points} | {s.registration.split(':')[0]} | "
            f"{s.timing_s.get('decision_s', 0.0):.3f} |")
    if steps:
        lines += ["", f"![V and points per step]({PLOT_FILE})"]
    path = out / "summary.md"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
