"""``nbv-train explore`` with a tree model: its choice is the benchmark's multi-view
chooser's (:class:`trainer.benchmark.choosers.FeaturePolicyChooser`) on the same views."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]

from trainer.actions import ActionGrid
from trainer.benchmark.choosers import FeaturePolicyChooser
from trainer.benchmark.data import BenchObject, ObjectViewFeatures
from trainer.benchmark.episodes import EpisodeState, pick_action
from trainer.benchmark.features import camera_direction, view_normals
from trainer.cli import main
from trainer.explore.policies import Observation, TreeModelPolicy
from trainer.policy.predict import prepare_view
from trainer.pretrained import shipped
from trainer.pretrained.observe import PosedView
from trainer.pretrained.predictor import TreePredictor

from .test_pretrained import RADII, VOXEL_M, ensemble, export, sample_captures


@pytest.fixture(autouse=True)
def one_thread() -> object:
    with threadpool_limits(1):
        yield


def test_tree_model_policy_chooses_as_the_benchmark_episodes(tmp_path: Path) -> None:
    rig, caps = sample_captures(8)
    grid = ActionGrid(8, 4, rig=rig)
    policy = ensemble(grid)
    predictor = TreePredictor.load(export(policy, tmp_path / "m.npz"))
    views, poses, buckets = [], [], []
    for pts, yaw, pitch in caps:  # three views in three different buckets
        a = grid.bucket_of(yaw, pitch)
        if a is None or a in buckets:
            continue
        views.append(prepare_view(pts, yaw, pitch, rig=rig, voxel_m=VOXEL_M).astype(np.float32))
        poses.append((yaw, pitch))
        buckets.append(a)
        if len(views) == 3:
            break
    assert len(views) == 3
    allowed = np.ones(grid.n_actions, dtype=bool)
    allowed[buckets] = False
    obs = Observation(grid, np.concatenate(views).astype(np.float64), (0,), (0,), *poses[-1],
                      frozenset(buckets), 3, buckets[0], views=tuple(views),
                      view_poses=tuple(poses))
    chooser_policy = TreeModelPolicy(predictor)
    got = chooser_policy.choose(obs, allowed)
    assert got.predicted_reward is None and allowed[got.action]

    cams = {a: camera_direction(grid, *p) for a, p in zip(buckets, poses, strict=True)}
    feats = ObjectViewFeatures({a: view_normals(v, cams[a]) for a, v in
                                zip(buckets, views, strict=True)}, {}, {})
    obj = BenchObject("mug", "cup", None, dict(zip(buckets, views, strict=True)),  # type: ignore[arg-type]
                      cams, None, feats)
    state = EpisodeState("mug", tuple(buckets), np.concatenate(views), allowed, RADII)
    bench = FeaturePolicyChooser("default", policy, {"mug": obj}, grid).scores(state)
    assert pick_action(bench, allowed) == (got.action, False)
    observed = predictor.observe([PosedView(v, *p) for v, p in zip(views, poses, strict=True)])
    assert np.abs(predictor.scores(observed) - bench).max() < 1e-9
    # a second choice reuses the views' normals and gives the same
    assert chooser_policy.choose(obs, allowed) == got


def test_explore_policy_model_without_a_shipped_model_says_so(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv(shipped.ENV_VAR, raising=False)
    monkeypatch.setattr(shipped, "SHIPPED_NAME", "absent-for-the-test.npz")
    res = CliRunner().invoke(main, ["explore", "-o", str(tmp_path / "e"), "--sim", "--object",
                                    "perforated_cube", "--policy", "model"])
    assert res.exit_code == 2, res.output
    assert "no shipped model at" in res.output and "give --model FILE" in res.output
