"""The reference computation: ripser.py on a sparse distance matrix (float64), with the
project's tie convention made exact.

ripser.py stores filtration values as float32, so a length within float32 rounding of a
radius could land on the wrong side of it. The reference therefore gives ripser the
*level* of each edge (1 + index of the smallest radius >= its float64 length, exactly
representable) and reads ``beta_k(r_i)`` as the number of bars with
``birth <= i + 1 < death`` (vertices are born at 0). The complexes at the radii, and so
the Betti numbers there, are exactly those of the stated convention; ripser's own
persistence algorithm does the rest. :func:`ripser_betti_raw` is the plain
"lengths as filtration" call, equal to the above whenever no length ties a radius.

Never give ripser.py a dense point array: it would build the full N x N matrix.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import coo_matrix

from trainer.topology.edges import (
    DEFAULT_RADII_M,
    as_points,
    candidate_pairs,
    check_radii,
    edge_lengths,
    edge_levels,
)
from trainer.topology.result import BettiNumbers


def _count_bars(dgm: NDArray[np.float64], t: float) -> int:
    if dgm.size == 0:
        return 0
    return int(((dgm[:, 0] <= t) & (t < dgm[:, 1])).sum())


def _sparse_matrix(
    pts: NDArray[np.float64], radii: tuple[float, ...], snapped: bool
) -> coo_matrix:
    n = pts.shape[0]
    pairs = candidate_pairs(pts, radii[-1])
    d = edge_lengths(pts, pairs[:, 0], pairs[:, 1])
    lv = edge_levels(d, radii)
    keep = lv < len(radii)
    values = (lv[keep] + 1).astype(np.float64) if snapped else d[keep]
    return coo_matrix((values, (pairs[keep, 0], pairs[keep, 1])), shape=(n, n))


def ripser_betti(
    points_m: ArrayLike, radii_m: Sequence[float] = DEFAULT_RADII_M
) -> BettiNumbers:
    """Betti numbers by ripser.py (sparse, level-snapped filtration: exact ties)."""
    import ripser

    pts = as_points(points_m)
    radii = check_radii(radii_m)
    n = int(pts.shape[0])
    if n == 0:
        zeros = tuple(0 for _ in radii)
        return BettiNumbers(radii_m=radii, beta0=zeros, beta1=zeros, n_points=0)
    dm = _sparse_matrix(pts, radii, snapped=True).tocsr()
    dgms = ripser.ripser(dm, distance_matrix=True, maxdim=1, thresh=len(radii) + 0.5)["dgms"]
    b0 = tuple(_count_bars(dgms[0], i + 1.0) for i in range(len(radii)))
    b1 = tuple(_count_bars(dgms[1], i + 1.0) for i in range(len(radii)))
    return BettiNumbers(radii_m=radii, beta0=b0, beta1=b1, n_points=n)


def ripser_betti_raw(
    points_m: ArrayLike, radii_m: Sequence[float] = DEFAULT_RADII_M
) -> BettiNumbers:
    """ripser.py on the float64 lengths themselves, bars read at the radii.

    What a user of ripser.py would write; agrees with :func:`ripser_betti` unless a length
    is within float32 rounding of a radius. Also the timing baseline of the benchmark.
    """
    import ripser

    pts = as_points(points_m)
    radii = check_radii(radii_m)
    n = int(pts.shape[0])
    if n == 0:
        zeros = tuple(0 for _ in radii)
        return BettiNumbers(radii_m=radii, beta0=zeros, beta1=zeros, n_points=0)
    dm = _sparse_matrix(pts, radii, snapped=False).tocsr()
    dgms = ripser.ripser(dm, distance_matrix=True, maxdim=1, thresh=radii[-1])["dgms"]
    b0 = tuple(_count_bars(dgms[0], r) for r in radii)
    b1 = tuple(_count_bars(dgms[1], r) for r in radii)
    return BettiNumbers(radii_m=radii, beta0=b0, beta1=b1, n_points=n)
