"""A portable model file from a benchmark run's model bundle (``nbv-train export-model``).

The bundle (``OUT/report/models/bundle.pkl``, :class:`~trainer.benchmark.run.ModelBundle`)
holds the default policy fitted on every development-family object. The export reads
its sklearn trees (:func:`.trees.from_sklearn`) and checks, on rows of random and of
missing values, that the file's trees predict what sklearn predicts; the metadata comes
from the bundle, the bench run's ``results.json`` (validation figures, families), its
``nbv-bench-size`` stamp and the paper network's checkpoint beside the bundle (the view
store's voxel size, which the bundle does not keep).
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import logging
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trainer.errors import ConfigError, DataError
from trainer.pretrained.format import PortableMember, PortableModel, read_model, write_model
from trainer.pretrained.metadata import (
    CandidateFigures,
    FeatureSettings,
    Figure,
    MemberConfig,
    ModelMetadata,
    Provenance,
    TrainingData,
    ValidationFigures,
)
from trainer.pretrained.trees import from_sklearn

log = logging.getLogger(__name__)

#: Largest difference tolerated between the exported trees and sklearn at export.
AGREEMENT_TOL = 1e-9
SIZE_STAMP = "nbv-bench-size"  # written by bench/nbv_bench.py into its output directory


@dataclass(frozen=True)
class ExportResult:
    path: Path
    size_bytes: int
    metadata: ModelMetadata
    max_abs_diff: float  # exported trees vs sklearn on the check rows


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def git_commit(where: Path) -> tuple[str | None, bool | None]:
    """(commit, dirty) of the git work tree holding ``where``; (None, None) without git."""
    try:
        sha = subprocess.run(["git", "-C", str(where), "rev-parse", "HEAD"],
                             capture_output=True, text=True, timeout=10, check=True)
        st = subprocess.run(["git", "-C", str(where), "status", "--porcelain",
                             "--untracked-files=no"],
                            capture_output=True, text=True, timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None, None
    return sha.stdout.strip() or None, bool(st.stdout.strip())


def _results_figures(path: Path, chosen_label: str) -> tuple[ValidationFigures, dict[str, str]]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"cannot read the bench results {path}: {exc}") from exc
    if not isinstance(doc, dict) or "candidates" not in doc or "chosen" not in doc:
        raise DataError(f"{path} is not a benchmark results.json (no candidates / chosen)")
    try:
        cands = tuple(CandidateFigures(str(c["label"]), str(c["description"]),
                                       None if c["validation_score"] is None
                                       else float(c["validation_score"]),
                                       tuple(None if v is None else float(v)
                                             for v in c["per_fold"]))
                      for c in doc["candidates"])
        test_score = test_states = None
        test = doc.get("test")
        if isinstance(test, dict):
            from trainer.benchmark.run import DEFAULT

            for m in test.get("methods", []):
                if m.get("method") == DEFAULT:
                    s = m["score"]
                    test_score = Figure(s.get("estimate"), s.get("low"), s.get("high"))
                    test_states = int(m["n_states"])
        families = {str(k): str(v) for k, v in dict(doc.get("families", {})).items()}
        figures = ValidationFigures(str(path), str(doc["chosen"]), cands, test_score,
                                    test_states, tuple(str(o) for o in
                                                       doc.get("test_objects", [])))
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise DataError(f"{path}: malformed benchmark results ({exc!r})") from exc
    if figures.chosen != chosen_label:
        raise DataError(f"{path} chose {figures.chosen!r}, the bundle's policy is "
                        f"{chosen_label!r}: these are not the same run's")
    return figures, families


def _candidate_label(policy: Any) -> str:
    """The CANDIDATES label whose configuration the bundle's policy has."""
    from trainer.benchmark.methods import describe
    from trainer.benchmark.run import CANDIDATES

    want = describe(policy)
    for c in CANDIDATES:
        if describe(c.policy(policy.grid, 0)) == want:
            return c.label
    return "custom"


def _member_label(member: Any) -> str:
    from trainer.benchmark.methods import describe
    from trainer.benchmark.run import CANDIDATES

    want = describe(member)
    for c in CANDIDATES:
        for m in (*c.members, c):
            if not m.members and describe(m.single(member.grid, 0)) == want:
                return m.label
    return "custom"


def _check_agreement(members: list[Any], trees: list[Any], seed: int = 0) -> float:
    """Max |trees - sklearn| on random rows spread like the thresholds, with NaNs."""
    rng = np.random.default_rng(seed)
    worst = 0.0
    for m, t in zip(members, trees, strict=True):
        thr = t.threshold[~t.is_leaf]
        feat = t.feature[~t.is_leaf]
        n = 512
        x = rng.normal(size=(n, t.n_features))
        for j in range(t.n_features):  # values around the feature's own thresholds
            tj = thr[(feat == j) & np.isfinite(thr)]  # a split of NaNs alone is at +inf
            if tj.size:
                x[:, j] = rng.choice(tj, n) + rng.normal(scale=1e-3 + tj.std(), size=n)
        x[rng.random(x.shape) < 0.1] = np.nan
        ref = np.asarray(m.model.predict(x), dtype=np.float64)
        worst = max(worst, float(np.max(np.abs(t.predict(x) - ref))))
    return worst


def portable_from_policy(policy: Any, *, training: TrainingData,
                         validation: ValidationFigures | None, provenance: Provenance,
                         radii_m: tuple[float, ...], view_voxel_m: float | None,
                         candidate: str | None = None) -> tuple[PortableModel, float]:
    """The portable model of a fitted FeaturePolicy / EnsemblePolicy, and the largest
    difference of its trees to sklearn's on the check rows."""
    from trainer.benchmark.methods import EnsemblePolicy, FeaturePolicy, describe, feature_names

    if isinstance(policy, EnsemblePolicy):
        members = list(policy.members)
    elif isinstance(policy, FeaturePolicy):
        members = [policy]
    else:
        raise ConfigError(f"cannot export a {type(policy).__name__}: only the benchmark's "
                          "FeaturePolicy and EnsemblePolicy")
    names = feature_names(members[0].feature_set, len(radii_m))
    trees, pm, cfgs = [], [], []
    for m in members:
        if m.model is None or m.pose is None:
            raise ConfigError("the policy is not fitted")
        if feature_names(m.feature_set, len(radii_m)) != names:
            raise ConfigError("the ensemble's members use different feature sets")
        t = from_sklearn(m.model)
        if t.n_features != len(names):
            raise ConfigError(f"the trees take {t.n_features} features, the feature set "
                              f"{m.feature_set!r} at {len(radii_m)} radii has {len(names)}")
        has_prior = m.feature_set != "view_only" or m.residual
        sums = counts = None
        if has_prior:
            sums = np.asarray(m.pose.sums.sum(axis=0), dtype=np.float64)
            counts = np.asarray(m.pose.counts.sum(axis=0), dtype=np.float64)
        trees.append(t)
        pm.append(PortableMember(t, sums, counts))
        cfgs.append(MemberConfig(
            _member_label(m), m.feature_set, m.residual, m.weighting, m.target, m.max_iter,
            m.learning_rate, m.max_leaf_nodes, m.l2, m.seed, describe(m), t.n_trees,
            t.n_nodes, has_prior))
    diff = _check_agreement(members, trees)
    if diff > AGREEMENT_TOL:
        raise DataError(f"the exported trees differ from sklearn's by {diff:g} "
                        f"(> {AGREEMENT_TOL:g}): not exported")
    grid = members[0].grid
    meta = ModelMetadata(
        candidate=candidate or _candidate_label(policy), description=describe(policy),
        ensemble=isinstance(policy, EnsemblePolicy), rig=json.loads(grid.rig.to_json()),
        members=tuple(cfgs),
        features=FeatureSettings.current(tuple(names), tuple(radii_m), view_voxel_m),
        training=training, validation=validation, provenance=provenance)
    return PortableModel(meta, tuple(pm)), diff


def _view_voxel_of(bundle: Any) -> float | None:
    """The views' voxel size, from the paper network fitted on the same tables."""
    from trainer.policy.checkpoint import Checkpoint

    path = Path(bundle.paper_checkpoint)
    if not path.is_file():
        raise DataError(f"the bundle's paper network {path} is missing, and with it the "
                        "view store's voxel size the features need: give it (--view-voxel)")
    return Checkpoint.load(path).view_voxel_m


def export_bundle(bundle_path: Path, out: Path, *, results: Path | None = None,
                  bench_size: str | None = None, view_voxel_m: float | None = None,
                  use_paper_voxel: bool = True) -> ExportResult:
    """Write the portable model of the bench bundle at ``bundle_path`` to ``out``.

    ``results``: the run's results.json (default: ``report/results.json`` beside
    ``report/models/``, when it exists). ``bench_size``: default from the run's
    ``nbv-bench-size`` stamp. ``view_voxel_m``: default the paper network's (same views).
    """
    from trainer.benchmark.run import BUNDLE_NAME, ModelBundle

    bundle_path = Path(bundle_path)
    if bundle_path.is_dir():
        bundle_path = bundle_path / BUNDLE_NAME
    bundle = ModelBundle.load(bundle_path)
    report_dir = bundle_path.resolve().parent.parent
    if results is None and (report_dir / "results.json").is_file():
        results = report_dir / "results.json"
    if bench_size is None:
        stamp = report_dir.parent / SIZE_STAMP
        if stamp.is_file():
            bench_size = stamp.read_text(encoding="utf-8").strip() or None
    if view_voxel_m is None and use_paper_voxel:
        view_voxel_m = _view_voxel_of(bundle)
    label = _candidate_label(bundle.policy)
    validation: ValidationFigures | None = None
    families: dict[str, str] = {}
    if results is not None:
        validation, families = _results_figures(Path(results), label)
    else:
        log.warning("no results.json: the model file has no validation figures")
    grid = bundle.policy.grid
    training = TrainingData(
        alpha=float(bundle.alpha), bench_size=bench_size,
        training_objects=tuple(bundle.training_objects),
        families={o: families.get(o, "unknown") for o in bundle.training_objects},
        split_version=int(bundle.split_version), n_yaw=grid.n_yaw, n_pitch=grid.n_pitch)
    import sklearn

    from trainer import __version__

    commit, dirty = git_commit(Path(__file__).parent)
    prov = Provenance(
        created_utc=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        git_commit=commit, git_dirty=dirty, source_bundle=str(bundle_path),
        source_bundle_sha256=_sha256(bundle_path), sklearn_version=sklearn.__version__,
        topo_nbv_version=__version__)
    model, diff = portable_from_policy(
        bundle.policy, training=training, validation=validation, provenance=prov,
        radii_m=tuple(bundle.radii_m), view_voxel_m=view_voxel_m, candidate=label)
    path = write_model(Path(out), model)
    read_model(path)  # what was written reads back
    return ExportResult(path, path.stat().st_size, model.metadata, diff)
