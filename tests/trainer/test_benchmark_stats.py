"""The benchmark's split, bootstrap intervals, lookup baseline and score table."""

from __future__ import annotations

import numpy as np
import pytest

from trainer.actions import ActionGrid
from trainer.benchmark.methods import BestFixedMethod, LookupMethod, PoseTable
from trainer.benchmark.single import ORACLE, RANDOM, ScoreTable, score_table
from trainer.benchmark.split import (
    DEV_FOLDS,
    TEST_FAMILIES,
    check_disjoint,
    family_role,
    make_split,
)
from trainer.benchmark.stats import bootstrap_weights, mean_interval, ratio_interval
from trainer.errors import ConfigError
from trainer.policy.baselines import BestFixedBaseline
from trainer.policy.dataset import StateSet
from trainer.policy.geometry import angle_matrix_deg


# ------------------------------------------------------------------ split
def test_split_tables_are_fixed_and_disjoint() -> None:
    dev = [f for fold in DEV_FOLDS for f in fold]
    assert len(dev) == len(set(dev)), "a family in two folds"
    assert not set(dev) & set(TEST_FAMILIES), "a family both developed on and tested"
    assert len(DEV_FOLDS) >= 4
    # pinned: changing the split changes the benchmark (bump SPLIT_VERSION with it)
    assert TEST_FAMILIES == ("knot", "pipe", "frame")


def test_make_split_by_family() -> None:
    fams = {"a1": "perforated", "a2": "perforated", "b": "bracket", "g": "gear",
            "v": "vessel", "k1": "knot", "k2": "knot", "p": "pipe", "mine": "user"}
    s = make_split(fams)
    assert s.test_objects == ("k1", "k2", "p")
    assert s.external_objects == ("mine",)
    assert set(s.dev_objects) == {"a1", "a2", "b", "g", "v"}
    for fold in s.folds:
        assert not set(fold.train_objects) & set(fold.val_objects)
        assert not set(fold.train_objects) & set(s.test_objects)
        # a family never straddles training and validation
        val_fams = {fams[o] for o in fold.val_objects}
        assert not val_fams & {fams[o] for o in fold.train_objects}
    assert family_role("user") == "external"
    with pytest.raises(ConfigError, match="test-family objects reached training"):
        check_disjoint(["a1", "k2"], s)
    with pytest.raises(ConfigError, match="usable cross-validation folds"):
        make_split({"a": "perforated", "k": "knot"})


# ------------------------------------------------------------------ bootstrap
def test_bootstrap_weights_two_stage() -> None:
    groups = np.array([0, 0, 0, 1, 1, 2])
    w = bootstrap_weights(groups, n_boot=500, seed=1)
    assert w.shape == (500, 6)
    # each draw has as many items as the sample when groups are drawn in equal sizes on
    # average; the total is the sum of the drawn groups' sizes
    assert np.all(w >= 0) and np.allclose(w, np.round(w))
    assert abs(w.sum(axis=1).mean() - 6.0) < 0.3
    # a group drawn k times contributes k * size items
    for b in range(50):
        per_group = [w[b, groups == g].sum() for g in range(3)]
        assert per_group[0] % 3 == 0 and per_group[1] % 2 == 0


def test_bootstrap_interval_covers_known_mean() -> None:
    """Objects with a random effect, states around it: the 95 % interval of the mean
    should contain the true mean in about 95 % of repeated experiments."""
    rng = np.random.default_rng(0)
    true_mean, hits, trials = 1.0, 0, 120
    for t in range(trials):
        n_obj = 12
        effects = rng.normal(0.0, 0.5, n_obj)
        groups = np.repeat(np.arange(n_obj), 20)
        values = true_mean + effects[groups] + rng.normal(0.0, 1.0, groups.size)
        iv = mean_interval(values, bootstrap_weights(groups, 400, seed=t))
        hits += iv.low <= true_mean <= iv.high
    assert 0.85 <= hits / trials <= 0.995


def test_ratio_interval_point_estimate() -> None:
    num, den = np.array([1.0, 2.0, 3.0]), np.array([2.0, 2.0, 2.0])
    iv = ratio_interval(num, den, bootstrap_weights(np.array([0, 1, 2]), 200, 0))
    assert iv.estimate == pytest.approx(1.0)
    assert iv.low <= 1.0 <= iv.high


def test_undefined_draws_are_left_out_and_counted() -> None:
    # one of two states has a zero denominator: every draw of it alone is undefined
    num, den = np.array([1.0, 0.0]), np.array([2.0, 0.0])
    w = bootstrap_weights(np.array([0, 1]), 400, 0)
    iv = ratio_interval(num, den, w)
    alone = int(np.sum(w[:, 0] == 0))  # draws holding only the second state
    assert alone > 0
    assert iv.dropped_draws == alone
    assert iv.low == pytest.approx(0.5) and iv.high == pytest.approx(0.5)


# ------------------------------------------------------------------ lookup and table
def _states(rewards: np.ndarray, obj: np.ndarray, action: np.ndarray) -> StateSet:
    n, _ = rewards.shape
    return StateSet(("o0", "o1", "o2")[: int(obj.max()) + 1], obj, action,
                    np.zeros((n, 3, 2)), rewards, np.isfinite(rewards), (0.002, 0.003, 0.004))


def test_lookup_is_mean_reward_of_bucket_and_action() -> None:
    r = np.array([[np.nan, 1.0, 3.0, 0.0],
                  [np.nan, 3.0, 1.0, 0.0],
                  [5.0, np.nan, 0.0, 1.0],
                  [1.0, 2.0, 3.0, np.nan]])
    st = _states(r, np.array([0, 1, 0, 1]), np.array([0, 0, 1, 3]))
    lk = LookupMethod().fit(st)
    assert lk.table is not None
    assert lk.table[0, 1] == pytest.approx(2.0) and lk.table[0, 2] == pytest.approx(2.0)
    assert lk.table[1, 0] == pytest.approx(5.0) and lk.table[3, 2] == pytest.approx(3.0)
    # bucket 2 has no training state: the action means fill it
    marginal = PoseTable.fit(st, np.where(st.mask, st.rewards, np.nan)).lookup()[1]
    np.testing.assert_allclose(lk.table[2], marginal)
    assert marginal[0] == pytest.approx(3.0) and marginal[3] == pytest.approx(1.0 / 3.0)
    assert BestFixedMethod().fit(st).scores(st)[0].argmax() == 0
    # leaving object 1 out: bucket 0 only has object 0's state
    t_loo, _ = PoseTable.fit(st, np.where(st.mask, st.rewards, np.nan)).lookup(leave_out=1)
    assert t_loo[0, 1] == pytest.approx(1.0) and t_loo[0, 2] == pytest.approx(3.0)


def test_best_fixed_ranks_actions_never_seen_in_training_last() -> None:
    """The benchmark's best fixed action and the evaluation's baseline choose alike,
    also where the best allowed actions were never allowed in training."""
    train = _states(np.array([[np.nan, 1.0, 3.0, np.nan],
                              [np.nan, 2.0, -1.0, np.nan]]),
                    np.array([0, 1]), np.array([0, 0]))
    method = BestFixedMethod().fit(train)
    assert method.marginal is not None and np.isfinite(method.marginal).all()
    np.testing.assert_allclose(method.marginal[[1, 2]], [1.5, 1.0])
    assert method.marginal[0] < 1.0 and method.marginal[3] < 1.0
    baseline = BestFixedBaseline((np.nan, 1.5, 1.0, np.nan))
    # test states: action 1 masked in the second, actions 1 and 2 in the third
    test = _states(np.array([[0.0, 1.0, 2.0, 3.0],
                             [0.0, np.nan, 2.0, 3.0],
                             [0.0, np.nan, np.nan, 3.0]]),
                   np.array([0, 1, 2]), np.array([0, 0, 0]))
    for scores in (method.scores(test), baseline.scores(test)):
        chosen = np.where(test.mask, scores, -np.inf).argmax(axis=1)
        np.testing.assert_array_equal(chosen, [1, 2, 0])


def _small_table(privileged: tuple[str, ...] = ()) -> ScoreTable:
    """Three states on a 2 x 2 grid, a perfect method (the reference) and a worst one."""
    grid = ActionGrid(2, 2)
    r = np.array([[np.nan, 1.0, 3.0, 2.0],
                  [4.0, np.nan, 0.0, 2.0],
                  [1.0, 1.0, np.nan, 1.0]])
    st = _states(r, np.array([0, 1, 2]), np.array([0, 1, 2]))
    best = np.where(st.mask, st.rewards, -np.inf)
    return score_table("t", st, {"perfect": best, "worst": -np.nan_to_num(r, nan=-99)},
                       {"o0": "a", "o1": "a", "o2": "b"}, angle_matrix_deg(grid),
                       reference="perfect", privileged=list(privileged), n_boot=200)


def test_score_table_reference_values() -> None:
    t = _small_table()
    assert t.method(RANDOM).score.estimate == pytest.approx(0.0)
    assert t.method(ORACLE).score.estimate == pytest.approx(1.0)
    assert t.method("perfect").score.estimate == pytest.approx(1.0)
    # worst: rewards 1, 0, 1 vs random 2, 2, 1 and oracle 3, 4, 1
    assert t.method("worst").score.estimate == pytest.approx((1 + 0 + 1 - 5) / (8 - 5))
    assert t.method("perfect").vs_reference is None
    diff = t.method("worst").vs_reference
    assert diff is not None and diff.estimate == pytest.approx(1.0 - (-1.0))
    # random's top-1 is its exact expectation: 1/3, 1/3 (4 is best of 3), 3/3 (all tie)
    assert t.method(RANDOM).top1 == pytest.approx((1 / 3 + 1 / 3 + 1.0) / 3)
    assert set(t.per_family) == {"a", "b"}


def test_score_markdown_shows_the_table_it_renders() -> None:
    from trainer.benchmark.report import score_markdown

    t = _small_table(privileged=("worst",))
    lines = score_markdown(t)
    assert lines[0].startswith("3 states of 3 objects")
    assert "`perfect` minus the method" in lines[0]
    header = next(ln for ln in lines if ln.startswith("| method | a | b"))
    main = lines[:lines.index(header)]
    rows = {ln.split(" | ")[0].lstrip("| "): ln for ln in main if ln.startswith("| ")}
    # the reference row has no paired difference; a privileged method is starred
    assert "(reference)" in rows["perfect"]
    assert "worst *" in rows and "(reference)" not in rows["worst *"]
    worst = t.method("worst")
    assert worst.vs_reference is not None
    cells = rows["worst *"].split(" | ")
    assert cells[1].startswith(f"{worst.score.estimate:.3f} [")
    assert cells[2].startswith(f"{worst.vs_reference.estimate:.3f} [")
    assert any("privileged: sees more than the policy" in ln for ln in lines)
    # one column per family in the per-family table, one row per method
    fam_rows = lines[lines.index(header) + 2:]
    assert [ln.split(" | ")[0].lstrip("| ") for ln in fam_rows] == [m.method for m in t.methods]
    assert all(ln.count(" | ") == 2 for ln in fam_rows)
