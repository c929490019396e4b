"""Evaluation of a trained policy against baselines, on the same states.

Splits (from the checkpoint): ``train`` (the training states), ``heldout_views``
(held-out initial views of the training objects) and ``heldout_objects`` (every object
of the evaluated tables the policy was not trained on). Per split and method: mean
reward, oracle and regret, normalised score, top-1/top-k hit rates, Spearman
correlation, angular difference to the initial view, choice frequencies, and (with a
view store) the coverage gain. ``run(cfg)`` also writes the report when asked.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from tqdm import tqdm

from trainer.errors import DataError
from trainer.policy.baselines import (
    Baseline,
    BestFixedBaseline,
    NewSurfaceBaseline,
    OffsetBaseline,
    RandomBaseline,
)
from trainer.policy.checkpoint import Checkpoint
from trainer.policy.config import SPLIT_DESCRIPTIONS, EvalConfig
from trainer.policy.dataset import StateSet, build_states, encode_states, load_tables
from trainer.policy.geometry import angle_matrix_deg, coverage_gain_matrix
from trainer.policy.metrics import MethodMetrics, choose, compute_metrics
from trainer.policy.results import (
    EvalReport,
    HeatmapSample,
    PaperReference,
    SplitReport,
)
from trainer.policy.train import greedy_values
from trainer.tables import ObjectTable

log = logging.getLogger(__name__)

Clouds = Mapping[str, Mapping[int, NDArray[np.float32]]]  # object -> bucket -> cloud


# --------------------------------------------------------------------------- running
def load_clouds(path: Path, objects: tuple[str, ...], n_actions: int) -> dict[str, dict[int, Any]]:
    """Registered object-frame views of those ``objects`` that the TUR view store holds."""
    from trainer.views.store import ViewStore

    store = ViewStore.open(path)
    have = set(store.objects)
    out: dict[str, dict[int, Any]] = {}
    for obj in objects:
        if obj not in have:
            log.warning("view store %s has no views of %r", path, obj)
            continue
        views = store.views(obj)
        if views.grid.n_actions != n_actions:
            raise DataError(
                f"view store {path}: {obj!r} has {views.grid.n_actions} buckets, the model "
                f"{n_actions}"
            )
        out[obj] = dict(views.clouds)
    return out


def run(cfg: EvalConfig) -> EvalReport:
    """Evaluate the checkpoint at ``cfg.model``; write the report if ``cfg.out_dir``."""
    ck = Checkpoint.load(cfg.model)
    db = cfg.db or ck.config.db
    tables = load_tables(db)
    clouds = None
    if cfg.view_store is not None:
        clouds = load_clouds(cfg.view_store, tuple(sorted(tables)), ck.n_actions)
    report = evaluate(ck, tables, cfg, clouds, db_label=str(db))
    if cfg.out_dir is not None:
        from trainer.policy.report import write_report

        write_report(report, cfg.out_dir)
    return report


def evaluate(
    ck: Checkpoint,
    tables: Mapping[str, ObjectTable],
    cfg: EvalConfig,
    clouds: Clouds | None = None,
    db_label: str = "",
) -> EvalReport:
    """Metrics of the policy and the baselines on every split of ``tables``."""
    tc = ck.config
    grid = tc.grid
    states = build_states(tables, tc.alpha, tc.allow_same_view)
    if states.radii_m != ck.radii_m:
        raise DataError(f"tables have radii {states.radii_m}, the model {ck.radii_m}")
    if states.n_actions != ck.n_actions:
        raise DataError(f"tables have {states.n_actions} actions, the model {ck.n_actions}")
    angles = angle_matrix_deg(grid)
    net = ck.build_network()
    obs = torch.from_numpy(encode_states(states, grid, tc.observation, ck.normalisation))
    values = greedy_values(net, obs).numpy().astype(np.float64) * ck.normalisation.reward_scale
    policy_name = f"policy ({tc.mode})"

    notes: list[str] = []
    baselines: list[Baseline] = []
    for b in cfg.baselines:
        if b == "random":
            baselines.append(RandomBaseline(cfg.seed))
        elif b == "best_fixed":
            baselines.append(BestFixedBaseline(tuple(ck.train_action_mean_reward)))
        elif b == "offset":
            baselines.append(
                OffsetBaseline(grid, angles, cfg.offset_yaw_deg, cfg.offset_pitch_deg)
            )
        elif b == "new_surface":
            if clouds is None:
                notes.append("no view store given: the new-surface baseline is not evaluated")
            else:
                baselines.append(
                    NewSurfaceBaseline(
                        clouds, cfg.new_surface_distance_m, cfg.new_surface_sample_points,
                        cfg.seed,
                    )
                )
    if clouds is None:
        notes.append("no view store given: coverage gain is not evaluated")
    else:
        missing = [o for o in states.object_names if o not in clouds]
        if missing:
            notes.append(f"no views of {missing}: coverage gain and the new-surface baseline "
                         "are not evaluated on them")

    rng = np.random.default_rng(cfg.seed)
    split_idx = _split_indices(states, ck)
    reports: list[SplitReport] = []
    chosen_by_split: dict[str, tuple[NDArray[np.int64], NDArray[np.int64]]] = {}
    bar_off = None if cfg.show_progress else True  # None: drawn on a terminal only
    for name in tqdm(cfg.splits, desc="evaluate", unit="split", disable=bar_off):
        idx = split_idx[name]
        if cfg.max_states_per_split is not None and idx.size > cfg.max_states_per_split:
            idx = np.sort(rng.choice(idx, cfg.max_states_per_split, replace=False))
        if idx.size == 0:
            notes.append(f"split {name!r} is empty: not evaluated")
            continue
        sub = states.subset(idx)
        coverage = None
        if clouds is not None:
            coverage = _coverage(sub, clouds, cfg.coverage_voxel_m)
        methods: list[MethodMetrics] = []

        def add(method: str, scores: NDArray[np.float64], sub: StateSet = sub,
                coverage: NDArray[np.float64] | None = coverage,
                into: list[MethodMetrics] = methods) -> NDArray[np.int64]:
            chosen = choose(scores, sub.mask)
            into.append(
                compute_metrics(
                    method, chosen, sub.rewards, sub.mask, initial=sub.action,
                    angles_deg=angles, n_pitch=grid.n_pitch, scores=scores,
                    coverage=coverage, top_k=cfg.top_k,
                )
            )
            return chosen

        policy_chosen = add(policy_name, values[idx])
        chosen_by_split[name] = (idx, policy_chosen)
        add("oracle", np.where(sub.mask, sub.rewards, -np.inf))
        for baseline in baselines:
            scores = baseline.scores(sub)
            usable = (sub.mask & np.isfinite(scores)).any(axis=1)
            if not usable.all():
                notes.append(
                    f"{baseline.name} on {name}: {int((~usable).sum())} states without "
                    "scores (missing views): not evaluated there"
                )
                continue
            add(baseline.name, scores)
        reports.append(
            SplitReport(
                name, SPLIT_DESCRIPTIONS[name],
                tuple(sorted({states.object_names[int(o)] for o in sub.object_idx})),
                sub.n_states, tuple(methods), tuple(sub.keys()),
            )
        )
    samples = _heatmap_samples(states, values, chosen_by_split, cfg.n_heatmaps, rng)
    return EvalReport(
        model=str(cfg.model),
        db=db_label,
        view_store=None if cfg.view_store is None else str(cfg.view_store),
        mode=tc.mode,
        alpha=tc.alpha,
        cycles_done=ck.cycles_done,
        n_yaw=grid.n_yaw,
        n_pitch=grid.n_pitch,
        training_objects=ck.training_objects,
        policy_name=policy_name,
        splits=tuple(reports),
        samples=samples,
        history=tuple(ck.history),
        paper=PaperReference(),
        notes=tuple(notes),
    )


def _split_indices(states: StateSet, ck: Checkpoint) -> dict[str, NDArray[np.int64]]:
    trained = set(ck.training_objects)
    other = np.array(
        [i for i, (o, _) in enumerate(states.keys()) if o not in trained], dtype=np.int64
    )
    return {
        "train": states.select(ck.train_states),
        "heldout_views": states.select(ck.heldout_view_states),
        "heldout_objects": other,
    }


def _coverage(sub: StateSet, clouds: Clouds, voxel_m: float) -> NDArray[np.float64]:
    out = np.full((sub.n_states, sub.n_actions), np.nan)
    for o, obj in enumerate(sub.object_names):
        rows = np.flatnonzero(sub.object_idx == o)
        if rows.size and obj in clouds:
            out[rows] = coverage_gain_matrix(clouds[obj], sub.action[rows], sub.n_actions, voxel_m)
    return out


def _heatmap_samples(
    states: StateSet,
    values: NDArray[np.float64],
    chosen_by_split: Mapping[str, tuple[NDArray[np.int64], NDArray[np.int64]]],
    n: int,
    rng: np.random.Generator,
) -> tuple[HeatmapSample, ...]:
    """Up to ``n`` states, round robin over the splits (held-out objects first)."""
    order = [s for s in ("heldout_objects", "heldout_views", "train") if s in chosen_by_split]
    pools = {s: list(rng.permutation(chosen_by_split[s][0].size)) for s in order}
    out: list[HeatmapSample] = []
    while len(out) < n and any(pools.values()):
        for s in order:
            if len(out) >= n or not pools[s]:
                continue
            j = int(pools[s].pop())
            idx, chosen = chosen_by_split[s]
            i = int(idx[j])
            r = np.where(states.mask[i], states.rewards[i], np.nan)
            out.append(
                HeatmapSample(
                    split=s,
                    object_name=states.object_names[int(states.object_idx[i])],
                    initial_action=int(states.action[i]),
                    predicted=tuple(float(v) for v in values[i]),
                    rewards=tuple(float(v) for v in r),
                    chosen_action=int(chosen[j]),
                    oracle_action=int(np.nanargmax(np.where(states.mask[i], r, -np.inf))),
                )
            )
    return tuple(out)
