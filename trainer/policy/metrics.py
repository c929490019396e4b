"""Metrics of an action-choosing method on a set of states (pure array functions).

Conventions: ``rewards`` (N, A) with NaN where the reward is unknown, ``mask`` (N, A)
the allowed actions, ``chosen`` (N,) one allowed action per state, ``scores`` (N, A) the
method's value of every action (higher is better; None if the method has none).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.stats import rankdata

from trainer.errors import DataError


@dataclass(frozen=True)
class MethodMetrics:
    """Every metric of one method on one split (rewards in the table's reward units)."""

    method: str
    n_states: int
    mean_reward: float
    oracle_reward: float  # mean reward of the best action in the table
    random_reward: float  # mean expected reward of a uniformly random allowed action
    regret: float  # oracle_reward - mean_reward
    normalised_score: float | None  # (mean - random) / (oracle - random)
    top1_hit_rate: float  # chosen action is (tied for) the best
    topk_hit_rate: float  # chosen action is among the k best
    top_k: int
    spearman: float | None  # mean over states of the rank correlation scores vs rewards
    angular_difference_mean_deg: float  # initial view to chosen view
    angular_difference_std_deg: float
    most_chosen_action: int
    most_chosen_yaw_bucket: int
    most_chosen_pitch_bucket: int
    most_chosen_share: float
    coverage_gain: float | None  # mean fraction of the object's surface newly covered
    choice_counts: tuple[int, ...]  # (A,) how often each action was chosen
    angular_differences_deg: tuple[float, ...]  # per state


def choose(scores: NDArray[np.floating], mask: NDArray[np.bool_]) -> NDArray[np.int64]:
    """Allowed action of highest score per state (NaN scores count as -inf)."""
    s = np.where(mask & ~np.isnan(scores), scores, -np.inf)
    if not mask.any(axis=1).all():
        raise DataError("a state has no allowed action")
    return np.asarray(s.argmax(axis=1), dtype=np.int64)


def kth_best_reward(
    rewards: NDArray[np.float64], mask: NDArray[np.bool_], k: int
) -> NDArray[np.float64]:
    """(N,) the k-th largest allowed reward of each state (the smallest if fewer)."""
    r = np.where(mask, rewards, -np.inf)
    srt = -np.sort(-r, axis=1)  # descending
    n_allowed = mask.sum(axis=1)
    col = np.minimum(k, n_allowed) - 1
    return np.asarray(srt[np.arange(r.shape[0]), col])


def hit_rate(
    chosen: NDArray[np.int64], rewards: NDArray[np.float64], mask: NDArray[np.bool_], k: int
) -> float:
    """Share of states whose chosen reward is at least the k-th best (ties count)."""
    got = rewards[np.arange(chosen.size), chosen]
    return float(np.mean(got >= kth_best_reward(rewards, mask, k) - 1e-9))


def spearman_per_state(
    scores: NDArray[np.floating], rewards: NDArray[np.float64], mask: NDArray[np.bool_]
) -> NDArray[np.float64]:
    """(N,) Spearman rank correlation over the allowed actions of each state (ties get
    average ranks); NaN where fewer than two actions or either side is constant."""
    out = np.full(scores.shape[0], np.nan)
    for i in range(scores.shape[0]):
        m = mask[i] & np.isfinite(scores[i])
        if m.sum() < 2:
            continue
        x = rankdata(scores[i][m])
        y = rankdata(rewards[i][m])
        sx, sy = x.std(), y.std()
        if sx == 0.0 or sy == 0.0:
            continue
        out[i] = float(np.mean((x - x.mean()) * (y - y.mean())) / (sx * sy))
    return out


def _mean_or_none(v: NDArray[np.float64]) -> float | None:
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else None


def compute_metrics(
    method: str,
    chosen: NDArray[np.int64],
    rewards: NDArray[np.float64],
    mask: NDArray[np.bool_],
    *,
    initial: NDArray[np.int64],
    angles_deg: NDArray[np.float64],
    n_pitch: int,
    scores: NDArray[np.floating] | None = None,
    coverage: NDArray[np.float64] | None = None,
    top_k: int = 5,
) -> MethodMetrics:
    """All metrics of ``method`` choosing ``chosen`` on the N states.

    ``initial`` (N,) the initial bucket of each state, ``angles_deg`` (A, A) the angle
    between bucket viewing directions, ``coverage`` (N, A) the coverage gain of each
    action (NaN unknown) or None.
    """
    n, n_actions = rewards.shape
    if n == 0:
        raise DataError(f"{method}: no states to evaluate")
    rows = np.arange(n)
    if not mask[rows, chosen].all():
        bad = int(np.flatnonzero(~mask[rows, chosen])[0])
        raise DataError(f"{method} chose masked action {int(chosen[bad])} in state {bad}")
    got = rewards[rows, chosen]
    oracle = np.where(mask, rewards, -np.inf).max(axis=1)
    random = np.where(mask, rewards, 0.0).sum(axis=1) / mask.sum(axis=1)
    mean_r, mean_o, mean_rand = float(got.mean()), float(oracle.mean()), float(random.mean())
    denom = mean_o - mean_rand
    normalised = (mean_r - mean_rand) / denom if denom > 1e-12 else None
    ang = angles_deg[initial, chosen]
    counts = np.bincount(chosen, minlength=n_actions)
    top = int(counts.argmax())
    spearman = None if scores is None else _mean_or_none(spearman_per_state(scores, rewards, mask))
    cov = None if coverage is None else _mean_or_none(coverage[rows, chosen])
    return MethodMetrics(
        method=method,
        n_states=n,
        mean_reward=mean_r,
        oracle_reward=mean_o,
        random_reward=mean_rand,
        regret=mean_o - mean_r,
        normalised_score=normalised,
        top1_hit_rate=hit_rate(chosen, rewards, mask, 1),
        topk_hit_rate=hit_rate(chosen, rewards, mask, top_k),
        top_k=top_k,
        spearman=spearman,
        angular_difference_mean_deg=float(ang.mean()),
        angular_difference_std_deg=float(ang.std(ddof=1)) if n > 1 else 0.0,
        most_chosen_action=top,
        most_chosen_yaw_bucket=top // n_pitch,
        most_chosen_pitch_bucket=top % n_pitch,
        most_chosen_share=float(counts[top] / n),
        coverage_gain=cov,
        choice_counts=tuple(int(c) for c in counts),
        angular_differences_deg=tuple(float(a) for a in ang),
    )


def fmt(v: float | None, digits: int = 3) -> str:
    """A metric for a table: fixed digits, '-' when undefined."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:.{digits}f}"
