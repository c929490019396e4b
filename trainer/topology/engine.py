"""The exact, fast Betti-number engine: beta0 and beta1 of Vietoris-Rips complexes at a
small set of radii.

Why it is exact. beta0 counts the components of the graph of edges <= r (union-find).
beta1 of the flag complex at r only needs its edges and triangles (H1 of a complex
depends on its 2-skeleton): ``beta1 = #edges - #vertices + beta0 - rank(boundary_2)``
over GF(2), the field ripser uses by default. The rank is found by Gaussian elimination,
organised so that almost every step is a union-find operation:

* The edges of a spanning forest are zero in H1 (the quotient by a contractible forest).
  Every other edge starts as its own class ("alive").
* A triangle's row is the sum of the classes of its three edges; equal classes cancel
  and the zero class drops out. A row that reduces to one class kills it (class := 0);
  a row of two classes identifies them (one union). Each is one pivot of an exact
  elimination over GF(2); the number of alive classes drops by one.
* Rows of three classes are kept aside and re-reduced; whatever is left at the end goes
  to a plain sparse GF(2) elimination (:mod:`trainer.topology.gf2`).
* beta1 = (alive classes) - rank(leftover rows).

Which rows must be looked at: a triangle all of whose edges are in the zero class is a
sum of rows already used, so it can be skipped. The edges are taken in Z-order of their
lower vertex (whose neighbourhood is marked once); an edge still outside the zero class
visits its triangles until it joins the zero class, and every triangle is visited from at
most one edge (sound: a triangle no edge visits has all three edges in the zero class).
The radii are nested, so the state carries from one radius to the next: only the new
edges and triangles are added (a triangle of a smaller radius was used, or was all zero,
then). ``fresh`` computes each radius from scratch instead (a cross-check).

The result is independent of the processing order; only the speed depends on it. The
reference (:mod:`trainer.topology.reference`) checks it against ripser.py.
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from trainer.topology.edges import (
    DEFAULT_RADII_M,
    EdgeSet,
    as_points,
    build_edges,
    check_radii,
)
from trainer.topology.gf2 import gf2_rank_rows3
from trainer.topology.result import BettiNumbers
from trainer.topology.union_find import components_per_level, find


@numba.njit(cache=True, inline="always")
def _apply_row(
    cls: NDArray[np.int32], e0: int, e1: int, e2: int, zero: int
) -> tuple[int, int, int, int]:
    """Reduce the row {e0, e1, e2} modulo the classes; apply it if it has <= 2 classes.

    Returns (number of classes, x, y, z) with the reduced classes (``zero`` where gone).
    """
    x = find(cls, e0)
    y = find(cls, e1)
    z = find(cls, e2)
    if x == y:
        x = zero
        y = zero
    if x == z:
        x = zero
        z = zero
    if y == z:
        y = zero
        z = zero
    k = 0
    u = zero
    v = zero
    if x != zero:
        u = x
        k += 1
    if y != zero:
        if k == 0:
            u = y
        else:
            v = y
        k += 1
    if z != zero:
        if k == 0:
            u = z
        elif k == 1:
            v = z
        k += 1
    if k == 1:
        cls[u] = zero
    elif k == 2:
        cls[u] = v
    return k, x, y, z


@numba.njit(cache=True, nogil=True)
def _betti_kernel(  # noqa: PLR0917 (compiled kernel, positional arguments)
    n: int,
    lo: NDArray[np.int32],
    hi: NDArray[np.int32],
    starts: NDArray[np.int64],
    n_levels: int,
    fresh: bool,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    n_edges = lo.shape[0]
    zero = n_edges
    # upper adjacency: the edges of level l whose lower vertex is a, by (level, a)
    ucount = np.zeros(n_levels * n + 1, np.int64)
    for lv in range(n_levels):
        for e in range(starts[lv * n], starts[(lv + 1) * n]):
            ucount[lv * n + lo[e] + 1] += 1
    ustarts = np.cumsum(ucount)
    ufill = ustarts[:-1].copy()
    ueid = np.empty(n_edges, np.int32)
    for lv in range(n_levels):
        for e in range(starts[lv * n], starts[(lv + 1) * n]):
            key = lv * n + lo[e]
            ueid[ufill[key]] = e
            ufill[key] += 1

    vpar = np.arange(n).astype(np.int32)
    ncomp = n
    cls = np.arange(n_edges + 1).astype(np.int32)
    stamp = np.full(n, -1, np.int64)
    meid = np.empty(n, np.int32)
    cur = 0
    handled = np.full(n_edges, -1, np.int16)
    left = np.empty((1024, 3), np.int32)
    n_left = 0
    bl = np.empty(max(n_edges, 1), np.int32)
    bsorted = np.empty(max(n_edges, 1), np.int32)
    gcount = np.zeros(n + 1, np.int64)
    beta0 = np.empty(n_levels, np.int64)
    beta1 = np.empty(n_levels, np.int64)

    for i in range(n_levels):
        base = i * n
        e_end = starts[base + n]
        # fresh: this radius from scratch (no classes inherited from the smaller radii)
        first_level = 0 if fresh else i
        first_new = starts[first_level * n]
        if fresh:
            for v in range(n):
                vpar[v] = v
            ncomp = n
            for e in range(n_edges + 1):
                cls[e] = e
            n_left = 0
        # spanning forest: the first edge joining two components is zero in H1
        for b in range(n):
            for j in range(first_level, i + 1):
                for e in range(starts[j * n + b], starts[j * n + b + 1]):
                    ra = find(vpar, lo[e])
                    rb = find(vpar, hi[e])
                    if ra != rb:
                        vpar[ra] = rb
                        ncomp -= 1
                        cls[e] = zero

        # every triangle with an edge outside the zero class, once, grouped by lower vertex
        nb = 0
        for e in range(e_end):
            if find(cls, e) != zero:
                bl[nb] = e
                nb += 1
        # group by lower vertex (counting sort)
        for k in range(n + 1):
            gcount[k] = 0
        for k in range(nb):
            gcount[lo[bl[k]] + 1] += 1
        for k in range(n):
            gcount[k + 1] += gcount[k]
        for k in range(nb):
            a = lo[bl[k]]
            bsorted[gcount[a]] = bl[k]
            gcount[a] += 1
        k0 = 0
        while k0 < nb:
            a = lo[bsorted[k0]]
            k1 = k0
            while k1 < nb and lo[bsorted[k1]] == a:
                k1 += 1
            cur += 1
            for j in range(i + 1):
                for f in range(starts[j * n + a], starts[j * n + a + 1]):
                    stamp[lo[f]] = cur
                    meid[lo[f]] = f
                for p in range(ustarts[j * n + a], ustarts[j * n + a + 1]):
                    f = ueid[p]
                    stamp[hi[f]] = cur
                    meid[hi[f]] = f
            for kk in range(k0, k1):
                e = bsorted[kk]
                if find(cls, e) == zero:
                    continue
                b = hi[e]
                complete = True
                j = 0
                while complete and j <= i:
                    for side in range(2):
                        lo_p = starts[j * n + b] if side == 0 else ustarts[j * n + b]
                        hi_p = starts[j * n + b + 1] if side == 0 else ustarts[j * n + b + 1]
                        for p in range(lo_p, hi_p):
                            f2 = p if side == 0 else ueid[p]
                            w = lo[f2] if side == 0 else hi[f2]
                            if stamp[w] != cur:
                                continue
                            f1 = meid[w]
                            if e < first_new and f1 < first_new and f2 < first_new:
                                continue
                            if handled[f1] == i or handled[f2] == i:
                                continue  # visited from another edge already
                            k, x, y, z = _apply_row(cls, e, f1, f2, zero)
                            if k == 3:
                                if n_left == left.shape[0]:
                                    grown = np.empty((2 * n_left, 3), np.int32)
                                    grown[:n_left] = left
                                    left = grown
                                left[n_left, 0] = x
                                left[n_left, 1] = y
                                left[n_left, 2] = z
                                n_left += 1
                            elif find(cls, e) == zero:
                                complete = False
                                break
                        if not complete:
                            break
                    j += 1
                if complete:
                    handled[e] = i
            k0 = k1

        # re-reduce the rows of three classes until nothing changes
        changed = True
        while changed:
            changed = False
            m = 0
            for r in range(n_left):
                k, x, y, z = _apply_row(cls, left[r, 0], left[r, 1], left[r, 2], zero)
                if k == 3:
                    left[m, 0] = x
                    left[m, 1] = y
                    left[m, 2] = z
                    m += 1
                elif k > 0:
                    changed = True
            n_left = m

        alive = 0
        for e in range(e_end):
            if cls[e] == e:
                alive += 1
        beta0[i] = ncomp
        beta1[i] = alive - gf2_rank_rows3(left, n_left)
    return beta0, beta1


def _prepare(points_m: ArrayLike, radii_m: Sequence[float]) -> tuple[
    NDArray[np.float64], tuple[float, ...]
]:
    return as_points(points_m), check_radii(radii_m)


def compute_betti(
    points_m: ArrayLike, radii_m: Sequence[float] = DEFAULT_RADII_M
) -> BettiNumbers:
    """beta0 and beta1 of the Vietoris-Rips complex of ``points_m`` at each radius.

    ``points_m``: (N, 3) coordinates in metres (any real dtype; evaluated in float64).
    ``radii_m``: strictly increasing radii. An edge is in the complex at r when its length
    is <= r. Raises :class:`~trainer.topology.edges.InvalidCloudError` (a
    :class:`~trainer.errors.DataError`) for a wrongly shaped or non-finite cloud and
    :class:`~trainer.errors.ConfigError` for bad radii.
    """
    return _compute(points_m, radii_m, per_radius=False)


def compute_betti_per_radius(
    points_m: ArrayLike, radii_m: Sequence[float] = DEFAULT_RADII_M
) -> BettiNumbers:
    """The same numbers, each radius computed from scratch (a cross-check of the
    incremental elimination of :func:`compute_betti`; slower)."""
    return _compute(points_m, radii_m, per_radius=True)


def _compute(points_m: ArrayLike, radii_m: Sequence[float], *, per_radius: bool) -> BettiNumbers:
    """Shared body of :func:`compute_betti` (incremental over the radii) and
    :func:`compute_betti_per_radius` (each radius from scratch)."""
    pts, radii = _prepare(points_m, radii_m)
    n = int(pts.shape[0])
    if n == 0:
        zeros = tuple(0 for _ in radii)
        return BettiNumbers(radii_m=radii, beta0=zeros, beta1=zeros, n_points=0)
    edges = build_edges(pts, radii)
    b0, b1 = _betti_kernel(n, edges.lo, edges.hi, edges.starts, len(radii), per_radius)
    return BettiNumbers(
        radii_m=radii,
        beta0=tuple(int(v) for v in b0),
        beta1=tuple(int(v) for v in b1),
        n_points=n,
    )


def compute_beta0(points_m: ArrayLike, radii_m: Sequence[float] = DEFAULT_RADII_M) -> tuple[
    int, ...
]:
    """beta0 alone (connected components per radius): a union-find over the edges."""
    pts, radii = _prepare(points_m, radii_m)
    n = int(pts.shape[0])
    if n == 0:
        return tuple(0 for _ in radii)
    edges = build_edges(pts, radii)
    return tuple(int(v) for v in components_per_level(n, edges.lo, edges.hi, _level_ends(edges)))


def _level_ends(edges: EdgeSet) -> NDArray[np.int64]:
    n = edges.n_points
    return np.asarray([edges.starts[(lv + 1) * n] for lv in range(len(edges.radii_m))], np.int64)
