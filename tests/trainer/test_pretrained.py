"""Portable tree models (trainer/pretrained): the numpy evaluator against sklearn, the
file's round trip, its refusals, ``nbv-train info`` and ``nbv-train export-model``.

The models are tiny sklearn fits made here (a few hundred rows); the real feature rows
come from captures of the sample recording (``recordings/samples``)."""

from __future__ import annotations

import json
import pickle
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from numpy.typing import NDArray
from sklearn.ensemble import HistGradientBoostingRegressor
from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]

from recordings.reader import open_session
from recordings.rig import RigGeometry
from trainer.actions import ActionGrid
from trainer.benchmark.features import DIRECTIONAL_NAMES, CloudFeatures
from trainer.benchmark.methods import (
    EnsemblePolicy,
    FeaturePolicy,
    FeatureSet,
    PoseTable,
    StateObservation,
    feature_names,
    pair_rows,
)
from trainer.cli import main
from trainer.errors import ConfigError, DataError
from trainer.policy.predict import BettiLike, prepare_view
from trainer.pretrained.export import portable_from_policy
from trainer.pretrained.format import FORMAT_NAME, read_model, write_model
from trainer.pretrained.metadata import Provenance, TrainingData
from trainer.pretrained.observe import Observed, PosedView, observe_union
from trainer.pretrained.trees import TreeEnsemble, from_sklearn

SAMPLE = Path(__file__).resolve().parents[2] / "recordings" / "samples" / "mug"
RADII = (0.002, 0.003, 0.004)
VOXEL_M = 0.0005
TOL = 1e-9


@pytest.fixture(autouse=True)
def one_thread() -> object:
    """sklearn's OpenMP threads only contend on a loaded 2-core machine (10x slower)."""
    with threadpool_limits(1):
        yield


def sample_captures(n: int) -> tuple[RigGeometry, list[tuple[NDArray[np.float32], int, int]]]:
    """The first ``n`` complete captures of the sample recording (camera frame)."""
    session = next(p for p in SAMPLE.iterdir() if p.is_dir())
    reader = open_session(session)
    caps = [(c.points_m, c.yaw_ticks, c.pitch_ticks) for c in reader.captures() if c.ok][:n]
    return reader.meta.rig, caps


def betti_fn(points_m: NDArray[np.float64], radii_m: tuple[float, ...]) -> BettiLike:
    from trainer.topology import compute_betti

    result: BettiLike = compute_betti(points_m, radii_m)
    return result


@pytest.fixture(scope="module")
def sample_grid() -> ActionGrid:
    return ActionGrid(8, 4, rig=sample_captures(1)[0])


@pytest.fixture(scope="module")
def real_observations(sample_grid: ActionGrid) -> list[Observed]:
    """Single-view states of four sample captures and the union of the first three."""
    _, caps = sample_captures(4)
    views = [PosedView(prepare_view(p, y, t, rig=sample_grid.rig, voxel_m=VOXEL_M)
                       .astype(np.float32), y, t) for p, y, t in caps]
    out = [observe_union(sample_grid, [v], RADII, betti_fn) for v in views]
    out.append(observe_union(sample_grid, views[:3], RADII, betti_fn))
    return out


def synthetic_observations(grid: ActionGrid, n: int, seed: int) -> list[StateObservation]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        e0, e1, e2 = (float(v) for v in np.sort(rng.uniform(0.005, 0.05, 3))[::-1])
        cf = CloudFeatures(int(rng.integers(100, 20000)), (e0, e1, e2),
                           float(rng.uniform(0, 1e-4)), tuple(rng.integers(1, 50, 3).tolist()),
                           tuple(rng.integers(0, 9, 3).tolist()))
        directional = rng.uniform(0, 3, size=(grid.n_actions, len(DIRECTIONAL_NAMES)))
        out.append(StateObservation(int(rng.integers(grid.n_actions)), cf, directional))
    return out


def rows_for(grid: ActionGrid, obs: list[StateObservation], feature_set: FeatureSet,
             seed: int) -> NDArray[np.float64]:
    A = grid.n_actions
    rng = np.random.default_rng(seed)
    return pair_rows(feature_set, obs, rng.normal(size=(len(obs), A)), rng.normal(size=A), grid)


def fitted_member(grid: ActionGrid, feature_set: FeatureSet, seed: int, *,
                  residual: bool = False, target: str = "z", weighting: str = "none",
                  extra_rows: NDArray[np.float64] | None = None) -> FeaturePolicy:
    """A FeaturePolicy whose sklearn model is fitted on synthetic (state, action) rows
    (plus ``extra_rows``), with NaNs so that the trees learn where missing values go."""
    rng = np.random.default_rng(seed)
    x = rows_for(grid, synthetic_observations(grid, 12, seed), feature_set, seed)
    if extra_rows is not None:
        x = np.concatenate([x, extra_rows])
    x = x.copy()
    x[rng.random(x.shape) < 0.05] = np.nan
    y = np.nan_to_num(x[:, :4]).sum(axis=1) + np.isnan(x[:, 5]) * 2 + rng.normal(size=len(x))
    model = HistGradientBoostingRegressor(max_iter=40, max_leaf_nodes=15, random_state=seed)
    model.fit(x, y)
    A = grid.n_actions
    pose = PoseTable(rng.normal(size=(3, A, A)), rng.integers(0, 3, (3, A, A)).astype(float),
                     ("a", "b", "c"))
    return FeaturePolicy(grid, feature_set, residual=residual, weighting=weighting,  # type: ignore[arg-type]
                         target=target, max_iter=40, max_leaf_nodes=15, seed=seed,  # type: ignore[arg-type]
                         model=model, pose=pose)


def training(grid: ActionGrid) -> TrainingData:
    return TrainingData(0.15, "test", ("a", "b", "c"), {"a": "cup", "b": "cup", "c": "torus"},
                        1, grid.n_yaw, grid.n_pitch)


PROV = Provenance("2026-12-24T00:00:00+00:00", None, None, "bundle.pkl", "0" * 64, "x", "y")


def export(policy: FeaturePolicy | EnsemblePolicy, path: Path) -> Path:
    model, diff = portable_from_policy(policy, training=training(policy.grid), validation=None,
                                       provenance=PROV, radii_m=RADII, view_voxel_m=VOXEL_M)
    assert diff < TOL
    return write_model(path, model)


def ensemble(grid: ActionGrid, extra_rows: NDArray[np.float64] | None = None) -> EnsemblePolicy:
    return EnsemblePolicy((
        fitted_member(grid, "view_only", 1, weighting="spread", extra_rows=extra_rows),
        fitted_member(grid, "view_only", 2, target="centred", extra_rows=extra_rows)))


# ------------------------------------------------------------------ the evaluator
def test_trees_agree_with_sklearn_on_random_rows_with_missing_values() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(600, 8))
    x[rng.random(x.shape) < 0.15] = np.nan
    # NaNs of feature 2 mean a high target: some splits must send them left
    y = np.nan_to_num(x[:, 0]) - np.nan_to_num(x[:, 1]) ** 2 + 4 * np.isnan(x[:, 2])
    model = HistGradientBoostingRegressor(max_iter=120, max_leaf_nodes=31, random_state=0)
    model.fit(x, y)
    trees = from_sklearn(model)
    assert trees.n_trees == 120 and trees.missing_left.any() and (~trees.missing_left).any()
    test = rng.normal(size=(2000, 8)) * 2
    test[rng.random(test.shape) < 0.3] = np.nan
    test[:50, :] = np.nan  # rows of nothing but missing values
    thr = trees.threshold[~trees.is_leaf]  # values exactly at a threshold go left
    test[50:150, trees.feature[~trees.is_leaf][:100]] = thr[:100]
    diff = np.abs(trees.predict(test) - model.predict(test))
    assert diff.max() < TOL, diff.max()
    assert trees.predict(np.zeros((0, 8))).shape == (0,)
    with pytest.raises(ConfigError, match=r"\(n, 8\)"):
        trees.predict(np.zeros((3, 7)))


def test_trees_agree_with_sklearn_on_real_feature_rows(
    sample_grid: ActionGrid, real_observations: list[Observed],
) -> None:
    obs = [o.observation for o in real_observations]
    real = rows_for(sample_grid, obs, "view", 3)
    member = fitted_member(sample_grid, "view", 4, extra_rows=real)
    trees = from_sklearn(member.model)
    holes = real.copy()
    holes[np.random.default_rng(5).random(holes.shape) < 0.2] = np.nan
    for x in (real, holes):
        diff = np.abs(trees.predict(x) - np.asarray(member.model.predict(x)))  # type: ignore[attr-defined]
        assert diff.max() < TOL, diff.max()


def test_a_malformed_forest_is_refused() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(200, 3))
    trees = from_sklearn(HistGradientBoostingRegressor(max_iter=3, random_state=0)
                         .fit(x, x[:, 0]))
    cyc = trees.left.copy()
    cyc[0] = 0  # the root its own child
    bad = replace(trees, left=cyc)
    with pytest.raises(DataError, match="not after its parent"):
        bad.validate("m.npz")
    far = trees.feature.copy()
    far[~trees.is_leaf] = 7
    with pytest.raises(DataError, match=r"outside 0\.\.2"):
        replace(trees, feature=far).validate("m.npz")


def test_only_squared_error_regressors_are_exported() -> None:
    rng = np.random.default_rng(2)
    x = rng.normal(size=(100, 2))
    model = HistGradientBoostingRegressor(loss="poisson", max_iter=2).fit(x, np.exp(x[:, 0]))
    with pytest.raises(ConfigError, match="identity"):
        from_sklearn(model)
    with pytest.raises(ConfigError, match="not a fitted"):
        from_sklearn(HistGradientBoostingRegressor())


# ------------------------------------------------------------------ the file
@pytest.mark.parametrize("kind", ["ensemble", "view", "residual"])
def test_round_trip_scores_every_action_as_the_policy_in_memory(
    kind: str, sample_grid: ActionGrid, real_observations: list[Observed], tmp_path: Path,
) -> None:
    grid = sample_grid
    obs = [o.observation for o in real_observations] + synthetic_observations(grid, 6, 9)
    policy: FeaturePolicy | EnsemblePolicy
    if kind == "ensemble":
        policy = ensemble(grid, rows_for(grid, obs, "view_only", 1))
    else:
        policy = fitted_member(grid, "view", 6, residual=kind == "residual",
                               extra_rows=rows_for(grid, obs, "view", 1))
    path = export(policy, tmp_path / "m.npz")
    loaded = read_model(path)
    assert loaded.grid == grid and loaded.radii_m == RADII and loaded.view_voxel_m == VOXEL_M
    got = loaded.policy().score_observations(obs)
    want = policy.score_observations(obs)
    assert got.shape == (len(obs), grid.n_actions)
    assert np.abs(got - want).max() < TOL
    assert (got.argmax(axis=1) == want.argmax(axis=1)).all()
    if kind == "ensemble":  # the standardised member scores: mean 0, sd 1 per state
        assert np.abs(got.mean(axis=1)).max() < 1e-9
        assert loaded.members[0].pose_sums is None  # view_only: no prior stored
    else:
        assert loaded.members[0].pose_sums is not None
    m = loaded.metadata
    assert m.ensemble == (kind == "ensemble") and m.training.training_objects == ("a", "b", "c")
    assert m.features.feature_names == feature_names(policy.members[0].feature_set
                                                     if isinstance(policy, EnsemblePolicy)
                                                     else policy.feature_set, 3)


def test_the_file_is_plain_arrays_and_small(sample_grid: ActionGrid, tmp_path: Path) -> None:
    path = export(ensemble(sample_grid), tmp_path / "m.npz")
    with np.load(path, allow_pickle=False) as npz:
        assert str(npz["format"]) == FORMAT_NAME
        assert all(npz[k].dtype != object for k in npz.files)
        meta = json.loads(str(npz["metadata"]))
    assert meta["candidate"] and meta["features"]["features_version"] >= 1
    assert path.stat().st_size < 1_000_000


def _bad_files(tmp: Path, good: Path) -> list[tuple[Path, str]]:
    out = []
    p = tmp / "text.npz"
    p.write_text("hello")
    out.append((p, "not a readable topo-nbv model file"))
    p = tmp / "truncated.npz"
    data = good.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    out.append((p, "not a readable topo-nbv model file"))
    p = tmp / "foreign.npz"
    np.savez(p, weights=np.zeros(3))
    out.append((p, "not a topo-nbv model file (no 'format' entry"))
    p = tmp / "other.npz"
    np.savez(p, format=np.array("someone-else"), weights=np.zeros(3))
    out.append((p, "format 'someone-else'"))
    p = tmp / "pickled.npz"
    np.savez(p, format=np.array(FORMAT_NAME), format_version=np.array(1),
             metadata=np.array([{"x": 1}], dtype=object))
    out.append((p, "not a readable topo-nbv model file"))
    p = tmp / "newer.npz"
    with np.load(good) as npz:
        arrays = {k: npz[k] for k in npz.files}
    np.savez(p, **{**arrays, "format_version": np.array(99)})
    out.append((p, "version 99 is newer"))
    p = tmp / "badjson.npz"
    np.savez(p, **{**arrays, "metadata": np.array("{nope")})
    out.append((p, "metadata is not JSON"))
    p = tmp / "nokey.npz"
    meta = json.loads(str(arrays["metadata"]))
    del meta["training"]
    np.savez(p, **{**arrays, "metadata": np.array(json.dumps(meta))})
    out.append((p, "metadata: no 'training'"))
    p = tmp / "bogus-member.npz"
    meta = json.loads(str(arrays["metadata"]))
    meta["members"][1]["feature_set"] = "bogus"
    np.savez(p, **{**arrays, "metadata": np.array(json.dumps(meta))})
    out.append((p, "members[1].feature_set: 'bogus' is not one of"))
    p = tmp / "cut-tree.npz"
    np.savez(p, **{k: v for k, v in arrays.items() if k != "m1.left"})
    out.append((p, "lacks ['m1.left']"))
    p = tmp / "bad-child.npz"
    np.savez(p, **{**arrays, "m0.left": np.full_like(arrays["m0.left"], 10**6)})
    out.append((p, "child index is outside"))
    p = tmp / "flipped.npz"  # a damaged byte in a compressed member: CRC or zlib error
    raw = bytearray(data)
    with zipfile.ZipFile(good) as zf:
        info = zf.getinfo("m0.threshold.npy")
    at = info.header_offset + 30 + len(info.filename) + info.compress_size // 2
    raw[at] ^= 0xFF
    p.write_bytes(bytes(raw))
    out.append((p, "not a readable topo-nbv model file"))
    return out


def test_wrong_foreign_or_damaged_files_are_refused_by_name(
    sample_grid: ActionGrid, tmp_path: Path,
) -> None:
    good = export(ensemble(sample_grid), tmp_path / "good.npz")
    for path, msg in _bad_files(tmp_path, good):
        with pytest.raises(DataError) as err:
            read_model(path)
        assert str(path) in str(err.value) and msg in str(err.value), (path.name, err.value)
    with pytest.raises(DataError, match="no model file at"):
        read_model(tmp_path / "absent.npz")
    # a pickle is not read at all (allow_pickle=False): the bundle's own format
    p = tmp_path / "bundle.npz"
    p.write_bytes(pickle.dumps({"x": 1}))
    with pytest.raises(DataError, match="not a readable"):
        read_model(p)


def test_a_model_of_other_feature_code_is_read_but_not_used(
    sample_grid: ActionGrid, tmp_path: Path,
) -> None:
    good = export(ensemble(sample_grid), tmp_path / "good.npz")
    with np.load(good) as npz:
        arrays = {k: npz[k] for k in npz.files}
    meta = json.loads(str(arrays["metadata"]))
    meta["features"]["features_version"] = 1
    meta["features"]["normal_radius_m"] = 0.01
    old = tmp_path / "old.npz"
    np.savez(old, **{**arrays, "metadata": np.array(json.dumps(meta))})
    model = read_model(old)
    assert len(model.problems()) == 2
    with pytest.raises(DataError, match=r"old\.npz cannot be used with this code: it was made "
                                         r"with features version 1"):
        model.policy()
    res = CliRunner().invoke(main, ["info", str(old)])
    assert res.exit_code == 0 and "NOT USABLE with this code" in res.output


# ------------------------------------------------------------------ the CLI
def test_info_shows_the_metadata_of_both_kinds(sample_grid: ActionGrid, tmp_path: Path) -> None:
    path = export(ensemble(sample_grid), tmp_path / "m.npz")
    runner = CliRunner()
    res = runner.invoke(main, ["info", str(path)])
    assert res.exit_code == 0, res.output
    assert "portable tree model" in res.output and "8 x 4" in res.output
    assert "training objects: a, b, c" in res.output and "bench size test" in res.output
    assert "validation: none recorded" in res.output
    res = runner.invoke(main, ["info", str(path), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["kind"] == "trees" and doc["usable"] is True
    assert doc["training"]["families"] == {"a": "cup", "b": "cup", "c": "torus"}
    assert [m["weighting"] for m in doc["members"]] == ["spread", "none"]


    from trainer.policy.config import TrainConfig
    from trainer.policy.train import train
    from trainer.testing.tables import synthetic_tables

    grid = ActionGrid(4, 2)
    cfg = TrainConfig(db=tmp_path / "t.npz", out=tmp_path / "m.pt", n_yaw=4, n_pitch=2,
                      cycles=1, train_batches=2, test_batches=1, show_progress=False)
    train(cfg, synthetic_tables(grid, 2, seed=1))
    res = runner.invoke(main, ["info", str(cfg.out)])
    assert res.exit_code == 0, res.output
    assert "paper-network checkpoint" in res.output and "1 of 1 cycles" in res.output
    doc = json.loads(runner.invoke(main, ["info", str(cfg.out), "--json"]).stdout)
    assert doc["kind"] == "paper-network" and doc["config"]["n_yaw"] == 4
    for bad, msg in ((tmp_path / "nothing.pt", "no model file at"),
                     (tmp_path / "m.npz.txt", "not a topo-nbv policy checkpoint")):
        if msg.startswith("not"):
            bad.write_text("junk")
        res = runner.invoke(main, ["info", str(bad)])
        assert res.exit_code == 2 and msg in res.output and "Traceback" not in res.output


def _bundle(tmp: Path, grid: ActionGrid) -> Path:
    """A benchmark bundle (what nbv_bench.py pickles) of a tiny ensemble, results.json
    beside it as the benchmark lays them out, and the size stamp."""
    from trainer.benchmark.methods import BestFixedMethod, LookupMethod
    from trainer.benchmark.run import CANDIDATES, ModelBundle

    models = tmp / "run" / "report" / "models"
    models.mkdir(parents=True)
    # the benchmark's ensemble configuration (its label is found by it), with the few
    # trees fitted here in place of the 300 and 600 it would fit
    cand = next(c for c in CANDIDATES if c.label == "view_only_ensemble")
    configured = cand.policy(grid, 0)
    assert isinstance(configured, EnsemblePolicy)
    policy = EnsemblePolicy(tuple(replace(c, model=f.model, pose=f.pose) for c, f in
                                  zip(configured.members, ensemble(grid).members, strict=True)))
    bundle = ModelBundle(policy, LookupMethod(), BestFixedMethod(), models / "paper-final.pt",
                         ("a", "b", "c"), 0.15, RADII, "0" * 64)
    bundle.save(models / "bundle.pkl")
    results = {
        "chosen": "view_only_ensemble", "families": {"a": "cup", "b": "cup", "c": "torus",
                                                     "t": "knot"},
        "test_objects": ["t"], "training_objects": ["a", "b", "c"],
        "candidates": [{"label": "view_only", "description": "d1", "validation_score": 0.5,
                        "per_fold": [0.4, 0.6, None, 0.5]},
                       {"label": "view_only_ensemble", "description": "d2",
                        "validation_score": 0.68, "per_fold": [0.6, 0.7, 0.7, 0.72]}],
        "test": {"methods": [{"method": "policy (default)", "n_states": 42,
                              "score": {"estimate": 0.73, "low": 0.66, "high": 0.78}}]},
    }
    (tmp / "run" / "report" / "results.json").write_text(json.dumps(results))
    (tmp / "run" / "nbv-bench-size").write_text("medium\n")
    return models / "bundle.pkl"


def test_export_model_from_a_bench_bundle(sample_grid: ActionGrid, tmp_path: Path) -> None:
    bundle = _bundle(tmp_path, sample_grid)
    out = tmp_path / "model.npz"
    runner = CliRunner()
    res = runner.invoke(main, ["export-model", str(bundle), "-o", str(out)])
    # the bundle's paper network (where the views' voxel size is) is not there
    assert res.exit_code == 2 and "--view-voxel" in res.output, res.output
    res = runner.invoke(main, ["export-model", str(bundle), "-o", str(out),
                               "--view-voxel", "0.0005"])
    assert res.exit_code == 0, res.output
    assert f"wrote {out}" in res.output and "view_only_ensemble" in res.output
    m = read_model(out).metadata
    assert m.candidate == "view_only_ensemble" and m.training.bench_size == "medium"
    assert m.training.families == {"a": "cup", "b": "cup", "c": "torus"}
    assert m.validation is not None and m.validation.chosen == "view_only_ensemble"
    assert m.validation.candidates[0].per_fold == (0.4, 0.6, None, 0.5)
    assert m.validation.test_score is not None and m.validation.test_score.estimate == 0.73
    assert m.provenance.source_bundle_sha256 != "0" * 64
    assert m.provenance.git_commit is None or len(m.provenance.git_commit) == 40
    scores = read_model(out).policy().score_observations(synthetic_observations(sample_grid, 3, 1))
    assert np.isfinite(scores).all()
    res = runner.invoke(main, ["info", str(out)])
    assert "view_only_ensemble     0.680" in res.output and "<- chosen" in res.output
    assert "test families (42 states of 1 objects): normalised score 0.730" in res.output
    res = runner.invoke(main, ["export-model", str(bundle), "-o", str(out),
                               "--view-voxel", "0.0005"])
    assert res.exit_code == 2 and "--overwrite" in res.output
    res = runner.invoke(main, ["export-model", str(tmp_path / "none.pkl"), "-o",
                               str(tmp_path / "x.npz"), "--view-voxel", "0.0005"])
    assert res.exit_code == 2 and "no model bundle at" in res.output


def test_trees_of_the_right_width_only(sample_grid: ActionGrid) -> None:
    member = fitted_member(sample_grid, "view_only", 1)
    wide = HistGradientBoostingRegressor(max_iter=2).fit(np.zeros((20, 5)), np.arange(20.0))
    bad = replace(member, model=wide)
    with pytest.raises(ConfigError, match="take 5 features"):
        portable_from_policy(bad, training=training(sample_grid), validation=None,
                             provenance=PROV, radii_m=RADII, view_voxel_m=None)


def test_tree_ensemble_is_a_plain_dataclass() -> None:
    t = TreeEnsemble(0.5, 1, np.array([0, 1]), np.zeros(1, np.int32), np.zeros(1),
                     np.zeros(1, np.int32), np.zeros(1, np.int32), np.zeros(1, bool),
                     np.ones(1, bool), np.array([2.0]))
    t.validate()
    assert t.max_depth == 0 and np.allclose(t.predict(np.zeros((4, 1))), 2.5)


def test_info_without_a_model_describes_the_shipped_one(
        sample_grid: ActionGrid, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = export(ensemble(sample_grid), tmp_path / "shipped.npz")
    monkeypatch.setenv("NBV_DEFAULT_MODEL", str(path))
    res = CliRunner().invoke(main, ["info"])
    assert res.exit_code == 0, res.output
    assert str(path) in res.output and "training objects: a, b, c" in res.output
    monkeypatch.setenv("NBV_DEFAULT_MODEL", str(tmp_path / "absent.npz"))
    res = CliRunner().invoke(main, ["info"])
    assert res.exit_code == 2 and "absent.npz, which does not exist" in res.output
