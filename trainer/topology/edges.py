"""Input checks and the edge set of a cloud: every pair within the largest radius.

One definition of an edge's length serves the engine and the reference alike:
``sqrt((dx*dx + dy*dy) + dz*dz)`` in float64 (:func:`edge_lengths`; the compiled kernel
evaluates the same expression, without fused multiply-adds, bit for bit). An edge is in
the complex at radius r when that length is <= r, so its *level* is the index of the
smallest radius of the set that is >= its length.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from trainer.errors import ConfigError, DataError
from trainer.topology.grid import (
    cell_coordinates,
    grid_edges,
    morton_keys,
    shortest_edge_first,
)

DEFAULT_RADII_M: tuple[float, ...] = (0.002, 0.003, 0.004)

# The KD-tree's own distance arithmetic may round differently from ours by a few ulps:
# candidates are searched slightly beyond the largest radius and then cut exactly.
_CANDIDATE_SLACK = 1e-9
_MAX_EDGES = 2**31 - 2


class InvalidCloudError(DataError):
    """A point cloud is not an (N, 3) array of finite numbers."""


def as_points(points: ArrayLike) -> NDArray[np.float64]:
    """The cloud as a C-contiguous (N, 3) float64 array, or :class:`InvalidCloudError`."""
    try:
        arr = np.asarray(points)
    except (TypeError, ValueError) as exc:
        raise InvalidCloudError(f"point cloud is not an array: {exc}") from exc
    if arr.dtype.kind not in "fiu":
        raise InvalidCloudError(
            f"point cloud must hold real numbers, got dtype {arr.dtype} (shape {arr.shape})"
        )
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InvalidCloudError(
            f"point cloud must have shape (N, 3) (metres), got shape {arr.shape}"
        )
    out = np.ascontiguousarray(arr, dtype=np.float64)
    bad = ~np.isfinite(out).all(axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        raise InvalidCloudError(
            f"point cloud of shape {arr.shape} has {rows.size} row(s) with non-finite "
            f"coordinates (first: row {int(rows[0])}: {out[rows[0]].tolist()})"
        )
    return out


def check_radii(radii_m: Sequence[float]) -> tuple[float, ...]:
    """Radii as a tuple of floats: non-empty, finite, > 0 and strictly increasing."""
    try:
        radii = tuple(float(r) for r in radii_m)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"radii must be numbers, got {radii_m!r}") from exc
    if not radii:
        raise ConfigError("radii must not be empty")
    for r in radii:
        if not (math.isfinite(r) and r > 0.0):
            raise ConfigError(f"radii must be finite and > 0 (metres), got {radii}")
    if any(b <= a for a, b in itertools.pairwise(radii)):
        raise ConfigError(f"radii must be strictly increasing, got {radii}")
    return radii


def edge_lengths(
    points: NDArray[np.float64], i: NDArray[np.intp], j: NDArray[np.intp]
) -> NDArray[np.float64]:
    """The length of each edge (i[k], j[k]): the project's one definition (see module)."""
    d = points[i] - points[j]
    return np.asarray(np.sqrt((d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2]))


def edge_levels(lengths: NDArray[np.float64], radii_m: tuple[float, ...]) -> NDArray[np.intp]:
    """Index of the smallest radius >= each length; ``len(radii_m)`` when beyond all."""
    return np.asarray(np.searchsorted(np.asarray(radii_m, dtype=np.float64), lengths, "left"))


def candidate_pairs(points: NDArray[np.float64], r_max: float) -> NDArray[np.intp]:
    """(E, 2) index pairs i < j that may lie within ``r_max`` (a superset, cut later)."""
    if points.shape[0] < 2:
        return np.empty((0, 2), dtype=np.intp)
    from scipy.spatial import cKDTree  # the fallback only: scipy.spatial costs ~0.2 s to import

    tree = cKDTree(points)
    pairs = tree.query_pairs(r_max * (1.0 + _CANDIDATE_SLACK), output_type="ndarray")
    return np.asarray(pairs, dtype=np.intp).reshape(-1, 2)


def morton_order(points: NDArray[np.float64], cell_m: float) -> NDArray[np.intp]:
    """A permutation sorting the points along a Z-order curve of cells of ``cell_m``.

    Only a good processing order (locality, sweep fronts); any order gives the same result.
    """
    if points.shape[0] == 0:
        return np.empty(0, dtype=np.intp)
    q = np.floor((points - points.min(axis=0)) / cell_m)
    q = np.minimum(q, 2**21 - 1).astype(np.int64)
    return np.asarray(np.argsort(morton_keys(q), kind="stable"))


@dataclass(frozen=True)
class EdgeSet:
    """The edges of a cloud within the largest radius, bucketed by (level, higher vertex).

    Edge ids run level by level and, within a level, by their higher vertex ``hi``: the
    edges of level l whose higher vertex is b are ids ``starts[l*n + b] .. starts[l*n+b+1]``
    and ``lo`` holds their lower vertex (the shortest of each bucket first).
    """

    n_points: int
    radii_m: tuple[float, ...]
    lo: NDArray[np.int32]
    hi: NDArray[np.int32]
    starts: NDArray[np.int64]
    order: NDArray[np.intp]  # point k of the edge set is input point order[k]

    @property
    def n_edges(self) -> int:
        return int(self.lo.shape[0])

    def count_at(self, level: int) -> int:
        """Number of edges in the complex at ``radii_m[level]``."""
        return int(self.starts[(level + 1) * self.n_points])


@numba.njit(cache=True, nogil=True)
def _bucket_edges(  # noqa: PLR0917 (compiled kernel, positional arguments)
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    z: NDArray[np.float64],
    pairs: NDArray[np.intp],
    radii: NDArray[np.float64],
    n: int,
) -> tuple[NDArray[np.int32], NDArray[np.int32], NDArray[np.int64]]:
    m = pairs.shape[0]
    n_levels = radii.shape[0]
    level = np.empty(m, np.int8)
    length = np.empty(m, np.float64)
    counts = np.zeros(n_levels * n + 1, np.int64)
    for k in range(m):
        a = pairs[k, 0]
        b = pairs[k, 1]
        if a > b:
            a, b = b, a
        dx = x[a] - x[b]
        dy = y[a] - y[b]
        dz = z[a] - z[b]
        d = np.sqrt((dx * dx + dy * dy) + dz * dz)
        lv = -1
        for i in range(n_levels):
            if d <= radii[i]:
                lv = i
                break
        level[k] = lv
        length[k] = d
        if lv >= 0:
            counts[lv * n + b + 1] += 1
    starts = np.cumsum(counts)
    n_edges = starts[-1]
    fill = starts[:-1].copy()
    lo = np.empty(n_edges, np.int32)
    hi = np.empty(n_edges, np.int32)
    ln = np.empty(n_edges, np.float64)
    for k in range(m):
        lv = level[k]
        if lv < 0:
            continue
        a = pairs[k, 0]
        b = pairs[k, 1]
        if a > b:
            a, b = b, a
        pos = fill[lv * n + b]
        fill[lv * n + b] += 1
        lo[pos] = a
        hi[pos] = b
        ln[pos] = length[k]
    shortest_edge_first(lo, ln, starts)
    return lo, hi, starts


def build_edges(points: NDArray[np.float64], radii_m: tuple[float, ...]) -> EdgeSet:
    """All edges of ``points`` (already checked, float64) up to the largest radius.

    The points are renumbered along a Z-order curve (``EdgeSet.order``); pairs come from
    a uniform grid (:mod:`trainer.topology.grid`), or from a KD-tree when the cloud spans
    too many cells for it.
    """
    n = int(points.shape[0])
    q = cell_coordinates(points, radii_m[-1]) if n else None
    if q is not None:
        order, lo, hi, starts = grid_edges(points, q, radii_m, _MAX_EDGES)
        return EdgeSet(n_points=n, radii_m=radii_m, lo=lo, hi=hi, starts=starts, order=order)
    order = morton_order(points, radii_m[-1])
    return build_edges_kdtree(points[order], radii_m, order=order)


def build_edges_kdtree(
    points: NDArray[np.float64],
    radii_m: tuple[float, ...],
    order: NDArray[np.intp] | None = None,
) -> EdgeSet:
    """The same edge set from KD-tree candidate pairs (fallback, and a cross-check)."""
    n = int(points.shape[0])
    pairs = candidate_pairs(points, radii_m[-1])
    if pairs.shape[0] > _MAX_EDGES:
        raise DataError(
            f"cloud of {n} points has {pairs.shape[0]} pairs within {radii_m[-1]} m: too "
            "dense for the engine (voxel-filter it first)"
        )
    lo, hi, starts = _bucket_edges(
        np.ascontiguousarray(points[:, 0]),
        np.ascontiguousarray(points[:, 1]),
        np.ascontiguousarray(points[:, 2]),
        pairs,
        np.asarray(radii_m, dtype=np.float64),
        n,
    )
    perm = np.arange(n, dtype=np.intp) if order is None else order
    return EdgeSet(n_points=n, radii_m=radii_m, lo=lo, hi=hi, starts=starts, order=perm)
