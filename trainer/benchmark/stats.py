"""Bootstrap intervals over objects and states (two-stage resampling).

Benchmark figures are ratios of sums over states (the normalised score is
``sum(r - q) / sum(o - q)`` with r the chosen reward, q the random expectation and o
the oracle reward of each state). States of one object are not independent, so the
interval resamples at two stages: objects with replacement, then states with
replacement within every drawn object. One draw is a weight per state (how often it was
drawn); every statistic of a draw is then a weighted sum, and a paired difference of
two methods uses the same draws for both.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from trainer.errors import DataError

log = logging.getLogger(__name__)

DEFAULT_BOOTSTRAP = 2000
CONFIDENCE = 0.95


@dataclass(frozen=True)
class Interval:
    """A point estimate with its two-sided percentile bootstrap interval."""

    estimate: float
    low: float
    high: float
    dropped_draws: int = 0  # draws whose statistic was undefined (e.g. a zero denominator)

    @property
    def excludes_zero(self) -> bool:
        return self.low > 0.0 or self.high < 0.0

    def fmt(self, digits: int = 3) -> str:
        return f"{self.estimate:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"


def bootstrap_weights(
    groups: NDArray[np.int64], n_boot: int = DEFAULT_BOOTSTRAP, seed: int = 0
) -> NDArray[np.float64]:
    """(n_boot, N) two-stage bootstrap weights of N items in ``groups`` (group label of
    each item): groups are drawn with replacement, then for each drawn copy of a group
    as many items as it has, with replacement, from that group."""
    g = np.asarray(groups)
    if g.ndim != 1 or g.size == 0:
        raise DataError("bootstrap of an empty sample")
    if n_boot < 1:
        raise DataError(f"n_boot must be >= 1, got {n_boot}")
    rng = np.random.default_rng(seed)
    labels, inverse = np.unique(g, return_inverse=True)
    n_groups = labels.size
    members = [np.flatnonzero(inverse == k) for k in range(n_groups)]
    copies = rng.multinomial(n_groups, np.full(n_groups, 1.0 / n_groups), size=n_boot)
    w = np.zeros((n_boot, g.size))
    for k, idx in enumerate(members):
        n_k = idx.size
        for b in np.flatnonzero(copies[:, k]):
            w[b, idx] = rng.multinomial(int(copies[b, k]) * n_k, np.full(n_k, 1.0 / n_k))
    return w


def _interval(point: float, draws: NDArray[np.float64]) -> Interval:
    """The percentile interval of the finite ``draws``; the others (a draw whose
    denominator is 0) are left out and counted, and logged when there are any."""
    finite = np.isfinite(draws)
    d = draws[finite]
    dropped = int(draws.size - d.size)
    if dropped:
        log.warning("bootstrap: %d of %d draws undefined (zero denominator), left out",
                    dropped, draws.size)
    if d.size == 0:
        return Interval(point, float("nan"), float("nan"), dropped)
    a = (1.0 - CONFIDENCE) / 2.0
    lo, hi = np.quantile(d, [a, 1.0 - a])
    return Interval(point, float(lo), float(hi), dropped)


def ratio_interval(
    num: NDArray[np.float64], den: NDArray[np.float64], weights: NDArray[np.float64]
) -> Interval:
    """``sum(num) / sum(den)`` with its interval over the bootstrap ``weights``."""
    point = float(num.sum() / den.sum()) if den.sum() != 0 else float("nan")
    with np.errstate(divide="ignore", invalid="ignore"):
        draws = (weights @ num) / (weights @ den)
    return _interval(point, draws)


def mean_interval(values: NDArray[np.float64], weights: NDArray[np.float64]) -> Interval:
    """The mean of ``values`` with its interval."""
    return ratio_interval(values, np.ones_like(values), weights)


def ratio_difference_interval(
    num_a: NDArray[np.float64], num_b: NDArray[np.float64], den: NDArray[np.float64],
    weights: NDArray[np.float64],
) -> Interval:
    """``(sum(num_a) - sum(num_b)) / sum(den)``, paired (same draws), with its interval:
    the difference of two normalised scores that share their denominator."""
    return ratio_interval(num_a - num_b, den, weights)
