"""All pairs within the largest radius by a uniform grid (faster than a KD-tree here).

Cells are cubes slightly larger than the largest radius, so every pair within it lies
in the same or in adjacent cells. The points are sorted along a Z-order curve of the
cells (the engine's processing order), so a cell's points are contiguous. One sweep over
the points b, each against the lower points a of its partner cells (:func:`_partner_cells`),
computes each candidate's squared length once (the one definition of
:mod:`trainer.topology.edges`, compared against :func:`squared_thresholds`) and appends
the edge to its (level, b) bucket: buckets fill in order, so no counting pass is needed.
The within-bucket order is that of a sweep over cells and their 13 forward offsets.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np
from numpy.typing import NDArray

from trainer.errors import DataError

# Cells exceed the largest radius by this (relative) margin: far above the rounding of
# the cell coordinates (< 1e-9 for up to 2**21 cells per axis).
CELL_SLACK = 1e-6
MAX_CELLS_PER_AXIS = 2**21

_FORWARD = np.array(
    [
        (dx, dy, dz)
        for dx in (-1, 0, 1)
        for dy in (-1, 0, 1)
        for dz in (-1, 0, 1)
        if (dx, dy, dz) > (0, 0, 0)
    ],
    dtype=np.int64,
)


def morton_keys(q: NDArray[np.int64]) -> NDArray[np.uint64]:
    """Z-order keys of integer cell coordinates (each < 2**21)."""
    key = np.zeros(q.shape[0], dtype=np.uint64)
    for axis in range(3):
        v = q[:, axis].astype(np.uint64)
        v = (v | (v << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
        v = (v | (v << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
        v = (v | (v << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
        v = (v | (v << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
        v = (v | (v << np.uint64(2))) & np.uint64(0x1249249249249249)
        key |= v << np.uint64(axis)
    return key


@numba.njit(cache=True, nogil=True)
def cells_from_origin(
    points: NDArray[np.float64], origin: NDArray[np.float64], cell: float
) -> tuple[NDArray[np.int64], int]:
    """``floor((points - origin) / cell)`` as int64; and -1 when a point lies below the
    origin, 1 when a coordinate reaches ``MAX_CELLS_PER_AXIS``, else 0."""
    n = points.shape[0]
    q = np.empty((n, 3), np.int64)
    limit = float(MAX_CELLS_PER_AXIS)
    for k in range(n):
        for axis in range(3):
            v = np.floor((points[k, axis] - origin[axis]) / cell)
            if v < 0.0:
                return q, -1
            if v >= limit:
                return q, 1
            q[k, axis] = np.int64(v)
    return q, 0


@numba.njit(cache=True, nogil=True)
def _cell_coordinates(points: NDArray[np.float64], cell: float) -> tuple[NDArray[np.int64], bool]:
    """``floor((points - points.min(axis=0)) / cell)`` as int64, and whether it fits."""
    lo = np.zeros(3, np.float64)
    if points.shape[0] > 0:
        for axis in range(3):
            lo[axis] = points[0, axis]
            for k in range(1, points.shape[0]):
                lo[axis] = min(lo[axis], points[k, axis])
    q, status = cells_from_origin(points, lo, cell)
    return q, status == 0


def cell_coordinates(points: NDArray[np.float64], r_max: float) -> NDArray[np.int64] | None:
    """Integer cell of each point (cubes of ``r_max * (1 + CELL_SLACK)`` from the
    cloud's minimum corner), or None when the cloud spans too many cells."""
    q, fits = _cell_coordinates(points, r_max * (1.0 + CELL_SLACK))
    return q if fits else None


@numba.njit(cache=True, inline="always")
def _spread(v: np.uint64) -> np.uint64:
    v = (v | (v << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
    v = (v | (v << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
    v = (v | (v << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
    v = (v | (v << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
    return (v | (v << np.uint64(2))) & np.uint64(0x1249249249249249)


@numba.njit(cache=True, inline="always")
def _morton_key(qx: int, qy: int, qz: int) -> np.uint64:
    """The key :func:`morton_keys` gives the cell (qx, qy, qz)."""
    return (_spread(np.uint64(qx)) | (_spread(np.uint64(qy)) << np.uint64(1))) | (
        _spread(np.uint64(qz)) << np.uint64(2)
    )


@numba.njit(cache=True, nogil=True)
def _sorted_cells(
    points: NDArray[np.float64], q: NDArray[np.int64]
) -> tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
           NDArray[np.int64], NDArray[np.uint64], NDArray[np.int64]]:
    """The points sorted stably by the Z-order key of their cell (an LSD radix sort,
    equal to ``argsort(morton_keys(q), kind="stable")``): (order, x, y, z of the sorted
    points, cell_start, each cell's key (ascending) and coordinates)."""
    n = q.shape[0]
    keys = np.empty(n, np.uint64)
    for k in range(n):
        keys[k] = _morton_key(q[k, 0], q[k, 1], q[k, 2])
    order = np.arange(n)
    spare = np.empty(n, np.intp)
    spare_keys = np.empty(n, np.uint64)
    top = np.uint64(0)
    for k in range(n):
        top |= keys[k]
    shift = np.uint64(0)
    while shift < np.uint64(64) and (top >> shift) != np.uint64(0):
        counts = np.zeros(2049, np.int64)
        for k in range(n):
            counts[np.int64((keys[k] >> shift) & np.uint64(2047)) + 1] += 1
        for digit in range(2048):
            counts[digit + 1] += counts[digit]
        for k in range(n):
            d = np.int64((keys[k] >> shift) & np.uint64(2047))
            spare[counts[d]] = order[k]
            spare_keys[counts[d]] = keys[k]
            counts[d] += 1
        order, spare = spare, order
        keys, spare_keys = spare_keys, keys
        shift += np.uint64(11)
    x = np.empty(n, np.float64)
    y = np.empty(n, np.float64)
    z = np.empty(n, np.float64)
    n_cells = 0
    for k in range(n):
        i = order[k]
        x[k] = points[i, 0]
        y[k] = points[i, 1]
        z[k] = points[i, 2]
        n_cells += k == 0 or keys[k] != keys[k - 1]
    cell_start = np.empty(n_cells + 1, np.int64)
    cell_keys = np.empty(n_cells, np.uint64)
    cq = np.empty((n_cells, 3), np.int64)
    c = 0
    for k in range(n):
        if k == 0 or keys[k] != keys[k - 1]:
            cell_start[c] = k
            cell_keys[c] = keys[k]
            for axis in range(3):
                cq[c, axis] = q[order[k], axis]
            c += 1
    cell_start[n_cells] = n
    return order, x, y, z, cell_start, cell_keys, cq


@numba.njit(cache=True, inline="always")
def find_cell(cell_keys: NDArray[np.uint64], key: np.uint64) -> int:
    """The index of ``key`` in the ascending ``cell_keys``, or -1 (binary search)."""
    a = 0
    b = cell_keys.shape[0]
    while a < b:
        mid = (a + b) // 2
        if cell_keys[mid] < key:
            a = mid + 1
        else:
            b = mid
    if a < cell_keys.shape[0] and cell_keys[a] == key:
        return a
    return -1


@numba.njit(cache=True, nogil=True)
def _neighbour_cells(
    cell_keys: NDArray[np.uint64], cq: NDArray[np.int64], forward: NDArray[np.int64]
) -> NDArray[np.int64]:
    """``out[c, t]``: the cell at offset ``forward[t]`` from cell c, or -1 when empty
    (binary search in the cells' ascending Z-order keys)."""
    n_cells = cq.shape[0]
    top = np.zeros(3, np.int64)
    for c in range(n_cells):
        for axis in range(3):
            top[axis] = max(top[axis], cq[c, axis])
    out = np.full((n_cells, forward.shape[0]), -1, np.int64)
    for c in range(n_cells):
        for t in range(forward.shape[0]):
            qx = cq[c, 0] + forward[t, 0]
            qy = cq[c, 1] + forward[t, 1]
            qz = cq[c, 2] + forward[t, 2]
            if min(qx, qy, qz) < 0 or qx > top[0] or qy > top[1] or qz > top[2]:
                continue
            out[c, t] = find_cell(cell_keys, _morton_key(qx, qy, qz))
    return out


@numba.njit(cache=True, nogil=True)
def shortest_edge_first(lo: NDArray[np.int32], ln: NDArray[np.float64],
                        starts: NDArray[np.int64]) -> None:
    """Move the shortest edge of each (level, upper vertex) bucket to its front, in place:
    the preferred spanning-tree edge of that vertex. ``ln`` may hold lengths or squared
    lengths (only their order matters); ``hi`` is constant within a bucket."""
    for bucket in range(starts.shape[0] - 1):
        s = starts[bucket]
        t = starts[bucket + 1]
        if t - s > 1:
            best = s
            for p in range(s + 1, t):
                if ln[p] < ln[best]:
                    best = p
            if best != s:
                lo[s], lo[best] = lo[best], lo[s]
                ln[s], ln[best] = ln[best], ln[s]


def squared_thresholds(radii_m: tuple[float, ...]) -> NDArray[np.float64]:
    """For each radius r the largest double t with ``sqrt(t) <= r``.

    sqrt is correctly rounded and monotone, so ``sqrt(d2) <= r`` exactly when ``d2 <= t``:
    levels are assigned from squared lengths without a square root, bit for bit as
    :func:`~trainer.topology.edges.edge_levels` assigns them from lengths.
    """
    out = np.empty(len(radii_m), dtype=np.float64)
    for k, r in enumerate(radii_m):
        t = np.float64(r) * np.float64(r)
        while np.sqrt(t) > r:
            t = np.nextafter(t, 0.0)
        while np.sqrt(np.nextafter(t, np.inf)) <= r:
            t = np.nextafter(t, np.inf)
        out[k] = t
    return out


@numba.njit(cache=True, nogil=True)
def _partner_cells(neighbours: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """For each cell, the cells holding the lower vertex of its points' edges, in the
    order of a sweep over cells and forward offsets: the lower-numbered cells that have
    it as a forward neighbour (ascending), the cell itself, then its lower-numbered
    forward neighbours (in offset order). CSR: cell c's list is ``plist[pstart[c]:pstart[c+1]]``."""
    n_cells = neighbours.shape[0]
    n_in = np.zeros(n_cells, np.int64)
    n_out = np.zeros(n_cells, np.int64)
    for c in range(n_cells):
        for t in range(neighbours.shape[1]):
            c2 = neighbours[c, t]
            if c2 > c:
                n_in[c2] += 1
            elif c2 >= 0:
                n_out[c] += 1
    pstart = np.empty(n_cells + 1, np.int64)
    pstart[0] = 0
    for c in range(n_cells):
        pstart[c + 1] = pstart[c] + n_in[c] + 1 + n_out[c]
    plist = np.empty(pstart[n_cells], np.int64)
    fill_in = pstart[:-1].copy()
    for c in range(n_cells):
        f = pstart[c] + n_in[c]
        plist[f] = c
        f += 1
        for t in range(neighbours.shape[1]):
            c2 = neighbours[c, t]
            if c2 > c:
                plist[fill_in[c2]] = c
                fill_in[c2] += 1
            elif c2 >= 0:
                plist[f] = c2
                f += 1
    return pstart, plist


@numba.njit(cache=True, inline="always")
def append_candidates(  # noqa: PLR0917 (compiled helper, positional arguments)
    buf: NDArray[np.int32], cap: int, fill: NDArray[np.int64], near: NDArray[np.int32],
    near_d2: NDArray[np.float64], m: int, thresholds: NDArray[np.float64],
    best_d2: NDArray[np.float64], best_p: NDArray[np.int64],
) -> None:
    """Append the first ``m`` candidates (lower vertex, squared length, all within the
    largest radius) to their level's bucket, keeping each bucket's first shortest."""
    n_levels = thresholds.shape[0]
    for k in range(m):
        d2 = near_d2[k]
        lv = 0
        for u in range(n_levels - 1):
            lv += d2 > thresholds[u]
        p = fill[lv]
        buf[lv * cap + p] = near[k]
        fill[lv] = p + 1
        if d2 < best_d2[lv]:  # the first shortest of the bucket so far
            best_d2[lv] = d2
            best_p[lv] = p


@numba.njit(cache=True, inline="always")
def shortest_to_front(  # noqa: PLR0917 (compiled helper, positional arguments)
    buf: NDArray[np.int32], cap: int, starts: NDArray[np.int64], n: int, b: int,
    best_p: NDArray[np.int64],
) -> None:
    """Swap the shortest edge of each of b's buckets (at ``best_p``) to its front."""
    for lv in range(best_p.shape[0]):
        u = lv * cap
        s = starts[lv * n + b]
        best = best_p[lv]
        buf[u + s], buf[u + best] = buf[u + best], buf[u + s]


@numba.njit(cache=True, inline="always")
def make_room(
    buf: NDArray[np.int32], cap: int, fill: NDArray[np.int64], need: int
) -> tuple[NDArray[np.int32], int, int]:
    """Grow the per-level buffer (level lv is ``buf[lv * cap : (lv + 1) * cap]``, filled
    up to ``fill[lv]``) so that each level has room for ``need`` more entries. Returns
    (buf, cap, total filled); on growth the levels move to the wider layout."""
    n_levels = fill.shape[0]
    total = 0
    for k in range(n_levels):
        total += fill[k]
    for lv in range(n_levels):
        if fill[lv] + need > cap:
            wider = max(2 * cap, fill[lv] + need)
            grown = np.empty(n_levels * wider, np.int32)
            for k in range(n_levels):
                grown[k * wider : k * wider + fill[k]] = buf[k * cap : k * cap + fill[k]]
            buf = grown
            cap = wider
    return buf, cap, total


@numba.njit(cache=True, inline="always")
def finish_buckets(  # noqa: PLR0917 (compiled helper, positional arguments)
    buf: NDArray[np.int32], cap: int, fill: NDArray[np.int64], starts: NDArray[np.int64],
    n: int, max_edges: int,
) -> tuple[NDArray[np.int32], NDArray[np.int32], NDArray[np.int64], int]:
    """The edge arrays from the per-level buffer: ``lo`` level by level, ``hi`` from the
    buckets, ``starts`` made absolute. (lo, hi, starts, n_edges); lo and hi are empty when
    n_edges > ``max_edges``."""
    n_levels = fill.shape[0]
    total = 0
    for lv in range(n_levels):
        total += fill[lv]
    if total > max_edges:
        return np.empty(0, np.int32), np.empty(0, np.int32), starts, total
    lo = np.empty(total, np.int32)
    hi = np.empty(total, np.int32)
    off = 0
    for lv in range(n_levels):
        m = fill[lv]
        lo[off : off + m] = buf[lv * cap : lv * cap + m]
        for b in range(n):
            s = starts[lv * n + b]
            e = starts[lv * n + b + 1] if b + 1 < n else m
            hi[off + s : off + e] = b
            starts[lv * n + b] = off + s
        off += m
    starts[n_levels * n] = total
    return lo, hi, starts, total


@numba.njit(cache=True, nogil=True)
def _grid_edges(  # noqa: PLR0917 (compiled kernel, positional arguments)
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    z: NDArray[np.float64],
    cell_start: NDArray[np.int64],
    pstart: NDArray[np.int64],
    plist: NDArray[np.int64],
    thresholds: NDArray[np.float64],
    max_edges: int,
) -> tuple[NDArray[np.int32], NDArray[np.int32], NDArray[np.int64], int]:
    """One sweep over the points b in order, each against its partner cells' lower
    points a: the edges of bucket (level, b) are appended to that level's part of ``buf``
    in the order of the former two-sweep enumeration, so no counting pass is needed.
    Returns (lo, hi, starts, n_edges); lo and hi are empty when n_edges > ``max_edges``."""
    n = x.shape[0]
    n_levels = thresholds.shape[0]
    t_max = thresholds[n_levels - 1]
    n_cells = cell_start.shape[0] - 1
    n_cand = 0
    widest = 0  # most candidates of one point within one partner cell
    for cb in range(n_cells):
        kb = cell_start[cb + 1] - cell_start[cb]
        for q in range(pstart[cb], pstart[cb + 1]):
            kc = cell_start[plist[q] + 1] - cell_start[plist[q]]
            n_cand += kb * (kb - 1) // 2 if plist[q] == cb else kb * kc
            widest = max(widest, kc)
    cap = max(1024, n_cand // 4)  # per level: level lv is buf[lv * cap : (lv + 1) * cap]
    buf = np.empty(n_levels * cap, np.int32)
    fill = np.zeros(n_levels, np.int64)
    starts = np.zeros(n_levels * n + 1, np.int64)
    near_a = np.empty(widest, np.int32)  # the candidates of one group within t_max
    near_d2 = np.empty(widest, np.float64)
    best_d2 = np.empty(n_levels, np.float64)  # per level: b's shortest edge so far
    best_p = np.empty(n_levels, np.int64)  # and its position in buf
    for cb in range(n_cells):
        sb = cell_start[cb]
        kb = cell_start[cb + 1] - sb
        need = 0  # at most this many candidates per point of the cell
        for q in range(pstart[cb], pstart[cb + 1]):
            need += cell_start[plist[q] + 1] - cell_start[plist[q]]
        # room for all the cell's candidates at once: growing the buffer per point (an
        # array variable reassigned in the point loop) made numba count its references
        # on every point
        buf, cap, total = make_room(buf, cap, fill, need * kb)
        if total > max_edges:
            return np.empty(0, np.int32), np.empty(0, np.int32), starts, total
        for b in range(sb, sb + kb):
            xb = x[b]
            yb = y[b]
            zb = z[b]
            for lv in range(n_levels):
                starts[lv * n + b] = fill[lv]
                best_d2[lv] = np.inf
                best_p[lv] = fill[lv]
            for q in range(pstart[cb], pstart[cb + 1]):
                c = plist[q]
                end = b if c == cb else cell_start[c + 1]
                m = 0  # branch-free compaction of the candidates within t_max
                for a in range(cell_start[c], end):
                    dx = x[a] - xb
                    dy = y[a] - yb
                    dz = z[a] - zb
                    d2 = (dx * dx + dy * dy) + dz * dz
                    near_a[m] = a
                    near_d2[m] = d2
                    m += d2 <= t_max
                append_candidates(buf, cap, fill, near_a, near_d2, m, thresholds, best_d2,
                                  best_p)
            shortest_to_front(buf, cap, starts, n, b, best_p)
    return finish_buckets(buf, cap, fill, starts, n, max_edges)


class GridEdges(NamedTuple):
    """The points sorted along the Z-order curve of their cells, the occupied cells, and
    the edges over the sorted points (bucketed as :class:`~trainer.topology.edges.EdgeSet`)."""

    order: NDArray[np.intp]  # sorted point k is input point order[k]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    z: NDArray[np.float64]
    cell_start: NDArray[np.int64]  # CSR over the sorted points
    cell_keys: NDArray[np.uint64]  # ascending Z-order keys
    cell_q: NDArray[np.int64]  # integer cell coordinates
    lo: NDArray[np.int32]
    hi: NDArray[np.int32]
    starts: NDArray[np.int64]


def sorted_grid_edges(
    points: NDArray[np.float64], q: NDArray[np.int64], radii_m: tuple[float, ...],
    max_edges: int,
) -> GridEdges:
    """The sorted points, their cells and their edges within the largest radius, from the
    cells ``q`` of the points. Raises :class:`~trainer.errors.DataError` beyond
    ``max_edges`` edges."""
    order, x, y, z, cell_start, cell_keys, cq = _sorted_cells(points, q)
    n = points.shape[0]
    neighbours = _neighbour_cells(cell_keys, cq, _FORWARD)
    pstart, plist = _partner_cells(neighbours)
    lo, hi, starts, n_edges = _grid_edges(
        x, y, z, cell_start, pstart, plist, squared_thresholds(radii_m), max_edges
    )
    if n_edges > max_edges:
        raise DataError(
            f"cloud of {n} points has more than {max_edges} pairs within {radii_m[-1]} m: "
            "too dense for the engine (voxel-filter it first)"
        )
    return GridEdges(order, x, y, z, cell_start, cell_keys, cq, lo, hi, starts)


def grid_edges(
    points: NDArray[np.float64], q: NDArray[np.int64], radii_m: tuple[float, ...],
    max_edges: int,
) -> tuple[NDArray[np.intp], NDArray[np.int32], NDArray[np.int32], NDArray[np.int64]]:
    """(order, lo, hi, starts): the Z-order permutation of the points and their edges
    (indices into the permuted points), bucketed as :class:`~trainer.topology.edges.EdgeSet`.
    Raises :class:`~trainer.errors.DataError` beyond ``max_edges`` edges."""
    g = sorted_grid_edges(points, q, radii_m, max_edges)
    return g.order, g.lo, g.hi, g.starts
