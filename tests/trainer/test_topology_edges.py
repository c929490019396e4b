"""The grid edge builder: the same edge set as the KD-tree builder on awkward clouds, the
EdgeSet layout invariants, and array-for-array identity with the former two-sweep grid
builder (re-expressed below in plain numpy as the reference for the order)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from trainer.errors import DataError
from trainer.testing.surfaces import torus_cloud
from trainer.topology.edges import (
    _MAX_EDGES,
    EdgeSet,
    build_edges,
    build_edges_kdtree,
)
from trainer.topology.grid import (
    _FORWARD,
    CELL_SLACK,
    _neighbour_cells,
    _sorted_cells,
    cell_coordinates,
    grid_edges,
    morton_keys,
    squared_thresholds,
)

RADII = (0.002, 0.003, 0.004)
# binary fractions: lengths of grid steps equal these radii exactly
UNIT = 2.0**-10
BIN_RADII = (2 * UNIT, 3 * UNIT, 4 * UNIT)


def _edge_sets(e: EdgeSet) -> list[set[tuple[int, int]]]:
    """Per level, the edges as (lower, higher) in the input point numbering."""
    n = e.n_points
    out = []
    for lv in range(len(e.radii_m)):
        s, t = int(e.starts[lv * n]), int(e.starts[(lv + 1) * n])
        a, b = e.order[e.lo[s:t]], e.order[e.hi[s:t]]
        out.append({(int(u), int(v)) for u, v in zip(np.minimum(a, b), np.maximum(a, b),
                                                      strict=True)})
    return out


def _check_layout(e: EdgeSet, pts: NDArray[np.float64]) -> None:
    """Buckets by (level, hi), lo < hi, levels from the one length definition, shortest
    edge of each bucket first, order a permutation."""
    n = e.n_points
    assert sorted(e.order.tolist()) == list(range(n))
    assert e.starts.shape == (len(e.radii_m) * n + 1,) and e.starts[0] == 0
    assert np.all(np.diff(e.starts) >= 0) and e.starts[-1] == e.n_edges
    p = pts[e.order]
    d = p[e.lo] - p[e.hi]
    d2 = (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2]
    length = np.sqrt(d2)
    radii = np.asarray(e.radii_m)
    assert np.all(e.lo < e.hi)
    for bucket in range(len(e.radii_m) * n):
        s, t = int(e.starts[bucket]), int(e.starts[bucket + 1])
        if s == t:
            continue
        lv, b = divmod(bucket, n)
        assert np.all(e.hi[s:t] == b)
        assert np.all(np.searchsorted(radii, length[s:t], "left") == lv)
        assert d2[s] == d2[s:t].min()


def _clouds() -> dict[str, tuple[NDArray[np.float64], tuple[float, ...]]]:
    rng = np.random.default_rng(11)
    g = np.arange(7) * UNIT
    lattice = np.stack(np.meshgrid(g, g, g[:3], indexing="ij"), axis=-1).reshape(-1, 3)
    centres = rng.uniform(0, 0.05, (6, 3))
    clustered = np.concatenate([c + rng.normal(0, 0.0015, (120, 3)) for c in centres])
    dup = rng.uniform(0, 0.006, (40, 3))
    return {
        "random": (rng.uniform(0, 0.02, (600, 3)), RADII),
        "clustered": (clustered, RADII),
        "surface": (torus_cloud(800, rng), RADII),
        "duplicates": (np.concatenate([dup, dup, dup[:10], np.zeros((150, 3))]), RADII),
        "exact_lattice": (lattice, BIN_RADII),
        "exact_lattice_shifted": (lattice + np.array([0.5, -0.25, 3.0]), BIN_RADII),
        "decimal_lattice": (
            np.array([[i, j, 0] for i in range(8) for j in range(5)], dtype=float) * 0.001,
            RADII,
        ),
        "plane": (np.c_[rng.uniform(0, 0.02, (500, 2)), np.zeros(500)], RADII),
        "line": (np.c_[np.arange(60) * 0.001, np.zeros((60, 2))], RADII),
        "two": (np.array([[0.0, 0.0, 0.0], [0.004, 0.0, 0.0]]), RADII),
        "one": (np.zeros((1, 3)), RADII),
        "empty": (np.zeros((0, 3)), RADII),
    }


CLOUDS = _clouds()


@pytest.mark.parametrize("name", list(CLOUDS))
def test_grid_equals_kdtree_per_level(name: str) -> None:
    pts, radii = CLOUDS[name]
    e = build_edges(pts, radii)
    k = build_edges_kdtree(pts, radii)
    assert _edge_sets(e) == _edge_sets(k)
    _check_layout(e, pts)
    _check_layout(k, pts)
    if name == "exact_lattice":  # lengths equal to each radius are in, at that level
        n = e.n_points
        assert all(int(e.starts[(lv + 1) * n] - e.starts[lv * n]) > 0 for lv in range(3))
    if name == "duplicates":  # many zero-length edges: the level arrays had to grow
        assert e.count_at(0) > 150 * 149 // 2


def test_empty_and_single_point_have_no_edges() -> None:
    for name in ("empty", "one"):
        e = build_edges(*CLOUDS[name])
        assert e.n_edges == 0 and e.starts.tolist() == [0] * (3 * e.n_points + 1)


def test_squared_thresholds_are_the_exact_cut() -> None:
    for r in (*RADII, *BIN_RADII, 1e-300, 0.1, 1.0, 3.0):
        (t,) = squared_thresholds((r,))
        assert math.sqrt(t) <= r < math.sqrt(np.nextafter(t, math.inf))


@pytest.mark.parametrize("name", ["random", "duplicates"])  # checked at the end / on growth
def test_edge_limit_raises(name: str) -> None:
    pts, radii = CLOUDS[name]
    q = cell_coordinates(pts, radii[-1])
    assert q is not None
    with pytest.raises(DataError, match="too dense"):
        grid_edges(pts, q, radii, max_edges=10)
    assert 10 < build_edges(pts, radii).n_edges <= _MAX_EDGES


def test_cell_coordinates_are_the_numpy_formula() -> None:
    rng = np.random.default_rng(12)
    pts = rng.normal(0, 1, (500, 3)) * np.array([1e-3, 1.0, 30.0]) + np.array([5, -7, 1e3])
    q = cell_coordinates(pts, 0.004)
    assert q is not None and q.dtype == np.int64
    want = np.floor((pts - pts.min(axis=0)) / (0.004 * (1.0 + CELL_SLACK))).astype(np.int64)
    assert np.array_equal(q, want)


def test_sorted_cells_is_the_stable_zorder_sort() -> None:
    """The radix sort (all passes: coordinates up to 2**21 - 1) equals a stable argsort of
    the Z-order keys; cells, their keys and their forward neighbours are consistent."""
    rng = np.random.default_rng(13)
    q = rng.integers(0, 4, (3000, 3)) + rng.integers(0, 2**21 - 4, (1, 3))
    q = np.concatenate([q, [[0, 0, 0], [2**21 - 1] * 3, [2**21 - 1, 0, 5]]])
    pts = rng.uniform(0, 1, q.shape)
    order, x, y, z, cell_start, cell_keys, cq = _sorted_cells(pts, q)
    keys = morton_keys(q)
    assert np.array_equal(order, np.argsort(keys, kind="stable"))
    assert np.array_equal(np.stack([x, y, z], axis=1), pts[order])
    assert np.array_equal(cell_keys, np.unique(keys))
    assert np.array_equal(keys[order][cell_start[:-1]], cell_keys)
    assert np.array_equal(cq, q[order][cell_start[:-1]])
    nb = _neighbour_cells(cell_keys, cq, _FORWARD)
    where = {tuple(c): i for i, c in enumerate(cq.tolist())}
    want = [[where.get(tuple((c + off).tolist()), -1) for off in _FORWARD] for c in cq]
    assert nb.tolist() == want


# --- the former two-sweep grid builder (before the one-sweep kernel), as a reference ---

def _old_morton_keys(q: NDArray[np.int64]) -> NDArray[np.uint64]:
    key = np.zeros(q.shape[0], dtype=np.uint64)
    for bit in range(21):
        for axis in range(3):
            b = (q[:, axis].astype(np.uint64) >> np.uint64(bit)) & np.uint64(1)
            key |= b << np.uint64(3 * bit + axis)
    return key


def _old_grid_build(pts: NDArray[np.float64], radii: tuple[float, ...]) -> tuple[
    NDArray[np.intp], NDArray[np.int32], NDArray[np.int32], NDArray[np.int64]
]:
    """Cells of r_max*(1+1e-6), stable Z-order sort, then for each cell c, each of the
    offsets (self, then the 13 lexicographically positive ones), each i in c, each j in the
    other cell (j > i for self): edges bucketed stably by (level, max(i, j)), the shortest
    (by squared length, first on ties) swapped to the bucket front."""
    n = pts.shape[0]
    q = np.floor((pts - pts.min(axis=0)) / (radii[-1] * (1.0 + 1e-6))).astype(np.int64)
    order = np.argsort(_old_morton_keys(q), kind="stable")
    p, qs = pts[order], q[order]
    cells: dict[tuple[int, ...], list[int]] = {}
    for k in range(n):
        cells.setdefault(tuple(qs[k].tolist()), []).append(k)
    key_of = sorted(cells, key=lambda c: cells[c][0])  # cells in point order
    offsets = [(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)
               if (dx, dy, dz) > (0, 0, 0)]
    rows: list[tuple[int, int, float, int]] = []  # (level, hi, d2, lo) in sweep order
    for ck in key_of:
        members = cells[ck]
        for off in [None, *offsets]:
            other = members if off is None else cells.get(
                (ck[0] + off[0], ck[1] + off[1], ck[2] + off[2]), [])
            for i in members:
                js = np.array([j for j in other if j > i] if off is None else other, np.intp)
                if js.size == 0:
                    continue
                d = p[i] - p[js]
                d2 = (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2]
                lv = np.searchsorted(np.asarray(radii), np.sqrt(d2), "left")
                for j, v, s in zip(js.tolist(), lv.tolist(), d2.tolist(), strict=True):
                    if v < len(radii):
                        rows.append((v, max(i, j), s, min(i, j)))
    key = np.array([v * n + b for v, b, _, _ in rows], dtype=np.int64)
    perm = np.argsort(key, kind="stable")
    lo = np.array([rows[k][3] for k in perm], dtype=np.int32)
    hi = np.array([rows[k][1] for k in perm], dtype=np.int32)
    ln = np.array([rows[k][2] for k in perm], dtype=np.float64)
    starts = np.concatenate([[0], np.cumsum(np.bincount(key, minlength=len(radii) * n))])
    for bucket in range(len(radii) * n):
        s, t = int(starts[bucket]), int(starts[bucket + 1])
        if t - s > 1:
            best = s + int(np.argmin(ln[s:t]))
            lo[s], lo[best] = lo[best], lo[s]
    return order, lo, hi, starts.astype(np.int64)


@pytest.mark.parametrize("name", ["random", "clustered", "surface", "duplicates",
                                  "exact_lattice", "plane", "two", "one"])
def test_arrays_identical_to_the_former_builder(name: str) -> None:
    pts, radii = CLOUDS[name]
    e = build_edges(pts, radii)
    order, lo, hi, starts = _old_grid_build(pts, radii)
    assert np.array_equal(e.order, order)
    assert np.array_equal(e.lo, lo) and e.lo.dtype == np.int32
    assert np.array_equal(e.hi, hi) and e.hi.dtype == np.int32
    assert np.array_equal(e.starts, starts) and e.starts.dtype == np.int64
