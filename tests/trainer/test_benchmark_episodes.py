"""Greedy multi-view episodes on synthetic spheres: views are the surface points whose
normal faces a viewing direction (no rendering)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest
from numpy.typing import NDArray

from trainer.benchmark.coverage import GroundTruth, chamfer_m, coverage
from trainer.benchmark.episodes import (
    CoverageOracle,
    EpisodeConfig,
    EpisodeObject,
    EpisodeResults,
    EpisodeState,
    NewSurfaceChooser,
    RandomChooser,
    ViewChooser,
    initial_views,
    pick_action,
    run_episodes,
)
from trainer.errors import ConfigError
from trainer.topology import BettiNumbers, compute_betti


def _sphere_points(n: int, radius_m: float, seed: int) -> NDArray[np.float64]:
    p = np.random.default_rng(seed).normal(size=(n, 3))
    return radius_m * p / np.linalg.norm(p, axis=1, keepdims=True)


def _directions(n: int) -> NDArray[np.float64]:
    """n roughly even unit directions (Fibonacci sphere)."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    t = math.pi * (1 + math.sqrt(5)) * i
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(t), r * np.sin(t), z], axis=1)


def _sphere_object(
    name: str,
    family: str = "spheres",
    *,
    n_gt: int = 3000,
    n_view_samples: int = 3000,
    radius_m: float = 0.05,
    n_dirs: int = 16,
    n_actions: int | None = None,
    half_angle_deg: float = 50.0,
    tolerance_m: float = 0.004,
    seed: int = 0,
) -> EpisodeObject:
    gt = GroundTruth(name, _sphere_points(n_gt, radius_m, seed), tolerance_m)
    surf = _sphere_points(n_view_samples, radius_m, seed + 1000)
    normals = surf / radius_m
    cos_max = math.cos(math.radians(half_angle_deg))
    views = {
        a: surf[normals @ d > cos_max].astype(np.float32) for a, d in enumerate(_directions(n_dirs))
    }
    return EpisodeObject(name, family, views, n_actions or n_dirs, gt)


@dataclass
class FixedOrder:
    """Scores a fixed order: the earlier in ``order``, the higher."""

    order: tuple[int, ...]
    name: str = "fixed order"
    privileged: bool = False

    def scores(self, state: EpisodeState) -> NDArray[np.float64]:
        s = np.full(state.n_actions, -np.inf)
        s[list(self.order)] = -np.arange(len(self.order), dtype=np.float64)
        return s


@dataclass
class AllNaN:
    n_actions: int
    name: str = "all nan"
    privileged: bool = False

    def scores(self, state: EpisodeState) -> NDArray[np.float64]:
        return np.full(self.n_actions, np.nan)


@dataclass
class BettiRecorder:
    """Calls betti() twice per state and keeps what it saw."""

    n_actions: int
    name: str = "betti recorder"
    privileged: bool = False
    seen: list[tuple[tuple[int, ...], NDArray[np.float32], BettiNumbers]] = field(
        default_factory=list
    )

    def scores(self, state: EpisodeState) -> NDArray[np.float64]:
        b = state.betti()
        assert state.betti() is b
        self.seen.append((state.taken, np.array(state.cloud), b))
        return -np.arange(self.n_actions, dtype=np.float64)


def _objects() -> list[EpisodeObject]:
    return [
        _sphere_object("ball_a", "spheres", seed=1, n_actions=20),
        _sphere_object("ball_b", "spheres", seed=2, radius_m=0.04, n_actions=20),
        _sphere_object("ball_c", "big", seed=3, radius_m=0.06, n_dirs=14, n_actions=20),
    ]


@pytest.fixture(scope="module")
def objects() -> list[EpisodeObject]:
    return _objects()


@pytest.fixture(scope="module")
def results(objects: list[EpisodeObject]) -> EpisodeResults:
    cfg = EpisodeConfig(n_episodes_per_object=4, k_views=5, seed=3, random_repeats=8)
    choosers: list[ViewChooser] = [
        RandomChooser(seed=0),
        CoverageOracle(objects),
        NewSurfaceChooser(objects),
        FixedOrder(tuple(range(19, -1, -1))),
    ]
    return run_episodes(objects, choosers, cfg)


def test_oracle_dominates_random_and_curves_never_decrease(results: EpisodeResults) -> None:
    oracle = results.coverage_curve("coverage oracle")
    rand = results.coverage_curve("random")
    assert oracle.shape == rand.shape == (6,)
    assert oracle[0] == pytest.approx(rand[0])  # the same starts
    assert (oracle >= rand - 1e-12).all()
    assert oracle[-1] > rand[-1]
    for name in results.chooser_names:
        cov = results.of(name).coverage
        assert (np.diff(cov, axis=-1) >= 0).all(), name
        npts = results.of(name).n_points
        assert (np.diff(npts, axis=-1) >= 0).all(), name
    assert results.auc("coverage oracle", 5) > results.auc("random", 5)
    assert results.of("random").repeats == 8 and results.of("coverage oracle").repeats == 1
    assert results.of("coverage oracle").privileged and not results.of("random").privileged


def test_no_action_twice_only_actions_with_views_and_same_starts(
    results: EpisodeResults, objects: list[EpisodeObject]
) -> None:
    for name in results.chooser_names:
        acts = results.of(name).actions
        assert acts.shape[-1] == 6
        np.testing.assert_array_equal(
            acts[..., 0], np.broadcast_to(results.initial[:, :, None], acts.shape[:3])
        )
        for o, obj in enumerate(objects):
            have = set(obj.actions)
            for row in acts[o].reshape(-1, acts.shape[-1]):
                assert len(set(row.tolist())) == row.size, name
                assert set(row.tolist()) <= have, name
    # the starts: distinct per object, a seeded sample of the views
    for o, obj in enumerate(objects):
        assert len(set(results.initial[o].tolist())) == 4
        np.testing.assert_array_equal(results.initial[o], initial_views(obj, 4, seed=3))
    # random repeats differ from one another
    r = results.of("random").actions
    assert any(len({tuple(x) for x in r[o, e]}) > 1 for o in range(3) for e in range(4))


def test_a_fixed_order_is_taken_exactly(results: EpisodeResults) -> None:
    acts = results.of("fixed order").actions
    order = list(range(19, -1, -1))
    for o, name in enumerate(results.object_names):
        for e in range(4):
            start = int(acts[o, e, 0, 0])
            have = set(range(14 if name == "ball_c" else 16))
            expected = [a for a in order if a != start and a in have][:5]
            assert acts[o, e, 0, 1:].tolist() == expected


def test_recorded_coverage_and_chamfer_equal_the_union_cloud(
    results: EpisodeResults, objects: list[EpisodeObject]
) -> None:
    ep = results.of("new surface")
    for o, obj in enumerate(objects):
        taken = ep.actions[o, 1, 0]
        for j in range(6):
            union = np.concatenate([obj.views[int(a)] for a in taken[: j + 1]])
            assert ep.coverage[o, 1, 0, j] == pytest.approx(coverage(obj.ground_truth, union))
            assert ep.chamfer_m[o, 1, 0, j] == pytest.approx(chamfer_m(obj.ground_truth, union))
            assert ep.n_points[o, 1, 0, j] == union.shape[0]


def test_auc_per_episode_and_family_means(results: EpisodeResults) -> None:
    ep = results.of("random")
    per = results.per_episode_auc("random", 3)
    assert per.values.shape == (12,)
    assert per.object_names[:4] == ("ball_a",) * 4 and per.families[-1] == "big"
    np.testing.assert_allclose(per.values, ep.coverage[..., 1:4].mean(axis=(2, 3)).ravel())
    assert results.auc("random", 3) == pytest.approx(per.values.mean())
    assert results.auc("random", 1) == pytest.approx(results.coverage_curve("random")[1])
    assert results.final_coverage("random", 5) == pytest.approx(results.coverage_curve("random")[5])
    assert results.final_chamfer_m("random", 5) == pytest.approx(
        results.chamfer_curve_m("random")[5]
    )
    fams = results.family_means("coverage oracle", 5)
    assert [f.family for f in fams] == ["big", "spheres"]
    assert [f.n_objects for f in fams] == [1, 2] and [f.n_episodes for f in fams] == [4, 8]
    spheres = results.per_episode_coverage("coverage oracle", 5).values[:8].mean()
    assert fams[1].final_coverage == pytest.approx(spheres)
    with pytest.raises(ConfigError, match="k must be"):
        results.auc("random", 6)
    assert results.betti_evaluations("coverage oracle") == 0
    assert results.fallbacks("fixed order") == 0


def test_new_surface_first_choice_is_the_view_with_most_new_points() -> None:
    obj = _sphere_object("ball", seed=5)
    cfg = EpisodeConfig(n_episodes_per_object=3, k_views=1, seed=1)
    res = run_episodes([obj], [NewSurfaceChooser([obj], sample_points=None)], cfg)
    for e in range(3):
        start, chosen = res.of("new surface").actions[0, e, 0].tolist()
        base = obj.views[start].astype(np.float64)
        new = {}
        for a in obj.actions:
            if a == start:
                continue
            d = np.linalg.norm(obj.views[a][:, None, :] - base[None, :, :], axis=2).min(axis=1)
            new[a] = int(np.count_nonzero(d > 0.002))
        assert new[chosen] == max(new.values())


def test_all_nan_scores_fall_back_to_the_lowest_allowed_action_and_are_counted() -> None:
    obj = _sphere_object("ball", seed=6, n_dirs=10, n_actions=12)
    cfg = EpisodeConfig(n_episodes_per_object=2, k_views=3, seed=0)
    res = run_episodes([obj], [AllNaN(12)], cfg)
    for e in range(2):
        row = res.of("all nan").actions[0, e, 0].tolist()
        assert row[1:] == [a for a in range(10) if a != row[0]][:3]
    assert res.fallbacks("all nan") == 6
    allowed = np.array([False, True, True, False])
    assert pick_action(np.array([9.0, 1.0, 1.0, 9.0]), allowed) == (1, False)
    assert pick_action(np.array([9.0, np.nan, -np.inf, 9.0]), allowed) == (1, True)
    assert pick_action(np.array([0.0, np.nan, 2.0, 9.0]), allowed) == (2, False)


def test_betti_is_lazy_cached_and_of_the_union() -> None:
    obj = _sphere_object(
        "small", seed=7, n_gt=300, n_view_samples=150, radius_m=0.01, n_dirs=6, half_angle_deg=60
    )
    cfg = EpisodeConfig(n_episodes_per_object=2, k_views=2, seed=0, radii_m=(0.002, 0.004))
    rec = BettiRecorder(6)
    res = run_episodes([obj], [rec, RandomChooser(seed=1)], cfg)
    assert res.betti_evaluations("random") == 0
    assert res.betti_evaluations("betti recorder") == 2 * 2  # once per state, not per call
    np.testing.assert_array_equal(res.of("betti recorder").betti_evaluations, 2)
    assert len(rec.seen) == 4
    for taken, cloud, b in rec.seen:
        union = np.concatenate([obj.views[a] for a in taken])
        np.testing.assert_array_equal(cloud, union)
        assert b == compute_betti(union, (0.002, 0.004))
        assert b.n_points == union.shape[0] > 0


def test_config_errors_name_the_bad_value() -> None:
    with pytest.raises(ConfigError, match="k_views must be >= 1, got 0"):
        EpisodeConfig(k_views=0)
    with pytest.raises(ConfigError, match="n_episodes_per_object must be >= 1, got 0"):
        EpisodeConfig(n_episodes_per_object=0)
    with pytest.raises(ConfigError, match="random_repeats"):
        EpisodeConfig(random_repeats=0)
    with pytest.raises(ConfigError, match="radii"):
        EpisodeConfig(radii_m=(0.003, 0.002))
    few = _sphere_object("few_views", n_dirs=5, n_gt=200, n_view_samples=200)
    with pytest.raises(ConfigError, match=r"'few_views' has 5 views.*k_views \+ 1 = 6"):
        run_episodes([few], [RandomChooser()], EpisodeConfig(k_views=5))
    ok = _sphere_object("ok", n_dirs=6, n_gt=200, n_view_samples=200)
    with pytest.raises(ConfigError, match="unique"):
        run_episodes([ok], [RandomChooser(), RandomChooser()], EpisodeConfig(k_views=2))
    with pytest.raises(ConfigError, match="repeats of 'random' must be >= 1, got 0"):
        run_episodes([ok], [RandomChooser()], EpisodeConfig(k_views=2), repeats={"random": 0})
