"""The benchmark's report: ``report.md`` with plots, and ``results.json``."""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from trainer.benchmark.choosers import GT_SAMPLES, RANDOM_REPEATS
from trainer.benchmark.coverage import DEFAULT_TOLERANCE_M
from trainer.benchmark.episodes import EpisodeResults
from trainer.benchmark.single import ScoreTable
from trainer.benchmark.split import DEV_FOLDS, SPLIT_VERSION, TEST_FAMILIES
from trainer.benchmark.stats import Interval, bootstrap_weights, mean_interval

if TYPE_CHECKING:
    from trainer.benchmark.config import BenchConfig
    from trainer.benchmark.results import BenchResult, ModelEvaluation

PAPER_ANGLE = "61.8 +- 19.2 deg (16 ShapeNet objects x 10 initial views)"


def _f(v: float | None, d: int = 3) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.{d}f}"


def _iv(i: Interval | None, d: int = 3) -> str:
    if i is None:
        return "(reference)"
    return f"{_f(i.estimate, d)} [{_f(i.low, d)}, {_f(i.high, d)}]"


def score_markdown(t: ScoreTable) -> list[str]:
    lines = [f"{t.n_states} states of {len(t.objects)} objects; intervals: 95 % two-stage "
             "bootstrap over objects and states; paired difference = "
             f"`{t.reference}` minus the method.", "",
             "| method | normalised score | paired difference | regret | top-1 | top-5 | "
             "angle to initial (deg) |", "|---|---|---|---|---|---|---|"]
    for m in t.methods:
        name = m.method + (" *" if m.privileged else "")
        lines.append(f"| {name} | {_iv(m.score)} | {_iv(m.vs_reference)} | "
                     f"{_iv(m.regret, 1)} | {_f(m.top1, 2)} | {_f(m.top5, 2)} | "
                     f"{m.angle_mean_deg:.1f} +- {m.angle_std_deg:.1f} |")
    lines += ["", "\\* privileged: sees more than the policy (new surface: the candidate's own "
              "cloud; oracle: every reward).", ""]
    fams = sorted(t.per_family)
    names = [m.method for m in t.methods]
    lines += ["Normalised score per family:", "",
              "| method | " + " | ".join(fams) + " |", "|---" * (len(fams) + 1) + "|"]
    for n in names:
        lines.append(f"| {n} | " + " | ".join(_iv(t.per_family[f][n], 2) for f in fams) + " |")
    return lines


def episode_summary(ep: EpisodeResults, k: int, reference: str, n_boot: int, seed: int
                    ) -> list[dict[str, Any]]:
    ref = ep.per_episode_auc(reference, k)
    groups = np.array([ep.object_names.index(n) for n in ref.object_names], dtype=np.int64)
    w = bootstrap_weights(groups, n_boot, seed)
    out = []
    for c in ep.choosers:
        auc = ep.per_episode_auc(c.chooser, k)
        cov = ep.per_episode_coverage(c.chooser, k)
        ch = ep.per_episode_chamfer_m(c.chooser, k)
        out.append({
            "method": c.chooser, "privileged": c.privileged,
            "auc": mean_interval(auc.values, w),
            "coverage": mean_interval(cov.values, w),
            "chamfer_mm": mean_interval(1000.0 * ch.values, w),
            "vs_reference": None if c.chooser == reference
            else mean_interval(ref.values - auc.values, w),
            "betti_evaluations": int(c.betti_evaluations.sum()),
            "curve": [float(v) for v in ep.coverage_curve(c.chooser)],
        })
    return out


def _plots(result: BenchResult, ep_rows: list[dict[str, Any]], out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    made = []
    fig, ax = plt.subplots(figsize=(6, 4))
    for r in ep_rows:
        ax.plot(range(len(r["curve"])), r["curve"], marker="o", ms=3,
                ls="--" if r["privileged"] else "-", label=r["method"])
    ax.set_xlabel("further views")
    ax.set_ylabel("coverage of the ground truth (2 mm)")
    ax.set_title("multi-view episodes, test families")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "coverage.png", dpi=110)
    plt.close(fig)
    made.append("coverage.png")

    t = result.test
    assert t is not None
    fams = sorted(t.per_family)
    names = [m.method for m in t.methods]
    fig, ax = plt.subplots(figsize=(7, 4))
    width = 0.8 / len(names)
    for j, n in enumerate(names):
        vals = [t.per_family[f][n].estimate for f in fams]
        lo = [t.per_family[f][n].estimate - t.per_family[f][n].low for f in fams]
        hi = [t.per_family[f][n].high - t.per_family[f][n].estimate for f in fams]
        ax.bar(np.arange(len(fams)) + j * width, vals, width, yerr=[lo, hi], label=n,
               capsize=2)
    ax.set_xticks(np.arange(len(fams)) + 0.4 - width / 2, fams)
    ax.set_ylabel("normalised score")
    ax.axhline(0, color="k", lw=0.5)
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out / "score_per_family.png", dpi=110)
    plt.close(fig)
    made.append("score_per_family.png")

    g = result.grid
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.2))
    from trainer.benchmark.config import DEFAULT, LOOKUP

    for ax, name in zip(axes, (DEFAULT, LOOKUP), strict=True):
        counts = np.bincount(np.asarray(t.method(name).chosen), minlength=g.n_actions)
        ax.imshow(counts.reshape(g.n_yaw, g.n_pitch).T, origin="lower", aspect="auto")
        ax.set_title(f"{name}: chosen buckets", fontsize=8)
        ax.set_xlabel("yaw bucket")
        ax.set_ylabel("pitch bucket")
    fig.tight_layout()
    fig.savefig(out / "choices.png", dpi=110)
    plt.close(fig)
    made.append("choices.png")
    return made


def _jsonable(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, Interval):
        return _jsonable(asdict(v))
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.integer | np.floating):
        return _jsonable(v.item())
    return v


def _episode_rows(episodes: object | None, cfg: BenchConfig) -> list[dict[str, Any]]:
    """:func:`episode_summary` against the default policy (none without episodes)."""
    from trainer.benchmark.config import DEFAULT

    if not isinstance(episodes, EpisodeResults):
        return []
    return episode_summary(episodes, cfg.auc_views, DEFAULT, cfg.n_boot, cfg.seed)


#: The plots of a test evaluation (a cross-validation-only report removes earlier ones).
TEST_PLOTS = ("coverage.png", "score_per_family.png", "choices.png")


def write_report(result: BenchResult, cfg: BenchConfig) -> Path:
    out = cfg.out_dir
    out.mkdir(parents=True, exist_ok=True)
    ep_rows = _episode_rows(result.episodes, cfg)
    plots = _plots(result, ep_rows, out) if ep_rows and result.test is not None else []
    for stale in sorted(set(TEST_PLOTS) - set(plots)):  # from an earlier run: not this one's
        (out / stale).unlink(missing_ok=True)
    s = result.split
    lines = [
        "# NBV benchmark", "",
        f"Split v{SPLIT_VERSION}, by family: test families {list(TEST_FAMILIES)} "
        f"({len(s.test_objects)} objects here: {', '.join(s.test_objects)}); development "
        f"families by fold {[list(f) for f in DEV_FOLDS]} ({len(s.dev_objects)} objects, "
        f"{len(s.folds)} folds). Grid {result.grid.n_yaw} x {result.grid.n_pitch}; "
        f"alpha {cfg.alpha}. "
        + ("Cross-validation only: nothing was fitted for, or evaluated on, the test families."
           if result.test is None else
           f"The models tested were trained on the {len(result.training_objects)} development "
           "objects; no test-family object reached training (checked on the written "
           "models)."), "",
        "## Choice of the default policy (validation folds only)", "",
        "| candidate | configuration | pooled validation score | per fold |", "|---|---|---|---|",
    ]
    for c in result.candidates:
        mark = " (chosen)" if c.label == result.chosen else ""
        lines.append(f"| {c.label}{mark} | {c.description} | {_f(c.validation_score)} | "
                     + ", ".join(_f(v) for v in c.per_fold) + " |")
    lines += ["", "### All methods on the pooled validation folds", ""]
    lines += score_markdown(result.validation)
    if result.test is None:
        lines += ["", "Cross-validation only (`--cv-only`): the test families were not "
                  "evaluated.", ""]
    else:
        lines += ["", "## Test families: single next view", ""]
        lines += score_markdown(result.test)
        lines += ["", f"The paper's angle between the initial view and the NBV: {PAPER_ANGLE}.",
                  ""]
    lines += episodes_markdown(ep_rows, cfg)
    if result.external is not None:
        lines += ["## Other objects (outside the split, never trained on)", "",
                  *score_markdown(result.external), ""]
    lines += [f"![{p}]({p})" for p in plots]
    lines += ["", "Time per stage: " + ", ".join(f"{k} {v:.0f} s"
                                                 for k, v in result.seconds.items())]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    doc = {
        "split_version": SPLIT_VERSION, "test_objects": s.test_objects,
        "dev_objects": s.dev_objects, "families": dict(s.families),
        "training_objects": result.training_objects, "chosen": result.chosen,
        "candidates": [asdict(c) for c in result.candidates],
        "validation": asdict(result.validation),
        "test": None if result.test is None else asdict(result.test),
        "episodes": ep_rows, "seconds": dict(result.seconds),
    }
    (out / "results.json").write_text(json.dumps(_jsonable(doc), indent=1))
    return path


def episodes_markdown(ep_rows: list[dict[str, Any]], cfg: BenchConfig) -> list[str]:
    lines: list[str] = []
    if ep_rows:
        k = cfg.auc_views
        lines += [
            "## Test families: multi-view episodes against the ground truth", "",
            f"{cfg.episodes_per_object} episodes per test object from seeded random initial "
            f"views, {cfg.k_views} further views chosen greedily (state: the union so far). "
            f"Coverage: share of {GT_SAMPLES} ground-truth surface samples within "
            f"{1000 * DEFAULT_TOLERANCE_M:g} mm of a captured point. AUC@{k}: mean coverage "
            f"after 1..{k} further views. Chamfer: symmetric, mean of both directions' "
            f"nearest distances, halved. Random: {RANDOM_REPEATS} runs per start. Intervals "
            "over objects and episodes.", "",
            f"| method | AUC@{k} | paired difference (default - method) | coverage@{k} | "
            f"Chamfer@{k} (mm) | Betti evaluations |", "|---|---|---|---|---|---|",
        ]
        for r in ep_rows:
            name = r["method"] + (" *" if r["privileged"] else "")
            lines.append(f"| {name} | {_iv(r['auc'])} | {_iv(r['vs_reference'])} | "
                         f"{_iv(r['coverage'])} | {_iv(r['chamfer_mm'], 2)} | "
                         f"{r['betti_evaluations']} |")
        lines += ["", "Published anchors for scale (30 views, house-scale scenes): GenNBV 92 % "
                  "coverage / AUC 87 %, Hestia 97 % / 93 %.", ""]
    return lines


def write_model_report(ev: ModelEvaluation, cfg: BenchConfig) -> Path:
    """The report of a given model on given objects."""
    out = cfg.out_dir
    out.mkdir(parents=True, exist_ok=True)
    ep_rows = _episode_rows(ev.episodes, cfg)
    lines = ["# NBV benchmark: a given model on given objects", "",
             f"Model {ev.bundle}, trained on {len(ev.training_objects)} objects."]
    if ev.leaked:
        lines.append(f"**Warning:** the model was trained on {', '.join(ev.leaked)}.")
    lines += ["", "## Single next view", "", *score_markdown(ev.table)]
    lines += episodes_markdown(ep_rows, cfg)
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    (out / "results.json").write_text(json.dumps(_jsonable(
        {"table": asdict(ev.table), "episodes": ep_rows, "leaked": ev.leaked}), indent=1))
    return path


def summary_lines(result: BenchResult, auc_views: int = 6) -> list[str]:
    """The test table in a few console lines (the validation table with ``--cv-only``)."""
    t = result.test if result.test is not None else result.validation
    out = [f"choice on the validation folds: {result.chosen} ("
           + ", ".join(f"{c.label} {c.validation_score:.3f}" for c in result.candidates) + ")",
           f"{t.label} ({t.n_states} states of {len(t.objects)} objects), normalised score "
           f"[95 % CI]; paired = {t.reference} minus the method:"]
    for m in t.methods:
        vs = "" if m.vs_reference is None else f"   paired {_iv(m.vs_reference)}"
        priv = " (privileged)" if m.privileged else ""
        out.append(f"  {m.method + priv:40s} {_iv(m.score)}{vs}")
    ep = result.episodes
    if isinstance(ep, EpisodeResults):
        k = min(auc_views, ep.config.k_views)
        out.append(f"multi-view episodes ({len(ep.object_names)} objects x "
                   f"{ep.config.n_episodes_per_object}): coverage AUC@{k}, coverage@{k}")
        for c in ep.choosers:
            priv = " (privileged)" if c.privileged and "privileged" not in c.chooser else ""
            out.append(f"  {c.chooser + priv:40s} {ep.auc(c.chooser, k):.3f}   "
                       f"{ep.final_coverage(c.chooser, k):.3f}")
    return out
