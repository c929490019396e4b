"""Single-step scores of NBV methods on a set of states, with bootstrap intervals.

Per method and state: the reward of the chosen action r, the exact expectation of a
uniformly random allowed action q and the best reward o. The normalised score is
``sum(r - q) / sum(o - q)`` (0 for random, 1 for the oracle), regret is ``mean(o - r)``.
Intervals are two-stage bootstrap intervals over objects and states
(:mod:`trainer.benchmark.stats`); a paired difference uses the same draws for both
methods. "random" is its exact expectation, not a sampled run.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from trainer.benchmark.stats import (
    DEFAULT_BOOTSTRAP,
    Interval,
    bootstrap_weights,
    mean_interval,
    ratio_difference_interval,
    ratio_interval,
)
from trainer.errors import DataError
from trainer.policy.dataset import StateSet
from trainer.policy.metrics import choose, hit_rate, kth_best_reward

RANDOM = "random (expectation)"
ORACLE = "oracle"


@dataclass(frozen=True)
class MethodScore:
    """One method on one set of states."""

    method: str
    privileged: bool
    n_states: int
    n_objects: int
    score: Interval  # normalised score
    regret: Interval
    mean_reward: float
    top1: float
    top5: float
    angle_mean_deg: float
    angle_std_deg: float
    vs_reference: Interval | None  # score(method) - score(reference), paired
    chosen: tuple[int, ...]  # per state


@dataclass(frozen=True)
class ScoreTable:
    """Every method on one set of states, and the same per family."""

    label: str
    reference: str  # the method the paired differences are taken to
    objects: tuple[str, ...]
    n_states: int
    methods: tuple[MethodScore, ...]
    per_family: Mapping[str, Mapping[str, Interval]]  # family -> method -> score

    def method(self, name: str) -> MethodScore:
        for m in self.methods:
            if m.method == name:
                return m
        raise KeyError(name)


def _random_hit_rate(rewards: NDArray[np.float64], mask: NDArray[np.bool_], k: int) -> float:
    """Exact expectation of :func:`~trainer.policy.metrics.hit_rate` for a uniformly random
    allowed action: the mean share of allowed actions at least the k-th best."""
    kth = kth_best_reward(rewards, mask, k)
    good = (np.where(mask, rewards, -np.inf) >= kth[:, None] - 1e-9) & mask
    return float(np.mean(good.sum(axis=1) / mask.sum(axis=1)))


def score_table(
    label: str, states: StateSet, scores: Mapping[str, NDArray[np.float64]],
    families: Mapping[str, str], angles_deg: NDArray[np.float64], *,
    reference: str, privileged: Sequence[str] = (), n_boot: int = DEFAULT_BOOTSTRAP,
    seed: int = 0,
) -> ScoreTable:
    """Scores of every method (``scores``: name -> (N, A) action scores) on ``states``."""
    r = np.where(states.mask, states.rewards, 0.0)
    o = states.oracle_rewards()
    q = states.random_rewards()
    den = o - q
    rows = np.arange(states.n_states)
    groups = states.object_idx
    w = bootstrap_weights(groups, n_boot, seed)
    obj_names = [states.object_names[int(i)] for i in groups]
    fam = np.array([families.get(n, "unknown") for n in obj_names])
    fam_w = {f: (np.flatnonzero(fam == f), bootstrap_weights(groups[fam == f], n_boot, seed))
             for f in sorted(set(fam))}
    ang_all = np.where(states.mask, angles_deg[states.action], np.nan)

    gains: dict[str, NDArray[np.float64]] = {}
    rows_out: list[tuple[str, NDArray[np.float64], float, float,
                         NDArray[np.float64], NDArray[np.float64], tuple[int, ...]]] = []
    # random: exact expectation
    gains[RANDOM] = np.zeros(states.n_states)
    rows_out.append((RANDOM, q, _random_hit_rate(states.rewards, states.mask, 1),
                     _random_hit_rate(states.rewards, states.mask, 5),
                     np.nanmean(ang_all, axis=1), np.nanstd(ang_all, axis=1), ()))
    for name, s in {ORACLE: np.where(states.mask, states.rewards, -np.inf), **scores}.items():
        pick = choose(s, states.mask)
        if not states.mask[rows, pick].all():
            bad = int(np.flatnonzero(~states.mask[rows, pick])[0])
            raise DataError(f"{name}: no usable score for any allowed action of state {bad} "
                            f"({states.keys()[bad]})")
        got = r[rows, pick]
        gains[name] = got - q
        ang = angles_deg[states.action, pick]
        rows_out.append((name, got, hit_rate(pick, states.rewards, states.mask, 1),
                         hit_rate(pick, states.rewards, states.mask, 5), ang, np.zeros_like(ang),
                         tuple(int(c) for c in pick)))
    ref_gain = gains[reference]
    methods = []
    for name, got, h1, h5, ang, ang_sd, chosen_t in rows_out:
        vs = None if name == reference else ratio_difference_interval(
            ref_gain, gains[name], den, w)
        if name == RANDOM:
            # law of total variance over the states (population variance, as for the others)
            a_mean, a_sd = float(np.mean(ang)), float(np.sqrt(np.mean(ang_sd**2 + ang**2)
                                                               - np.mean(ang) ** 2))
        else:
            a_mean, a_sd = float(np.mean(ang)), float(np.std(ang))
        methods.append(MethodScore(
            method=name, privileged=name in privileged, n_states=states.n_states,
            n_objects=len(set(obj_names)), score=ratio_interval(gains[name], den, w),
            regret=mean_interval(o - got, w), mean_reward=float(got.mean()),
            top1=h1, top5=h5, angle_mean_deg=a_mean,
            angle_std_deg=a_sd, vs_reference=vs, chosen=chosen_t))
    per_family: dict[str, dict[str, Interval]] = {}
    for f, (idx, fw) in fam_w.items():
        per_family[f] = {name: ratio_interval(g[idx], den[idx], fw) for name, g in gains.items()}
    return ScoreTable(label, reference, tuple(sorted(set(obj_names))), states.n_states,
                      tuple(methods), per_family)
