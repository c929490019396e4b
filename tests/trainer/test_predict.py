"""Prediction: a checkpoint round-trips into NbvPredictor, CLI and recordings input."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from numpy.typing import NDArray

from trainer.actions import ActionGrid
from trainer.cli import main
from trainer.errors import ConfigError, DataError
from trainer.policy import predict as predict_mod
from trainer.policy.checkpoint import Checkpoint
from trainer.policy.config import TrainConfig
from trainer.policy.dataset import build_states, encode_states
from trainer.policy.predict import NbvPredictor
from trainer.policy.train import greedy_values, train
from trainer.tables import ObjectTable
from trainer.testing.tables import synthetic_tables

GRID = ActionGrid()


@dataclass(frozen=True)
class FakeBetti:
    beta0: tuple[int, ...]
    beta1: tuple[int, ...]


def fixed_betti(b0: Sequence[int], b1: Sequence[int]) -> predict_mod.BettiFn:
    def fn(points_m: NDArray[np.float64], radii_m: tuple[float, ...]) -> FakeBetti:
        assert points_m.ndim == 2 and len(radii_m) == len(b0)
        return FakeBetti(tuple(b0), tuple(b1))

    return fn


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, ObjectTable]]:
    tmp = tmp_path_factory.mktemp("predict")
    tables = synthetic_tables(GRID, 2, seed=5)
    cfg = TrainConfig(db=tmp / "t.npz", out=tmp / "m.pt", cycles=2, train_batches=16,
                      test_batches=2, show_progress=False)
    train(cfg, tables)
    return cfg.out, tables


def test_checkpoint_round_trips_into_the_predictor(
    trained: tuple[Path, dict[str, ObjectTable]],
) -> None:
    model, tables = trained
    ck = Checkpoint.load(model)
    states = build_states(tables, ck.config.alpha)
    x = torch.from_numpy(encode_states(states, GRID, ck.config.observation, ck.normalisation))
    expected = greedy_values(ck.build_network(), x).numpy() * ck.normalisation.reward_scale
    p = NbvPredictor.load(model)
    assert p.radii_m == (0.002, 0.003, 0.004)
    for i in (0, 17, 101):
        s = int(states.action[i])
        yaw_t, pitch_t = GRID.centre_ticks(s)
        b = states.betti[i].astype(int)
        v = p.values(b[:, 0].tolist(), b[:, 1].tolist(), yaw_t, pitch_t)
        # the pose inputs are the bucket centre's angles, as in training
        np.testing.assert_allclose(v, expected[i], rtol=1e-5, atol=1e-5 * np.abs(v).max())
        pred = p.predict_from_betti(b[:, 0].tolist(), b[:, 1].tolist(), yaw_t, pitch_t, top_k=5)
        assert pred.initial_action == s
        assert len(pred.ranked) == 5 and pred.alternatives == pred.ranked[1:]
        vals = [c.predicted_value for c in pred.ranked]
        assert vals == sorted(vals, reverse=True)
        others = np.delete(np.arange(200), s)
        assert pred.best.action == int(others[np.argmax(v[others])])  # the same view masked
        best = pred.best
        assert (best.yaw_ticks, best.pitch_ticks) == GRID.centre_ticks(best.action)
        assert (best.yaw_bucket, best.pitch_bucket) == GRID.split(best.action)
        assert GRID.bucket_of(best.yaw_ticks, best.pitch_ticks) == best.action
        assert best.predicted_value == pytest.approx(float(v[best.action]), rel=1e-6)


def test_predict_computes_betti_of_the_cloud(
    trained: tuple[Path, dict[str, ObjectTable]],
) -> None:
    model, _ = trained
    p = NbvPredictor.load(model, betti_fn=fixed_betti([40, 30, 20], [5, 8, 10]))
    pts = np.random.default_rng(0).normal(size=(100, 3)) * 0.01
    pred = p.predict(pts, 1000, 2000, top_k=3)
    ref = p.predict_from_betti([40, 30, 20], [5, 8, 10], 1000, 2000, top_k=3)
    assert pred.ranked == ref.ranked and pred.n_points == 100
    assert pred.beta0 == (40, 30, 20)
    allowed = np.zeros(200, bool)
    allowed[[3, 7]] = True
    only = p.predict(pts, 1000, 2000, top_k=5, allowed=allowed)
    assert {c.action for c in only.ranked} == {3, 7}
    d = json.loads(pred.to_json())
    assert d["best"]["action"] == pred.best.action and len(d["ranked"]) == 3


def test_cloud_goes_to_the_object_frame_and_through_the_tables_voxel_filter(
    trained: tuple[Path, dict[str, ObjectTable]], tmp_path: Path,
) -> None:
    from recordings.rig import transform_points
    from trainer.tur.union import voxel_filter

    model, tables = trained
    seen: list[NDArray[np.float64]] = []

    def spy(points_m: NDArray[np.float64], radii_m: tuple[float, ...]) -> FakeBetti:
        seen.append(points_m)
        return FakeBetti((1, 1, 1), (0, 0, 0))

    pts = np.random.default_rng(2).normal(size=(500, 3)) * 0.01 + [0.011, 0.0, 0.58]
    p = NbvPredictor.load(model, betti_fn=spy)  # an .npz table: no voxel filter
    assert p.checkpoint.view_voxel_m is None
    p.predict(pts, 700, 1500)
    T = GRID.rig.object_from_camera(700, 1500)
    np.testing.assert_allclose(seen[-1], transform_points(T, pts))
    p.predict(pts, 700, 1500, frame="object")
    np.testing.assert_array_equal(seen[-1], pts)
    # a model trained on voxel-filtered views filters the initial view the same way
    cfg = Checkpoint.load(model).config
    vox_model = tmp_path / "vox.pt"
    train(TrainConfig(db=cfg.db, out=vox_model, cycles=1, train_batches=2, test_batches=1,
                      show_progress=False), tables, view_voxel_m=0.004)
    pv = NbvPredictor.load(vox_model, betti_fn=spy)
    assert pv.checkpoint.view_voxel_m == 0.004
    pred = pv.predict(pts, 700, 1500)
    expected = voxel_filter(transform_points(T, pts), 0.004)
    np.testing.assert_allclose(seen[-1], expected, atol=1e-7)
    assert pred.n_points == expected.shape[0] < pts.shape[0]


def test_predict_errors(trained: tuple[Path, dict[str, ObjectTable]], tmp_path: Path) -> None:
    model, _ = trained
    p = NbvPredictor.load(model, betti_fn=fixed_betti([1, 1, 1], [0, 0, 0]))
    with pytest.raises(ConfigError, match="outside the pitch limits"):
        p.predict(np.zeros((5, 3)), 100, 500)
    with pytest.raises(DataError, match=r"\(N, 3\)"):
        p.predict(np.zeros((5, 2)), 100, 2000)
    with pytest.raises(DataError, match="non-finite"):
        p.predict(np.full((5, 3), np.nan), 100, 2000)
    with pytest.raises(DataError, match="3 radii"):
        p.predict_from_betti([1, 2], [0, 0], 100, 2000)
    with pytest.raises(DataError, match="does not exist"):
        NbvPredictor.load(tmp_path / "none.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(DataError, match="is not a topo-nbv policy checkpoint \\(not a torch"):
        NbvPredictor.load(bad)


def test_predict_with_the_topology_engine(
    trained: tuple[Path, dict[str, ObjectTable]],
) -> None:
    from trainer import topology

    model, _ = trained
    p = NbvPredictor.load(model)  # the default: trainer.topology.compute_betti
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.02, 0.02, size=(400, 3))
    pred = p.predict(pts, 2048, 2048, top_k=2)
    ref = topology.compute_betti(p.prepare_cloud(pts, 2048, 2048), p.radii_m)
    assert pred.beta0 == tuple(ref.beta0) and pred.beta1 == tuple(ref.beta1)
    assert len(pred.ranked) == 2


def test_cli_predict_from_a_cloud_and_a_recording(
    trained: tuple[Path, dict[str, ObjectTable]], tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    model, _ = trained
    monkeypatch.setattr(predict_mod, "_default_betti_fn", fixed_betti([30, 20, 10], [2, 4, 6]))
    cloud = tmp_path / "view.npy"
    np.save(cloud, np.random.default_rng(0).normal(size=(50, 3)) * 0.01)
    runner = CliRunner()
    res = runner.invoke(main, ["predict", "--model", str(model), "--cloud", str(cloud),
                               "--yaw", "1200", "--pitch", "1900", "--top-k", "3"])
    assert res.exit_code == 0, res.output
    assert "next best view: bucket" in res.output and "ticks" in res.output
    assert len([ln for ln in res.output.splitlines() if ln.strip()[:1].isdigit()]) == 3
    res = runner.invoke(main, ["predict", "--model", str(model), "--cloud", str(cloud),
                               "--yaw", "1200", "--pitch", "1900", "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.output)
    ref = NbvPredictor.load(model).predict_from_betti([30, 20, 10], [2, 4, 6], 1200, 1900)
    assert d["best"]["action"] == ref.best.action and len(d["ranked"]) == 5
    res = runner.invoke(main, ["predict", "--model", str(model), "--cloud", str(cloud)])
    assert res.exit_code != 0 and "--yaw and --pitch" in res.output
    res = runner.invoke(main, ["predict", "--model", str(model), "--cloud", str(cloud),
                               "--yaw", "1", "--pitch", "10"])
    assert res.exit_code != 0 and "outside the pitch limits" in res.output
    assert "Traceback" not in res.output

    from recordings.reader import open_session
    from recordings.synthetic import write_demo_session

    session = write_demo_session(tmp_path / "rec", "demo", n_captures=4, seed=2)
    cap = next(c for c in open_session(session).captures() if c.index == 2)
    res = runner.invoke(main, ["predict", "--model", str(model), "--recording", str(session),
                               "--capture", "2", "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.output)
    assert d["initial_yaw_ticks"] == cap.yaw_ticks and d["initial_pitch_ticks"] == cap.pitch_ticks
    assert d["n_points"] == cap.points_m.shape[0]
    res = runner.invoke(main, ["predict", "--model", str(model), "--recording", str(session),
                               "--capture", "99"])
    assert res.exit_code != 0 and "no complete capture with index 99" in res.output


def test_poses_in_one_bucket_predict_alike(
    trained: tuple[Path, dict[str, ObjectTable]],
) -> None:
    """Training encodes the bucket centre's pose, so prediction must too: two read-back
    poses inside one bucket with the same Betti numbers give the same prediction."""
    model, _ = trained
    p = NbvPredictor.load(model)
    b0, b1 = [30, 20, 10], [2, 4, 6]
    action = 57
    yc, pc = GRID.centre_ticks(action)
    poses = [(yc, pc), (yc + 7, pc - 5), (yc - 9, pc + 6)]
    assert {GRID.bucket_of(y, q) for y, q in poses} == {action}
    values = [p.values(b0, b1, y, q) for y, q in poses]
    for v in values[1:]:
        np.testing.assert_array_equal(v, values[0])
    preds = [p.predict_from_betti(b0, b1, y, q, top_k=5) for y, q in poses]
    assert all(pr.ranked == preds[0].ranked for pr in preds[1:])
    other = p.values(b0, b1, *GRID.centre_ticks(action + 1))
    assert not np.array_equal(other, values[0])  # the pose does reach the network
