"""The benchmark protocol end to end on small synthetic objects: the split holds (no
test-family object in any written model), the report and results are written, and a
saved model evaluates on given objects without retraining."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

import trainer.benchmark.run as bench_run
from trainer.actions import ActionGrid
from trainer.benchmark.data import BenchObject, view_features
from trainer.benchmark.features import action_directions
from trainer.benchmark.methods import FeaturePolicy
from trainer.benchmark.paper import PaperSettings
from trainer.benchmark.run import (
    DEFAULT,
    LOOKUP,
    BenchConfig,
    BenchResult,
    ModelBundle,
    evaluate_bundle,
    run_on_objects,
)
from trainer.errors import ConfigError, DataError
from trainer.policy.checkpoint import Checkpoint
from trainer.tables import ObjectTable

GRID = ActionGrid(4, 2)
FAMILIES = {"p1": "perforated", "p2": "perforated", "b1": "bracket", "b2": "organic",
            "g1": "gear", "v1": "vessel", "k1": "knot", "f1": "frame"}


def _sphere_mesh() -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2, radius=0.03)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def _object(name: str, seed: int) -> BenchObject:
    rng = np.random.default_rng(seed)
    verts, faces = _sphere_mesh()
    pts = verts[faces].mean(axis=1)
    dirs = action_directions(GRID)
    views = {}
    for a in range(GRID.n_actions):
        seen = pts[(pts / np.linalg.norm(pts, axis=1, keepdims=True)) @ dirs[a] > 0.3]
        views[a] = (seen + rng.normal(0, 2e-4, seen.shape)).astype(np.float32)
    A = GRID.n_actions
    betti = rng.integers(0, 30, size=(A, A, 3, 2)).astype(np.int32)
    betti = np.maximum(betti, betti.transpose(1, 0, 2, 3))  # symmetric
    table = ObjectTable(name, (0.002, 0.003, 0.004), betti, np.ones(A, bool), GRID)
    cams = {a: dirs[a] for a in range(A)}
    feats = view_features(views, cams, table, GRID)
    return BenchObject(name, FAMILIES[name], table, views, cams, (verts, faces), feats)


@pytest.fixture(scope="module")
def objects() -> dict[str, BenchObject]:
    return {n: _object(n, i) for i, n in enumerate(sorted(FAMILIES))}


def _cfg(out: Path) -> BenchConfig:
    return BenchConfig(recordings=(out,), store_dir=out, db=out / "none", out_dir=out / "report",
                       paper=PaperSettings(cycles=2, train_batches=4, test_batches=1,
                                           batch_size=8),
                       n_boot=50, episodes_per_object=1, k_views=2, auc_views=2, progress=False)


SMALL_CANDIDATES = (bench_run.Candidate("small", "view_only", max_iter=20),
                    bench_run.Candidate("small_pose", "pose", max_iter=20))


@pytest.fixture(scope="module")
def run_dir(objects: dict[str, BenchObject], tmp_path_factory: pytest.TempPathFactory
            ) -> tuple[Path, BenchResult]:
    out = tmp_path_factory.mktemp("bench")
    with pytest.MonkeyPatch.context() as mp:  # two small candidates: the protocol, not quality
        mp.setattr(bench_run, "CANDIDATES", SMALL_CANDIDATES)
        return out, run_on_objects(objects, _cfg(out))


def test_protocol_keeps_test_families_out_of_training(run_dir: tuple[Path, BenchResult]
                                                       ) -> None:
    out, res = run_dir
    cfg = _cfg(out)
    test = {"k1", "f1"}
    assert res.test is not None
    assert set(res.split.test_objects) == test
    assert set(res.test.objects) == test
    assert not set(res.training_objects) & test
    # the written models
    bundle = ModelBundle.load(cfg.out_dir / "models")
    assert not set(bundle.training_objects) & test
    assert bundle.policy.pose is not None and not set(bundle.policy.pose.objects) & test
    for ck_path in (cfg.out_dir / "models").glob("paper-*.pt"):
        ck = Checkpoint.load(ck_path)
        assert not set(ck.training_objects) & test, ck_path
        assert ck.training_objects, ck_path
    # cross-validation: each fold's paper network never saw its validation families
    for fold in res.split.folds:
        ck = Checkpoint.load(cfg.out_dir / "models" / f"paper-fold{fold.index}.pt")
        assert not set(ck.training_objects) & set(fold.val_objects)
    # report and results
    text = (cfg.out_dir / "report.md").read_text()
    assert "Test families: single next view" in text and "multi-view episodes" in text
    doc = json.loads((cfg.out_dir / "results.json").read_text())
    assert not set(doc["training_objects"]) & test
    assert doc["chosen"] in {c.label for c in res.candidates}
    names = [m.method for m in res.test.methods]
    assert DEFAULT in names and LOOKUP in names
    assert res.test.method(DEFAULT).vs_reference is None
    assert res.test.method(LOOKUP).vs_reference is not None


def test_saved_bundle_evaluates_without_retraining(
        objects: dict[str, BenchObject], run_dir: tuple[Path, BenchResult],
        monkeypatch: pytest.MonkeyPatch) -> None:
    out, res = run_dir
    cfg = _cfg(out)
    bundle = ModelBundle.load(cfg.out_dir / "models" / "bundle.pkl")

    def no_training(*args: object, **kwargs: object) -> None:
        raise AssertionError("evaluating a saved model must not train")

    monkeypatch.setattr("trainer.benchmark.paper.train", no_training)
    monkeypatch.setattr(FeaturePolicy, "fit", no_training)
    table, episodes = evaluate_bundle(bundle, objects, ["k1"], cfg, "given")
    assert table.objects == ("k1",)
    assert episodes is not None
    # the same model on the same states gives the same single-step choices
    assert res.test is not None
    assert table.method(DEFAULT).chosen == tuple(
        c for c, key in zip(res.test.method(DEFAULT).chosen, _keys(res, objects), strict=True)
        if key[0] == "k1")


def _keys(res: BenchResult, objects: dict[str, BenchObject]) -> list[tuple[str, int]]:
    from trainer.benchmark.run import _states

    return _states(objects, res.split.test_objects, 0.15).keys()


def test_a_rewritten_paper_checkpoint_is_refused(run_dir: tuple[Path, BenchResult],
                                                 tmp_path: Path) -> None:
    out, _ = run_dir
    bundle = ModelBundle.load(out / "report" / "models")
    copy = tmp_path / "paper.pt"
    copy.write_bytes(bundle.paper_checkpoint.read_bytes() + b"x")
    bundle.paper_checkpoint = copy
    with pytest.raises(DataError, match="not the paper network"):
        _ = bundle.paper


def test_a_cross_validation_only_run_leaves_no_earlier_test_figures(
        objects: dict[str, BenchObject], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(bench_run, "CANDIDATES", SMALL_CANDIDATES)
    cfg = _cfg(tmp_path)
    cfg.out_dir.mkdir(parents=True)
    for name in ("coverage.png", "score_per_family.png", "choices.png"):  # an earlier run's
        (cfg.out_dir / name).write_bytes(b"old")
    res = run_on_objects(objects, dataclasses.replace(cfg, cv_only=True))
    assert res.test is None
    text = (cfg.out_dir / "report.md").read_text()
    assert "Cross-validation only" in text and "Test families: single next view" not in text
    assert not list(cfg.out_dir.glob("*.png"))


def test_an_ensemble_averages_its_members_standardised_scores(
        objects: dict[str, BenchObject]) -> None:
    from trainer.benchmark.methods import EnsemblePolicy
    from trainer.policy.dataset import build_states

    names = sorted(objects)
    states = build_states({n: objects[n].table for n in names}, 0.15, objects=names)
    a = FeaturePolicy(GRID, "view_only", max_iter=10)
    b = FeaturePolicy(GRID, "view_only", target="centred", max_iter=10, seed=1)
    ens = EnsemblePolicy((a, b)).fit(states, objects)
    got = ens.scores(states, objects)

    def z(s: np.ndarray) -> np.ndarray:
        return (s - s.mean(axis=1, keepdims=True)) / s.std(axis=1, keepdims=True)

    want = (z(a.scores(states, objects)) + z(b.scores(states, objects))) / 2
    np.testing.assert_allclose(got, want, atol=1e-9)
    # the same member twice ranks exactly as the member alone
    twice = EnsemblePolicy((a, a)).scores(states, objects)
    assert (np.argmax(twice, axis=1) == np.argmax(a.scores(states, objects), axis=1)).all()
    with pytest.raises(ConfigError, match=">= 2 members"):
        EnsemblePolicy((a,))
