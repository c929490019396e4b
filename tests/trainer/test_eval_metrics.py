"""Evaluation metrics, baselines and coverage on hand-made data with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import spearmanr

from trainer.actions import ActionGrid
from trainer.policy.baselines import BestFixedBaseline, OffsetBaseline, RandomBaseline
from trainer.policy.dataset import StateSet, build_states
from trainer.policy.geometry import (
    angle_matrix_deg,
    coverage_gain_matrix,
    new_surface_matrix,
    voxel_keys,
)
from trainer.policy.metrics import (
    choose,
    compute_metrics,
    hit_rate,
    kth_best_reward,
    spearman_per_state,
)
from trainer.tables import ObjectTable

NAN = math.nan

# 3 states x 4 actions; state 2 cannot take action 3
REWARDS = np.array(
    [
        [1.0, 4.0, 2.0, 3.0],
        [0.0, -1.0, 5.0, 5.0],
        [2.0, 2.0, 8.0, NAN],
    ]
)
MASK = np.isfinite(REWARDS)
INITIAL = np.array([0, 1, 2])
ANGLES = np.array(  # a symmetric "angle" matrix, degrees
    [
        [0.0, 30.0, 60.0, 90.0],
        [30.0, 0.0, 45.0, 120.0],
        [60.0, 45.0, 0.0, 10.0],
        [90.0, 120.0, 10.0, 0.0],
    ]
)


def test_metrics_of_a_hand_made_choice() -> None:
    chosen = np.array([3, 2, 0])  # rewards 3, 5, 2
    coverage = np.full((3, 4), 0.5)
    coverage[0, 3] = 0.1
    m = compute_metrics(
        "x",
        chosen,
        REWARDS,
        MASK,
        initial=INITIAL,
        angles_deg=ANGLES,
        n_pitch=2,
        coverage=coverage,
        top_k=2,
    )
    assert m.n_states == 3
    assert m.mean_reward == pytest.approx(10 / 3)
    assert m.oracle_reward == pytest.approx((4 + 5 + 8) / 3)
    random = (10 / 4 + 9 / 4 + 12 / 3) / 3
    assert m.random_reward == pytest.approx(random)
    assert m.regret == pytest.approx(17 / 3 - 10 / 3)
    assert m.normalised_score == pytest.approx((10 / 3 - random) / (17 / 3 - random))
    # top-1: state 1 only (its 5 ties with the best 5); top-2: all three (state 0: 3 is
    # the 2nd best; state 2: 2 ties with the 2nd best 2)
    assert m.top1_hit_rate == pytest.approx(1 / 3)
    assert m.topk_hit_rate == 1.0 and m.top_k == 2
    angles = [90.0, 45.0, 60.0]
    assert m.angular_differences_deg == tuple(angles)
    assert m.angular_difference_mean_deg == pytest.approx(65.0)
    assert m.angular_difference_std_deg == pytest.approx(float(np.std(angles, ddof=1)))
    assert m.choice_counts == (1, 0, 1, 1)
    assert m.most_chosen_action == 0 and m.most_chosen_share == pytest.approx(1 / 3)
    assert (m.most_chosen_yaw_bucket, m.most_chosen_pitch_bucket) == (0, 0)
    assert m.coverage_gain == pytest.approx((0.1 + 0.5 + 0.5) / 3)
    assert m.spearman is None  # no scores given


def test_oracle_choice_scores_one_and_masked_choice_is_refused() -> None:
    scores = np.where(MASK, REWARDS, -np.inf)
    chosen = choose(scores, MASK)
    assert chosen.tolist() == [1, 2, 2]
    m = compute_metrics(
        "oracle",
        chosen,
        REWARDS,
        MASK,
        initial=INITIAL,
        angles_deg=ANGLES,
        n_pitch=2,
        scores=scores,
    )
    assert m.regret == 0.0 and m.normalised_score == 1.0 and m.top1_hit_rate == 1.0
    assert m.spearman == pytest.approx(1.0)
    with pytest.raises(Exception, match="masked action 3"):
        compute_metrics(
            "bad", np.array([0, 0, 3]), REWARDS, MASK, initial=INITIAL, angles_deg=ANGLES, n_pitch=2
        )


def test_kth_best_and_hit_rate_with_ties() -> None:
    assert kth_best_reward(REWARDS, MASK, 1).tolist() == [4.0, 5.0, 8.0]
    assert kth_best_reward(REWARDS, MASK, 2).tolist() == [3.0, 5.0, 2.0]
    assert kth_best_reward(REWARDS, MASK, 10).tolist() == [1.0, -1.0, 2.0]  # fewer than k
    assert hit_rate(np.array([0, 3, 1]), REWARDS, MASK, 2) == pytest.approx(2 / 3)


def test_spearman_agrees_with_scipy() -> None:
    rng = np.random.default_rng(0)
    scores = rng.normal(size=(20, 12))
    rewards = scores + rng.normal(scale=0.8, size=scores.shape)
    rewards[:, :3] = np.round(rewards[:, :3])  # some ties
    mask = rng.random(scores.shape) > 0.2
    ours = spearman_per_state(scores, rewards, mask)
    for i in range(20):
        ref = spearmanr(scores[i][mask[i]], rewards[i][mask[i]]).statistic
        assert ours[i] == pytest.approx(ref, abs=1e-12)
    # constant scores: undefined
    const = spearman_per_state(np.ones((1, 4)), REWARDS[:1], MASK[:1])
    assert np.isnan(const[0])


def test_angle_matrix_agrees_with_the_action_grid() -> None:
    grid = ActionGrid()
    ang = angle_matrix_deg(grid)
    assert ang.shape == (200, 200)
    np.testing.assert_allclose(ang, ang.T, atol=1e-9)
    np.testing.assert_allclose(np.diag(ang), 0.0, atol=1e-5)
    rng = np.random.default_rng(1)
    for a, b in rng.integers(0, 200, size=(25, 2)):
        assert ang[a, b] == pytest.approx(grid.angular_difference_deg(int(a), int(b)), abs=1e-9)


def _states(rewards: np.ndarray, actions: list[int]) -> StateSet:
    n = rewards.shape[0]
    return StateSet(
        ("o",),
        np.zeros(n, np.int64),
        np.array(actions, np.int64),
        np.ones((n, 1, 2)),
        rewards,
        np.isfinite(rewards),
        (0.003,),
    )


def test_offset_baseline_targets_and_falls_back_to_the_nearest_allowed_view() -> None:
    grid = ActionGrid()
    ang = angle_matrix_deg(grid)
    off = OffsetBaseline(grid, ang)  # yaw + 180 deg, same pitch
    assert off.target(grid.index(3, 2)) == grid.index(13, 2)
    assert off.target(grid.index(15, 9)) == grid.index(5, 9)  # yaw wraps
    up = OffsetBaseline(grid, ang, yaw_offset_deg=36.0, pitch_offset_deg=18.0)
    assert up.target(grid.index(19, 9)) == grid.index(1, 9)  # pitch clamped at its limit
    r = np.zeros((1, 200))
    target = grid.index(13, 2)
    r[0, target] = NAN  # masked: take the allowed bucket closest to it
    s = _states(r, [grid.index(3, 2)])
    chosen = choose(off.scores(s), s.mask)[0]
    masked_ang = ang[target].copy()
    masked_ang[target] = np.inf
    assert chosen == int(np.argmin(masked_ang))


def test_best_fixed_and_random_baselines() -> None:
    means = (1.0, NAN, 7.0, 3.0)
    b = BestFixedBaseline(means)
    assert b.action == 2
    s = _states(REWARDS, [0, 1, 2])
    assert choose(b.scores(s), s.mask).tolist() == [2, 2, 2]
    r1 = choose(RandomBaseline(5).scores(s), s.mask)
    r2 = choose(RandomBaseline(5).scores(s), s.mask)
    assert r1.tolist() == r2.tolist() and MASK[np.arange(3), r1].all()
    big = _states(np.zeros((4000, 4)), [0] * 4000)
    counts = np.bincount(choose(RandomBaseline(0).scores(big), big.mask), minlength=4)
    assert counts.min() > 900  # uniform over the actions


def test_voxel_keys_and_coverage_gain() -> None:
    v = 0.01
    # view 0 covers voxels x = 0, 1, 2; view 1 covers x = 2, 3 (two points in voxel 3)
    view0 = np.array([[0.005, 0.0, 0.0], [0.015, 0.0, 0.0], [0.025, 0.0, 0.0]])
    view1 = np.array([[0.025, 0.001, 0.0], [0.035, 0.0, 0.0], [0.036, 0.002, 0.001]])
    assert voxel_keys(view1, v).size == 2
    assert voxel_keys(np.zeros((0, 3)), v).size == 0
    neg = voxel_keys(np.array([[-0.005, 0.0, 0.0], [0.005, 0.0, 0.0]]), v)
    assert neg.size == 2  # negative coordinates get their own voxel
    cov = coverage_gain_matrix({0: view0, 1: view1}, np.array([0, 1]), 3, v)
    # surface: 4 voxels. From 0, view 1 adds voxel 3: 1/4; from 1, view 0 adds 0, 1: 2/4
    np.testing.assert_allclose(cov[:, :2], [[0.0, 0.25], [0.5, 0.0]])
    assert np.isnan(cov[:, 2]).all()  # no cloud for action 2


def test_new_surface_counts_points_farther_than_the_distance() -> None:
    # initial view: 101 points 1 mm apart along x (0 .. 0.1 m)
    base = np.stack([np.linspace(0, 0.1, 101), np.zeros(101), np.zeros(101)], axis=1)
    # candidate: the first 40 of them, and 60 points 5 mm away in y
    cand = np.concatenate([base[:40], base[:60] + np.array([0.0, 0.005, 0.0])])
    clouds = {0: base, 1: cand}
    out = new_surface_matrix(clouds, np.array([0, 1]), 2, distance_m=0.0025, sample_points=1000)
    assert out[0, 0] == 0.0 and out[0, 1] == pytest.approx(60.0)
    assert out[1, 1] == 0.0
    # from the candidate, the initial view's points at x >= 42 mm are new (x = 40, 41 mm
    # are within 2.5 mm of x = 39 mm)
    assert out[1, 0] == pytest.approx(59.0)
    sampled = new_surface_matrix(clouds, np.array([0]), 2, distance_m=0.0025, sample_points=50,
                                 seed=3)
    assert abs(sampled[0, 1] - 60.0) <= 20.0  # an estimate from 50 of the 100 points


def test_build_states_masks_same_view_and_unknown() -> None:
    A = 4
    betti = np.zeros((A, A, 1, 2), np.int32)
    betti[..., 0] = 5
    betti[0, 1] = betti[1, 0] = [[3, 0]]  # union of 0 and 1 joins components
    betti[2, 3] = betti[3, 2] = -1  # unknown pair
    valid = np.array([True, True, True, False])
    t = ObjectTable("o", (0.003,), betti, valid)
    s = build_states({"o": t}, alpha=0.0)
    assert s.action.tolist() == [0, 1, 2]  # bucket 3 has no view
    assert s.mask.tolist() == [
        [False, True, True, False],
        [True, False, True, False],
        [True, True, False, False],
    ]
    assert s.rewards[0, 1] == pytest.approx(2.0)  # V = -beta0: -3 - (-5)
    s2 = build_states({"o": t}, alpha=0.0, allow_same_view=True)
    assert s2.mask[0, 0] and s2.rewards[0, 0] == 0.0
