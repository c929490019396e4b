"""Coverage without topology: the new surface a view adds, and coverage gain.

* New surface (the classical information-gain baseline): the number of points of the
  candidate view farther than ``distance_m`` from the initial view (nearest neighbour
  by a KD-tree), estimated from a seeded sample of the candidate's points.
* Coverage gain (the cross-metric): the object's surface is the union of all its views,
  voxelised; the gain of a candidate is the fraction of those voxels it covers that
  the initial view does not.

Clouds are the registered object-frame views of one object, keyed by bucket.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from trainer.actions import ActionGrid

_KEY_BITS = 21
_KEY_OFFSET = 1 << (_KEY_BITS - 1)


def view_directions(grid: ActionGrid) -> NDArray[np.float64]:
    """(A, 3) unit viewing directions of the bucket centres in the object frame."""
    return np.stack([grid.view_direction(*grid.centre_ticks(a)) for a in range(grid.n_actions)])


def angle_matrix_deg(grid: ActionGrid) -> NDArray[np.float64]:
    """(A, A) angles between the bucket centres' viewing directions, degrees (as
    :meth:`ActionGrid.angular_difference_deg`, for all pairs at once)."""
    d = view_directions(grid)
    return np.asarray(np.degrees(np.arccos(np.clip(d @ d.T, -1.0, 1.0))))


def voxel_keys(points_m: NDArray[np.floating], voxel_m: float) -> NDArray[np.int64]:
    """Sorted unique int64 keys of the voxels occupied by the points."""
    if points_m.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    ijk = np.floor(np.asarray(points_m, dtype=np.float64) / voxel_m).astype(np.int64)
    ijk += _KEY_OFFSET
    key = (ijk[:, 0] << (2 * _KEY_BITS)) | (ijk[:, 1] << _KEY_BITS) | ijk[:, 2]
    return np.unique(key)


def _count_missing(keys: NDArray[np.int64], reference: NDArray[np.int64]) -> int:
    """How many of the sorted unique ``keys`` are not in the sorted ``reference``."""
    if reference.size == 0:
        return int(keys.size)
    pos = np.minimum(np.searchsorted(reference, keys), reference.size - 1)
    return int(np.count_nonzero(reference[pos] != keys))


def coverage_gain_matrix(
    clouds: Mapping[int, NDArray[np.floating]],
    states: NDArray[np.int64],
    n_actions: int,
    voxel_m: float,
) -> NDArray[np.float64]:
    """(len(states), n_actions) fraction of the surface newly covered; NaN without cloud."""
    keys = {a: voxel_keys(c, voxel_m) for a, c in clouds.items()}
    surface = np.unique(np.concatenate(list(keys.values()))) if keys else np.zeros(0, np.int64)
    out = np.full((states.size, n_actions), np.nan)
    if surface.size == 0:
        return out
    for i, s in enumerate(states):
        ref = keys.get(int(s))
        if ref is None:
            continue
        for a, k in keys.items():
            if 0 <= a < n_actions:
                out[i, a] = _count_missing(k, ref) / surface.size
    return out


def new_surface_matrix(
    clouds: Mapping[int, NDArray[np.floating]],
    states: NDArray[np.int64],
    n_actions: int,
    *,
    distance_m: float,
    sample_points: int = 1000,
    seed: int = 0,
) -> NDArray[np.float64]:
    """(len(states), n_actions) estimated number of points of each candidate view
    farther than ``distance_m`` from the initial view; NaN without cloud."""
    rng = np.random.default_rng(seed)
    samples: dict[int, tuple[NDArray[np.float64], int]] = {}
    for a in sorted(clouds):
        c = np.asarray(clouds[a], dtype=np.float64)
        if c.shape[0] > sample_points:
            c = c[rng.choice(c.shape[0], sample_points, replace=False)]
        samples[a] = (c, int(clouds[a].shape[0]))
    out = np.full((states.size, n_actions), np.nan)
    for i, s in enumerate(states):
        if int(s) not in clouds:
            continue
        ref = np.asarray(clouds[int(s)], dtype=np.float64)
        tree = cKDTree(ref) if ref.shape[0] else None
        for a, (pts, n_total) in samples.items():
            if not 0 <= a < n_actions:
                continue
            if pts.shape[0] == 0:
                out[i, a] = 0.0
                continue
            if tree is None:
                out[i, a] = float(n_total)
                continue
            d, _ = tree.query(pts, k=1, distance_upper_bound=distance_m)
            out[i, a] = float(np.mean(d > distance_m)) * n_total
    return out
