"""All pairs within the largest radius by a uniform grid (faster than a KD-tree here).

Cells are cubes slightly larger than the largest radius, so every pair within it lies
in the same or in adjacent cells; each unordered pair of adjacent cells is visited once
(13 forward offsets). The points are sorted along a Z-order curve of the cells (the
engine's processing order), so a cell's points are contiguous. Lengths are computed with
the one definition of :mod:`trainer.topology.edges` and the pairs bucketed by (level,
higher point) directly, without an intermediate pair list.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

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


def cell_coordinates(points: NDArray[np.float64], r_max: float) -> NDArray[np.int64] | None:
    """Integer cell of each point, or None when the cloud spans too many cells."""
    cell = r_max * (1.0 + CELL_SLACK)
    q = np.floor((points - points.min(axis=0)) / cell)
    if q.size and q.max() >= MAX_CELLS_PER_AXIS:
        return None
    return q.astype(np.int64)


@numba.njit(cache=True, inline="always")
def _level(  # noqa: PLR0917 (compiled helper)
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    z: NDArray[np.float64],
    a: int,
    b: int,
    radii: NDArray[np.float64],
) -> int:
    dx = x[a] - x[b]
    dy = y[a] - y[b]
    dz = z[a] - z[b]
    d = np.sqrt((dx * dx + dy * dy) + dz * dz)
    for i in range(radii.shape[0]):
        if d <= radii[i]:
            return i
    return -1


@numba.njit(cache=True, nogil=True)
def _neighbour_cells(
    cq: NDArray[np.int64], m: int, lex_sorted: NDArray[np.int64], lex_cell: NDArray[np.int64],
    forward: NDArray[np.int64],
) -> NDArray[np.int64]:
    n_cells = cq.shape[0]
    out = np.full((n_cells, forward.shape[0]), -1, np.int64)
    for c in range(n_cells):
        for t in range(forward.shape[0]):
            key = ((cq[c, 0] + forward[t, 0]) * m + cq[c, 1] + forward[t, 1]) * m + (
                cq[c, 2] + forward[t, 2]
            )
            pos = np.searchsorted(lex_sorted, key)
            if pos < n_cells and lex_sorted[pos] == key:
                out[c, t] = lex_cell[pos]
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


@numba.njit(cache=True, nogil=True)
def _grid_edges(  # noqa: PLR0917 (compiled kernel, positional arguments)
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    z: NDArray[np.float64],
    cell_start: NDArray[np.int64],
    neighbours: NDArray[np.int64],
    radii: NDArray[np.float64],
) -> tuple[NDArray[np.int32], NDArray[np.int32], NDArray[np.int64]]:
    n = x.shape[0]
    n_levels = radii.shape[0]
    n_cells = cell_start.shape[0] - 1
    counts = np.zeros(n_levels * n + 1, np.int64)
    for sweep in range(2):
        if sweep == 1:
            starts = np.cumsum(counts)
            fill = starts[:-1].copy()
            lo = np.empty(starts[-1], np.int32)
            hi = np.empty(starts[-1], np.int32)
            ln = np.empty(starts[-1], np.float64)
        for c in range(n_cells):
            s = cell_start[c]
            t = cell_start[c + 1]
            for nb in range(-1, neighbours.shape[1]):
                if nb == -1:
                    c2 = c
                else:
                    c2 = neighbours[c, nb]
                    if c2 < 0:
                        continue
                s2 = cell_start[c2]
                t2 = cell_start[c2 + 1]
                for i in range(s, t):
                    j0 = i + 1 if nb == -1 else s2
                    for j in range(j0, t2):
                        a = min(i, j)
                        b = max(i, j)
                        lv = _level(x, y, z, a, b, radii)
                        if lv < 0:
                            continue
                        if sweep == 0:
                            counts[lv * n + b + 1] += 1
                        else:
                            pos = fill[lv * n + b]
                            fill[lv * n + b] += 1
                            lo[pos] = a
                            hi[pos] = b
                            dx = x[a] - x[b]
                            dy = y[a] - y[b]
                            dz = z[a] - z[b]
                            ln[pos] = (dx * dx + dy * dy) + dz * dz
    shortest_edge_first(lo, ln, starts)
    return lo, hi, starts


def grid_edges(
    points: NDArray[np.float64], q: NDArray[np.int64], radii_m: tuple[float, ...]
) -> tuple[NDArray[np.intp], NDArray[np.int32], NDArray[np.int32], NDArray[np.int64]]:
    """(order, lo, hi, starts): the Z-order permutation of the points and their edges
    (indices into the permuted points), bucketed as :class:`~trainer.topology.edges.EdgeSet`."""
    keys = morton_keys(q)
    order = np.argsort(keys, kind="stable")
    keys = keys[order]
    qs = q[order]
    n = points.shape[0]
    bounds = np.flatnonzero(keys[1:] != keys[:-1]) + 1
    cell_start = np.concatenate([[0], bounds, [n]]).astype(np.int64)
    cq = qs[cell_start[:-1]] + 1
    m = int(cq.max()) + 2
    lex = (cq[:, 0] * m + cq[:, 1]) * m + cq[:, 2]
    lex_cell = np.argsort(lex).astype(np.int64)
    neighbours = _neighbour_cells(cq, m, lex[lex_cell], lex_cell, _FORWARD)
    pts = points[order]
    lo, hi, starts = _grid_edges(
        np.ascontiguousarray(pts[:, 0]),
        np.ascontiguousarray(pts[:, 1]),
        np.ascontiguousarray(pts[:, 2]),
        cell_start,
        neighbours,
        np.asarray(radii_m, dtype=np.float64),
    )
    return order, lo, hi, starts
