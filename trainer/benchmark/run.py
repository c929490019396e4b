"""The benchmark protocol on tables, views and recordings that exist (``run(cfg)``).

1. The objects' families decide the split (:mod:`trainer.benchmark.split`).
2. Cross-validation over the development families: in every fold each method is fitted
   on the training families and scored on the validation families. The candidate
   configurations of the feature policy (:data:`CANDIDATES`) are compared on the pooled
   validation states; the best one becomes the ``default`` policy. The test families
   play no part in this.
3. Every method is fitted on all development families and scored once on the test
   families (single step), then run in multi-view episodes there.

Capturing, registering and hashing come before (``bench/nbv_bench.py`` runs them).
"""

from __future__ import annotations

import logging
import pickle
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from trainer.actions import ActionGrid
from trainer.benchmark.config import (
    BEST_FIXED,
    CANDIDATES,
    DEFAULT,
    LOOKUP,
    NEW_SURFACE,
    OFFSET,
    PAPER,
    BenchConfig,
    Candidate,
)
from trainer.benchmark.data import BenchObject, load_objects
from trainer.benchmark.methods import (
    BestFixedMethod,
    LookupMethod,
    Policy,
    describe,
)
from trainer.benchmark.paper import PaperNetwork, file_sha256
from trainer.benchmark.results import BenchResult, CandidateResult, ModelEvaluation
from trainer.benchmark.single import ORACLE, RANDOM, ScoreTable, score_table
from trainer.benchmark.split import SPLIT_VERSION, check_disjoint, make_split
from trainer.errors import ConfigError, DataError
from trainer.policy.baselines import NewSurfaceBaseline, OffsetBaseline
from trainer.policy.dataset import StateSet, build_states, load_tables, table_voxel_size_m
from trainer.policy.geometry import angle_matrix_deg
from trainer.tables import ObjectTable

log = logging.getLogger(__name__)

def _states(objects: Mapping[str, BenchObject], names: Sequence[str], alpha: float) -> StateSet:
    return build_states({n: objects[n].table for n in names}, alpha, objects=list(names))


def _tables(objects: Mapping[str, BenchObject], names: Sequence[str]) -> dict[str, ObjectTable]:
    return {n: objects[n].table for n in names}


def _grid(objects: Mapping[str, BenchObject]) -> ActionGrid:
    grids = {o.table.grid for o in objects.values()}
    if len(grids) != 1 or None in grids:
        raise DataError(f"the objects' tables are on {len(grids)} different (or unknown) grids")
    g = grids.pop()
    assert g is not None
    return g


def _baseline_scores(train: StateSet, test: StateSet, objects: Mapping[str, BenchObject], *,
                     grid: ActionGrid, angles: NDArray[np.float64], seed: int
                     ) -> dict[str, NDArray[np.float64]]:
    out = {
        LOOKUP: LookupMethod().fit(train).scores(test),
        BEST_FIXED: BestFixedMethod().fit(train).scores(test),
        OFFSET: OffsetBaseline(grid, angles).scores(test),
    }
    clouds = {n: o.views for n, o in objects.items() if n in test.object_names}
    out[NEW_SURFACE] = NewSurfaceBaseline(clouds, seed=seed).scores(test)
    return out


def _concat_scores(parts: list[tuple[NDArray[np.int64], NDArray[np.float64]]], n: int, A: int
                   ) -> NDArray[np.float64]:
    out = np.full((n, A), np.nan)
    for idx, s in parts:
        out[idx] = s
    return out


def run(cfg: BenchConfig) -> BenchResult:
    """Cross-validate, choose, test and write the report to ``cfg.out_dir``."""
    t0 = time.perf_counter()
    tables = load_tables(cfg.db)
    objects = load_objects(cfg.recordings, cfg.store_dir, tables, cfg.objects,
                           cache_dir=cfg.feature_cache_dir)
    if not objects:
        raise DataError(f"no object has a table in {cfg.db}, views in {cfg.store_dir} and a "
                        f"recording in {list(map(str, cfg.recordings))}")
    return run_on_objects(objects, cfg, load_s=time.perf_counter() - t0,
                          view_voxel_m=table_voxel_size_m(cfg.db))


def run_on_objects(objects: Mapping[str, BenchObject], cfg: BenchConfig, load_s: float = 0.0,
                   view_voxel_m: float | None = None) -> BenchResult:
    """The protocol on loaded objects (see the module)."""
    t0 = time.perf_counter()
    seconds: dict[str, float] = {"load": load_s}
    split = make_split({n: o.family for n, o in objects.items()})
    if not split.test_objects:
        raise ConfigError("no test-family object among the inputs: nothing to report")
    grid = _grid(objects)
    angles = angle_matrix_deg(grid)
    families = split.families
    models = cfg.out_dir / "models"
    models.mkdir(parents=True, exist_ok=True)
    seconds["split"] = time.perf_counter() - t0

    # ---------------------------------------------------------- cross-validation
    t = time.perf_counter()
    dev = _states(objects, split.dev_objects, cfg.alpha)
    dev_keys = {k: i for i, k in enumerate(dev.keys())}
    parts: dict[str, list[tuple[NDArray[np.int64], NDArray[np.float64]]]] = {}
    fold_scores: dict[str, list[float]] = {c.label: [] for c in CANDIDATES}
    for fold in split.folds:
        tr = _states(objects, fold.train_objects, cfg.alpha)
        va = _states(objects, fold.val_objects, cfg.alpha)
        idx = np.array([dev_keys[k] for k in va.keys()], dtype=np.int64)  # noqa: SIM118
        fold_methods = _baseline_scores(tr, va, objects, grid=grid, angles=angles, seed=cfg.seed)
        for cand in CANDIDATES:
            pol = cand.policy(grid, cfg.seed).fit(tr, objects)
            fold_methods[f"candidate {cand.label}"] = pol.scores(va, objects)
        paper = PaperNetwork(models / f"paper-fold{fold.index}.pt").fit(
            _tables(objects, fold.train_objects), cfg.paper, cfg.alpha, db=cfg.db)
        fold_methods[PAPER] = paper.scores(va)
        for name, s in fold_methods.items():
            parts.setdefault(name, []).append((idx, s))
        one = score_table(f"fold {fold.index}", va, {k: v for k, v in fold_methods.items()
                                                     if k.startswith("candidate")},
                          families, angles, reference=RANDOM, n_boot=10, seed=cfg.seed)
        for cand in CANDIDATES:
            fold_scores[cand.label].append(one.method(f"candidate {cand.label}").score.estimate)
        log.info("fold %d: %s", fold.index, {k: round(v[-1], 3) for k, v in fold_scores.items()})
    val_scores = {name: _concat_scores(p, dev.n_states, dev.n_actions)
                  for name, p in parts.items()}
    covered = np.isfinite(val_scores[LOOKUP]).any(axis=1)
    dev_val = dev.subset(np.flatnonzero(covered).astype(np.int64))
    val_scores = {k: v[covered] for k, v in val_scores.items()}
    pooled = score_table("validation (pooled over folds)", dev_val, val_scores, families, angles,
                         reference=LOOKUP, privileged=[NEW_SURFACE, ORACLE], n_boot=cfg.n_boot,
                         seed=cfg.seed)
    candidates = tuple(
        CandidateResult(c.label, describe(c.policy(grid, cfg.seed)),
                        pooled.method(f"candidate {c.label}").score.estimate,
                        tuple(fold_scores[c.label]))
        for c in CANDIDATES)
    best = max(candidates, key=lambda c: c.validation_score)
    chosen = next(c for c in CANDIDATES if c.label == best.label)
    seconds["cross-validation"] = time.perf_counter() - t

    if cfg.cv_only:
        result = BenchResult(split, grid, pooled, candidates, best.label, None, None, seconds,
                             split.dev_objects)
        from trainer.benchmark.report import write_report

        write_report(result, cfg)
        return result

    # ---------------------------------------------------------- test families, once
    t = time.perf_counter()
    train_names = split.dev_objects
    bundle = fit_bundle(objects, train_names, chosen, models, cfg,
                        view_voxel_m=view_voxel_m)
    for trained in (bundle.training_objects, bundle.paper.checkpoint.training_objects,
                    bundle.policy.pose.objects if bundle.policy.pose else ()):
        check_disjoint(trained, split)
    bundle.save(models / BUNDLE_NAME)
    test, episodes = evaluate_bundle(bundle, objects, split.test_objects, cfg, "test families")
    external = None
    if split.external_objects:  # e.g. a lab's own meshes: never trained on
        external = evaluate_bundle(bundle, objects, split.external_objects, cfg,
                                   "other objects (not in the split)", episodes=False)[0]
    seconds["test"] = time.perf_counter() - t

    result = BenchResult(split, grid, pooled, candidates, best.label, test, episodes,
                         seconds, train_names, external)
    from trainer.benchmark.report import write_report

    write_report(result, cfg)
    return result


BUNDLE_NAME = "bundle.pkl"


@dataclass
class ModelBundle:
    """Everything fitted on the development families that a test evaluates: the default
    policy, the pose baselines and the paper network (its checkpoint beside the bundle)."""

    policy: Policy
    lookup: LookupMethod
    best_fixed: BestFixedMethod
    paper_checkpoint: Path
    training_objects: tuple[str, ...]
    alpha: float
    radii_m: tuple[float, ...]
    paper_sha256: str
    split_version: int = SPLIT_VERSION

    @property
    def paper(self) -> PaperNetwork:
        if not self.paper_checkpoint.is_file():
            raise DataError(f"the bundle's paper network {self.paper_checkpoint} is missing")
        if file_sha256(self.paper_checkpoint) != self.paper_sha256:
            raise DataError(f"{self.paper_checkpoint} is not the paper network this bundle was "
                            "saved with (it was rewritten by a later run)")
        return PaperNetwork.load(self.paper_checkpoint)

    def save(self, path: Path) -> None:
        tmp = path.with_suffix(".tmp")
        with tmp.open("wb") as fh:
            pickle.dump(self, fh)
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> ModelBundle:
        if path.is_dir():
            path = path / BUNDLE_NAME
        if not path.is_file():
            raise DataError(f"no model bundle at {path} (written by the benchmark as "
                            f"report/models/{BUNDLE_NAME})")
        with path.open("rb") as fh:
            obj = pickle.load(fh)  # the benchmark's own output
        if not isinstance(obj, cls):
            raise DataError(f"{path} is not a benchmark model bundle")
        return obj


def fit_bundle(objects: Mapping[str, BenchObject], train_names: Sequence[str],
               candidate: Candidate, models: Path, cfg: BenchConfig, *,
               view_voxel_m: float | None = None) -> ModelBundle:
    grid = _grid(objects)
    train_states = _states(objects, train_names, cfg.alpha)
    policy = candidate.policy(grid, cfg.seed).fit(train_states, objects)
    paper_path = models / "paper-final.pt"
    PaperNetwork(paper_path).fit(_tables(objects, train_names), cfg.paper, cfg.alpha,
                                 db=cfg.db, view_voxel_m=view_voxel_m)
    return ModelBundle(policy, LookupMethod().fit(train_states),
                       BestFixedMethod().fit(train_states), paper_path, tuple(train_names),
                       cfg.alpha, train_states.radii_m, file_sha256(paper_path))


def evaluate_bundle(bundle: ModelBundle, objects: Mapping[str, BenchObject],
                    names: Sequence[str], cfg: BenchConfig, label: str, *,
                    episodes: bool = True) -> tuple[ScoreTable, object | None]:
    """Single-step table and (unless ``episodes`` is False) multi-view episodes of a
    fitted bundle on ``names``."""
    grid = _grid(objects)
    if bundle.policy.grid != grid:
        raise ConfigError(f"the model was fitted on a {bundle.policy.grid.n_yaw} x "
                          f"{bundle.policy.grid.n_pitch} grid, the objects' tables are "
                          f"{grid.n_yaw} x {grid.n_pitch}")
    angles = angle_matrix_deg(grid)
    states = _states(objects, names, bundle.alpha)
    if states.radii_m != bundle.radii_m:
        raise ConfigError(f"the model was fitted on Betti numbers at radii {bundle.radii_m} m, "
                          f"the objects' tables have {states.radii_m} m")
    paper = bundle.paper
    methods = {DEFAULT: bundle.policy.scores(states, objects), PAPER: paper.scores(states),
               LOOKUP: bundle.lookup.scores(states), BEST_FIXED: bundle.best_fixed.scores(states),
               OFFSET: OffsetBaseline(grid, angles).scores(states)}
    clouds = {n: objects[n].views for n in names}
    methods[NEW_SURFACE] = NewSurfaceBaseline(clouds, seed=cfg.seed).scores(states)
    families = {n: objects[n].family for n in names}
    table = score_table(label, states, methods, families, angles, reference=DEFAULT,
                        privileged=[NEW_SURFACE, ORACLE], n_boot=cfg.n_boot, seed=cfg.seed)
    if not episodes:
        return table, None
    with_gt = [n for n in names if objects[n].mesh is not None]
    if len(with_gt) < len(names):
        log.warning("no ground truth for %s: no multi-view episodes there",
                    sorted(set(names) - set(with_gt)))
    few = [n for n in with_gt if len(objects[n].views) < cfg.k_views + 1]
    if few:
        log.warning("fewer than %d views of %s: no multi-view episodes there",
                    cfg.k_views + 1, few)
        with_gt = [n for n in with_gt if n not in few]
    results = None
    if with_gt:
        from trainer.benchmark.choosers import run_test_episodes

        results = run_test_episodes(objects, with_gt, grid, cfg, policy=bundle.policy,
                                     paper=paper, lookup=bundle.lookup,
                                     best_fixed=bundle.best_fixed, radii_m=bundle.radii_m)
    return table, results


def evaluate_model(cfg: BenchConfig, bundle_path: Path) -> ModelEvaluation:
    """Evaluate the bundle at ``bundle_path`` on ``cfg.objects`` (default: every object
    of the inputs it was not trained on); write ``report.md`` to ``cfg.out_dir``."""
    bundle = ModelBundle.load(bundle_path)
    tables = load_tables(cfg.db)
    objects = load_objects(cfg.recordings, cfg.store_dir, tables, cfg.objects,
                           cache_dir=cfg.feature_cache_dir)
    names = tuple(sorted(objects)) if cfg.objects else tuple(
        n for n in sorted(objects) if n not in bundle.training_objects)
    if not names:
        raise ConfigError("no object to evaluate: every object of the inputs was trained on "
                          f"({', '.join(sorted(objects))}); name some with --objects")
    leaked = tuple(n for n in names if n in bundle.training_objects)
    if leaked:
        log.warning("evaluating objects the model was trained on: %s", list(leaked))
    table, episodes = evaluate_bundle(bundle, objects, names, cfg, "given objects")
    ev = ModelEvaluation(bundle_path, table, episodes, bundle.training_objects, leaked)
    from trainer.benchmark.report import write_model_report

    write_model_report(ev, cfg)
    return ev
