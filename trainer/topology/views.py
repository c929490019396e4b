"""Unions of two prepared views: the edges of A u B from A's and B's own edges plus the
pairs between them.

A hash table evaluates every pair of an object's 200 views, so each view takes part in
199 unions. :func:`prepare_view` enumerates a view's own edges once, on a grid whose
cells are fixed by an origin shared by all views of the object (so the cells of A, B and
A u B coincide). :func:`union_edges` then only searches the pairs between the two views
and relabels the rest: the union's points are the merge of the two views' Z-order
sequences (A first within a cell) and its edge set is exactly the one
:func:`~trainer.topology.edges.build_edges` finds for the concatenated cloud (the same
squared lengths, the same thresholds), bucketed the same way; only the order of the
points and of the edges within a bucket may differ, which the Betti numbers do not
depend on.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from trainer.errors import ConfigError, DataError
from trainer.topology.edges import EdgeSet, as_points, check_radii
from trainer.topology.engine import betti_of_edges
from trainer.topology.grid import (
    CELL_SLACK,
    MAX_CELLS_PER_AXIS,
    _morton_key,
    append_candidates,
    cells_from_origin,
    find_cell,
    finish_buckets,
    make_room,
    shortest_to_front,
    sorted_grid_edges,
    squared_thresholds,
)
from trainer.topology.result import BettiNumbers

_MAX_EDGES = 2**31 - 2

# every offset of a cell's 3 x 3 x 3 block (the pairs between two views are searched in
# all of them: either endpoint can be the higher one)
_BLOCK = np.array(
    [(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)],
    dtype=np.int64,
)


@dataclass(frozen=True)
class ViewEdges:
    """One view, ready for unions: its points sorted along the Z-order curve of the shared
    grid (cells of ``cell_m`` from ``origin_m``) and its own edges within the radii.

    ``x, y, z``: the sorted coordinates (m); ``cell_start``/``cell_keys``/``cell_q``:
    the occupied cells (CSR over the sorted points, ascending Z-order key, integer cell
    coordinates); ``lo``/``starts``/``order``: the view's own edges over the sorted points
    as in :class:`EdgeSet` (``order[k]`` is the input index of sorted point k), without
    the per-edge higher vertex, which the buckets imply (:meth:`edge_set` restores it).
    """

    radii_m: tuple[float, ...]
    origin_m: tuple[float, float, float]
    cell_m: float
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    z: NDArray[np.float64]
    cell_start: NDArray[np.int64]
    cell_keys: NDArray[np.uint64]
    cell_q: NDArray[np.int64]
    lo: NDArray[np.int32]
    starts: NDArray[np.int64]
    order: NDArray[np.intp]

    @property
    def n_points(self) -> int:
        return int(self.x.shape[0])

    @property
    def nbytes(self) -> int:
        """Memory held (bytes), for caches."""
        arrays = (self.x, self.y, self.z, self.cell_start, self.cell_keys, self.cell_q,
                  self.lo, self.starts, self.order)
        return int(sum(a.nbytes for a in arrays))

    def edge_set(self) -> EdgeSet:
        """The view's own edges as a full :class:`EdgeSet`."""
        n = self.n_points
        buckets = np.tile(np.arange(n, dtype=np.int32), len(self.radii_m))
        hi = np.repeat(buckets, np.diff(self.starts)).astype(np.int32)
        return EdgeSet(n_points=n, radii_m=self.radii_m, lo=self.lo, hi=hi,
                       starts=self.starts, order=self.order)


def shared_origin(clouds: Sequence[ArrayLike]) -> tuple[float, float, float]:
    """The minimum corner over all ``clouds`` (metres): a grid origin they can share."""
    lows = [as_points(c).min(axis=0) for c in clouds if np.asarray(c).shape[0] > 0]
    if not lows:
        return (0.0, 0.0, 0.0)
    low = np.min(np.stack(lows), axis=0)
    return (float(low[0]), float(low[1]), float(low[2]))


def prepare_view(
    points_m: ArrayLike, radii_m: Sequence[float], origin_m: tuple[float, float, float]
) -> ViewEdges:
    """Sort one view along the shared grid and enumerate its own edges.

    ``origin_m`` must be at or below every point on each axis (:func:`shared_origin` of
    all the views that will be joined). Raises
    :class:`~trainer.topology.edges.InvalidCloudError` for a bad cloud,
    :class:`~trainer.errors.ConfigError` for bad radii, and
    :class:`~trainer.errors.DataError` when a point lies below the origin or the cloud
    spans too many cells for the grid.
    """
    pts = as_points(points_m)
    radii = check_radii(radii_m)
    origin = np.asarray(origin_m, dtype=np.float64)
    if origin.shape != (3,) or not np.isfinite(origin).all():
        raise ConfigError(f"grid origin must be 3 finite numbers (m), got {origin_m!r}")
    cell = radii[-1] * (1.0 + CELL_SLACK)
    q, status = cells_from_origin(pts, origin, cell)
    if status < 0:
        raise DataError(
            f"a point of the view lies below the grid origin {tuple(origin_m)} m "
            f"(cloud minimum {tuple(pts.min(axis=0).tolist())})"
        )
    if status > 0:
        raise DataError(
            f"the view spans more than {MAX_CELLS_PER_AXIS} cells of {cell} m from the "
            f"origin {tuple(origin_m)}: too large for the shared grid"
        )
    g = sorted_grid_edges(pts, q, radii, _MAX_EDGES)
    return ViewEdges(radii_m=radii, origin_m=(float(origin[0]), float(origin[1]),
                     float(origin[2])), cell_m=cell, x=g.x, y=g.y, z=g.z,
                     cell_start=g.cell_start, cell_keys=g.cell_keys, cell_q=g.cell_q,
                     lo=g.lo, starts=g.starts, order=g.order)


@numba.njit(cache=True, nogil=True)
def _cells_around(
    cq_from: NDArray[np.int64], keys_from: NDArray[np.uint64], keys_to: NDArray[np.uint64],
    block: NDArray[np.int64], keep_equal: bool,
) -> NDArray[np.int64]:
    """``out[c, t]``: the cell of the other view at offset ``block[t]`` from cell c of this
    one when all its points precede c's in the union (a smaller key; the same cell only
    when ``keep_equal``, i.e. the other view is A), else -1. Binary search in the other
    view's ascending keys."""
    n_from = cq_from.shape[0]
    out = np.full((n_from, block.shape[0]), -1, np.int64)
    for c in range(n_from):
        for t in range(block.shape[0]):
            qx = cq_from[c, 0] + block[t, 0]
            qy = cq_from[c, 1] + block[t, 1]
            qz = cq_from[c, 2] + block[t, 2]
            if min(qx, qy, qz) < 0 or max(qx, qy, qz) >= MAX_CELLS_PER_AXIS:
                continue
            key = _morton_key(qx, qy, qz)
            if key > keys_from[c] or (key == keys_from[c] and not keep_equal):
                continue  # its points follow c's in the union: they find c's, not v.v.
            out[c, t] = find_cell(keys_to, key)
    return out


@numba.njit(cache=True, nogil=True)
def _merge_points(
    start_a: NDArray[np.int64], keys_a: NDArray[np.uint64],
    start_b: NDArray[np.int64], keys_b: NDArray[np.uint64],
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The union's order: cell by cell in ascending key, A's points of a cell before B's.
    Returns (map_a, map_b): the union index of each sorted point of A and of B."""
    na = start_a[-1]
    nb = start_b[-1]
    map_a = np.empty(na, np.int64)
    map_b = np.empty(nb, np.int64)
    ca = 0
    cb = 0
    v = 0
    n_ca = keys_a.shape[0]
    n_cb = keys_b.shape[0]
    while ca < n_ca or cb < n_cb:
        take_a = cb >= n_cb or (ca < n_ca and keys_a[ca] <= keys_b[cb])
        take_b = ca >= n_ca or (cb < n_cb and keys_b[cb] <= keys_a[ca])
        if take_a:
            for i in range(start_a[ca], start_a[ca + 1]):
                map_a[i] = v
                v += 1
            ca += 1
        if take_b:
            for j in range(start_b[cb], start_b[cb + 1]):
                map_b[j] = v
                v += 1
            cb += 1
    return map_a, map_b


@numba.njit(cache=True, nogil=True)
def _cross_need(cell_start_to: NDArray[np.int64], around: NDArray[np.int64]) -> NDArray[np.int64]:
    """Per cell of this view: the other view's points in its 3 x 3 x 3 block."""
    out = np.zeros(around.shape[0], np.int64)
    for c in range(around.shape[0]):
        for t in range(around.shape[1]):
            c2 = around[c, t]
            if c2 >= 0:
                out[c] += cell_start_to[c2 + 1] - cell_start_to[c2]
    return out


@numba.njit(cache=True, nogil=True)
def _emit_cell(  # noqa: PLR0917 (compiled helper, positional arguments)
    i0: int, i1: int, cell: int,
    ox: NDArray[np.float64], oy: NDArray[np.float64], oz: NDArray[np.float64],
    olo: NDArray[np.int32], ost: NDArray[np.int64], omap: NDArray[np.int64],
    px: NDArray[np.float64], py: NDArray[np.float64], pz: NDArray[np.float64],
    ps: NDArray[np.int64], pmap: NDArray[np.int64], around: NDArray[np.int64],
    thresholds: NDArray[np.float64], buf: NDArray[np.int32], cap: int,
    fill: NDArray[np.int64], starts: NDArray[np.int64], n: int,
    near_w: NDArray[np.int32], near_d2: NDArray[np.float64],
    best_d2: NDArray[np.float64], best_p: NDArray[np.int64],
) -> None:
    """The buckets of the points ``i0 .. i1`` of one view's cell ``cell`` (in the union's
    order, which keeps the view's own): each point's own lower neighbours (its view's
    bucket, relabelled by ``omap``) and then its lower neighbours in the other view
    (``p*``), searched in the cells ``around[cell]``, the shortest of each bucket first.
    ``buf`` must have room for all of them (:func:`~trainer.topology.grid.make_room`).

    One call per cell, with the arrays of the view the cell belongs to: choosing the view
    per point instead (array variables reassigned in the loop) made numba count their
    references on every point: 25-30 % of the union's build time."""
    n_levels = thresholds.shape[0]
    t_max = thresholds[n_levels - 1]
    no = ox.shape[0]
    for i in range(i0, i1):
        v = omap[i]
        vx = ox[i]
        vy = oy[i]
        vz = oz[i]
        for lv in range(n_levels):
            starts[lv * n + v] = fill[lv]
            best_d2[lv] = np.inf
            best_p[lv] = fill[lv]
            p0 = ost[lv * no + i]
            p1 = ost[lv * no + i + 1]
            if p1 > p0:  # the view's own bucket, its shortest edge first
                u = olo[p0]
                dx = ox[u] - vx
                dy = oy[u] - vy
                dz = oz[u] - vz
                best_d2[lv] = (dx * dx + dy * dy) + dz * dz
                base = lv * cap + fill[lv]
                for p in range(p0, p1):
                    buf[base + p - p0] = omap[olo[p]]
                fill[lv] += p1 - p0
        for t in range(around.shape[1]):
            c2 = around[cell, t]
            if c2 < 0:
                continue
            m = 0  # branch-free compaction of the candidates within t_max
            for kk in range(ps[c2], ps[c2 + 1]):
                dx = px[kk] - vx
                dy = py[kk] - vy
                dz = pz[kk] - vz
                d2 = (dx * dx + dy * dy) + dz * dz
                near_w[m] = pmap[kk]  # (below v in the union: see _cells_around)
                near_d2[m] = d2
                m += d2 <= t_max
            append_candidates(buf, cap, fill, near_w, near_d2, m, thresholds, best_d2, best_p)
        shortest_to_front(buf, cap, starts, n, v, best_p)


@numba.njit(cache=True, inline="always")
def _cell_need(  # noqa: PLR0917 (compiled helper, positional arguments)
    i0: int, i1: int, ost: NDArray[np.int64], no: int, n_levels: int, cross: int
) -> int:
    """Entries the points ``i0 .. i1`` of a cell can add: their own buckets at every level
    and, each, the other view's points in the cell's block."""
    need = (i1 - i0) * cross
    for lv in range(n_levels):
        need += ost[lv * no + i1] - ost[lv * no + i0]
    return need


@numba.njit(cache=True, nogil=True)
def _union_sweep(  # noqa: PLR0917 (compiled kernel, positional arguments)
    xa: NDArray[np.float64], ya: NDArray[np.float64], za: NDArray[np.float64],
    sa: NDArray[np.int64], ka: NDArray[np.uint64], loa: NDArray[np.int32],
    sta: NDArray[np.int64], map_a: NDArray[np.int64], around_a: NDArray[np.int64],
    xb: NDArray[np.float64], yb: NDArray[np.float64], zb: NDArray[np.float64],
    sb: NDArray[np.int64], kb: NDArray[np.uint64], lob: NDArray[np.int32],
    stb: NDArray[np.int64], map_b: NDArray[np.int64], around_b: NDArray[np.int64],
    thresholds: NDArray[np.float64], max_edges: int,
) -> tuple[NDArray[np.int32], NDArray[np.int32], NDArray[np.int64], int]:
    """The union's buckets, cell by cell in the union's order (ascending key, A's points
    of a cell before B's, as :func:`_merge_points`): per point its own lower neighbours
    and then its lower neighbours in the other view (:func:`_emit_cell`). ``around_a``:
    for each cell of A, B's cells in its block (``around_b`` the converse). Returns
    (lo, hi, starts, n_edges) as :func:`~trainer.topology.grid._grid_edges`."""
    na = xa.shape[0]
    nb = xb.shape[0]
    n = na + nb
    n_levels = thresholds.shape[0]
    need_a = _cross_need(sb, around_a)
    need_b = _cross_need(sa, around_b)
    widest = 1
    for c in range(need_a.shape[0]):
        widest = max(widest, need_a[c])
    for c in range(need_b.shape[0]):
        widest = max(widest, need_b[c])
    cap = 1024
    for lv in range(n_levels):
        own = (sta[(lv + 1) * na] - sta[lv * na]) + (stb[(lv + 1) * nb] - stb[lv * nb])
        cap = max(cap, own + own // 2)
    buf = np.empty(n_levels * cap, np.int32)
    fill = np.zeros(n_levels, np.int64)
    starts = np.zeros(n_levels * n + 1, np.int64)
    near_w = np.empty(widest, np.int32)
    near_d2 = np.empty(widest, np.float64)
    best_d2 = np.empty(n_levels, np.float64)
    best_p = np.empty(n_levels, np.int64)
    n_ca = ka.shape[0]
    n_cb = kb.shape[0]
    ca = 0
    cb = 0
    while ca < n_ca or cb < n_cb:
        take_a = cb >= n_cb or (ca < n_ca and ka[ca] <= kb[cb])
        take_b = ca >= n_ca or (cb < n_cb and kb[cb] <= ka[ca])
        if take_a:
            need = _cell_need(sa[ca], sa[ca + 1], sta, na, n_levels, need_a[ca])
            buf, cap, total = make_room(buf, cap, fill, need)  # (once per cell)
            if total > max_edges:
                return np.empty(0, np.int32), np.empty(0, np.int32), starts, total
            _emit_cell(sa[ca], sa[ca + 1], ca, xa, ya, za, loa, sta, map_a,
                       xb, yb, zb, sb, map_b, around_a, thresholds, buf, cap, fill, starts,
                       n, near_w, near_d2, best_d2, best_p)
            ca += 1
        if take_b:
            need = _cell_need(sb[cb], sb[cb + 1], stb, nb, n_levels, need_b[cb])
            buf, cap, total = make_room(buf, cap, fill, need)
            if total > max_edges:
                return np.empty(0, np.int32), np.empty(0, np.int32), starts, total
            _emit_cell(sb[cb], sb[cb + 1], cb, xb, yb, zb, lob, stb, map_b,
                       xa, ya, za, sa, map_a, around_b, thresholds, buf, cap, fill, starts,
                       n, near_w, near_d2, best_d2, best_p)
            cb += 1
    return finish_buckets(buf, cap, fill, starts, n, max_edges)


def union_edges(a: ViewEdges, b: ViewEdges) -> EdgeSet:
    """The edges of the union of two prepared views (A's points first in ``order``: point
    k of the result is point ``order[k]`` of ``concatenate([cloud_a, cloud_b])``).

    Raises :class:`~trainer.errors.ConfigError` when the views were prepared with other
    radii or another grid, :class:`~trainer.errors.DataError` beyond 2**31 - 2 edges."""
    if a.radii_m != b.radii_m or a.origin_m != b.origin_m or a.cell_m != b.cell_m:
        raise ConfigError(
            f"views prepared differently cannot be joined: radii {a.radii_m} / {b.radii_m}, "
            f"origin {a.origin_m} / {b.origin_m}"
        )
    radii = a.radii_m
    map_a, map_b = _merge_points(a.cell_start, a.cell_keys, b.cell_start, b.cell_keys)
    around_a = _cells_around(a.cell_q, a.cell_keys, b.cell_keys, _BLOCK, False)
    around_b = _cells_around(b.cell_q, b.cell_keys, a.cell_keys, _BLOCK, True)
    lo, hi, starts, n_edges = _union_sweep(
        a.x, a.y, a.z, a.cell_start, a.cell_keys, a.lo, a.starts, map_a, around_a,
        b.x, b.y, b.z, b.cell_start, b.cell_keys, b.lo, b.starts, map_b, around_b,
        squared_thresholds(radii), _MAX_EDGES,
    )
    n = a.n_points + b.n_points
    if n_edges > _MAX_EDGES:
        raise DataError(f"union of {n} points has more than {_MAX_EDGES} pairs within "
                        f"{radii[-1]} m: too dense for the engine (voxel-filter it first)")
    order = np.empty(n, dtype=np.intp)
    order[map_a] = a.order
    order[map_b] = b.order + a.n_points
    return EdgeSet(n_points=n, radii_m=radii, lo=lo, hi=hi, starts=starts, order=order)


def union_betti(a: ViewEdges, b: ViewEdges) -> BettiNumbers:
    """Betti numbers of the union of two prepared views: equal to
    :func:`~trainer.topology.engine.compute_betti` of ``concatenate([cloud_a, cloud_b])``
    at the views' radii (a view with itself: pass the same object twice for the doubled
    cloud, or use :func:`view_betti` for the view alone)."""
    return betti_of_edges(union_edges(a, b))


def view_betti(a: ViewEdges) -> BettiNumbers:
    """Betti numbers of one prepared view (its own edges)."""
    return betti_of_edges(a.edge_set())
