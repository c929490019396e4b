"""Plots of the evaluation report (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from trainer.policy.checkpoint import CycleRecord
from trainer.policy.results import HeatmapSample, PaperReference, SplitReport


def plot_training_curves(history: Sequence[CycleRecord], path: Path) -> Path:
    """Train and test reward per cycle (with the oracle and random levels), and loss."""
    fig, (ax_r, ax_l) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    c = np.array([h.cycle for h in history])
    if c.size:
        ax_r.plot(c, [h.train_reward for h in history], label="train batches (chosen action)")
        ax_r.plot(c, [h.test_reward for h in history], label="test batches (epsilon = 0)")
        ax_r.plot(c, [h.test_oracle_reward for h in history], "--", label="oracle (test states)")
        ax_r.plot(c, [h.test_random_reward for h in history], ":", label="random (test states)")
        ax_l.plot(c, [h.train_loss for h in history], color="tab:red")
        ax_l.set_yscale("log")
        eps = [h.epsilon for h in history]
        if any(e > 0 for e in eps):
            ax_e = ax_l.twinx()
            ax_e.plot(c, eps, color="tab:gray", alpha=0.6)
            ax_e.set_ylabel("epsilon")
    ax_r.set_ylabel("mean reward")
    ax_r.legend(fontsize="small")
    ax_r.set_title("Training")
    ax_l.set_ylabel("training loss (MSE, normalised)")
    ax_l.set_xlabel("cycle")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _yaw_rolled(values: NDArray[np.float64], n_yaw: int, n_pitch: int, centre_yaw: int) -> tuple[
    NDArray[np.float64], NDArray[np.int64]
]:
    """(n_yaw, n_pitch) grid rolled so that ``centre_yaw`` sits in the middle row (yaw
    wraps around), and the original yaw bucket of every row."""
    grid = values.reshape(n_yaw, n_pitch)
    shift = n_yaw // 2 - centre_yaw
    return np.roll(grid, shift, axis=0), np.roll(np.arange(n_yaw), shift)


def plot_heatmap(sample: HeatmapSample, n_yaw: int, n_pitch: int, path: Path) -> Path:
    """Predicted action values and true rewards of one state, yaw x pitch, as the
    paper's heatmaps: the initial view a square, the NBV a circle (oracle a star)."""
    yi0, _ = divmod(sample.initial_action, n_pitch)
    panels = [
        ("predicted value (policy)", np.asarray(sample.predicted, dtype=np.float64)),
        ("true reward (table)", np.asarray(sample.rewards, dtype=np.float64)),
    ]
    fig, axes = plt.subplots(1, 2, figsize=(8.5, 6.5), layout="constrained")
    for ax, (title, vals) in zip(axes, panels, strict=True):
        grid, rows = _yaw_rolled(vals, n_yaw, n_pitch, yi0)
        cmap = plt.get_cmap("viridis").with_extremes(bad="lightgray")
        im = ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, aspect="auto", origin="lower")
        fig.colorbar(im, ax=ax, shrink=0.8)

        def row_of(action: int, rows: NDArray[np.int64] = rows) -> tuple[int, int]:
            yi, pj = divmod(action, n_pitch)
            return int(np.flatnonzero(rows == yi)[0]), pj

        r0, p0 = row_of(sample.initial_action)
        ax.scatter([p0], [r0], marker="s", s=160, facecolors="none", edgecolors="blue",
                   linewidths=2.5, label="initial view")
        r1, p1 = row_of(sample.chosen_action)
        ax.scatter([p1], [r1], marker="o", s=160, facecolors="none", edgecolors="lime",
                   linewidths=2.5, label="NBV (policy)")
        if "true" in title:
            r2, p2 = row_of(sample.oracle_action)
            ax.scatter([p2], [r2], marker="*", s=110, color="red", label="best (oracle)")
        ax.set_yticks(range(n_yaw))
        ax.set_yticklabels([str(int(y)) for y in rows], fontsize=7)
        ax.set_xticks(range(n_pitch))
        ax.set_xlabel("pitch bucket")
        ax.set_ylabel("yaw bucket (wraps around)")
        ax.set_title(title, fontsize=10)
    handles, labels = axes[1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=3, fontsize="small")
    fig.suptitle(
        f"{sample.object_name} ({sample.split}), initial view (yaw, pitch) "
        f"{divmod(sample.initial_action, n_pitch)}"
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_angular_histogram(
    split: SplitReport, policy_name: str, paper: PaperReference, path: Path
) -> Path:
    """Angular difference between initial view and NBV, policy vs oracle, with the
    paper's mean +- std."""
    fig, ax = plt.subplots(figsize=(7, 4))
    bins = [10.0 * i for i in range(19)]
    styles: list[tuple[str, dict[str, Any]]] = [
        (policy_name, {"alpha": 0.7}),
        ("oracle", {"histtype": "step", "lw": 2, "color": "black"}),
    ]
    for name, style in styles:
        try:
            m = split.method(name)
        except KeyError:
            continue
        ax.hist(m.angular_differences_deg, bins=bins, label=f"{name} "
                f"({m.angular_difference_mean_deg:.1f} +- {m.angular_difference_std_deg:.1f} deg)",
                **style)
    mu, sd = paper.angular_difference_mean_deg, paper.angular_difference_std_deg
    ax.axvspan(mu - sd, mu + sd, color="tab:orange", alpha=0.15, label=f"paper {mu} +- {sd} deg")
    ax.axvline(mu, color="tab:orange")
    ax.set_xlabel("angle between initial view and NBV (deg)")
    ax.set_ylabel("states")
    ax.set_title(f"Angular difference ({split.name}, {split.n_states} states)")
    ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_choice_frequency(metrics_counts: Sequence[int], n_yaw: int, n_pitch: int,
                          title: str, path: Path) -> Path:
    """How often each action is chosen, yaw x pitch."""
    counts = np.asarray(metrics_counts, dtype=np.float64).reshape(n_yaw, n_pitch)
    share = counts / max(counts.sum(), 1.0)
    fig, ax = plt.subplots(figsize=(4.5, 6))
    im = ax.imshow(share, cmap="magma", aspect="auto", origin="lower")
    fig.colorbar(im, ax=ax, shrink=0.8, label="share of states")
    ax.set_xlabel("pitch bucket")
    ax.set_ylabel("yaw bucket")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
