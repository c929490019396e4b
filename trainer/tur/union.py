"""TUR, step 4: the union of registered views.

The union is the concatenation of registered object-frame clouds. Two optional filters:

* a voxel filter (``voxel_size_m``): points are replaced by the centroid of each voxel
  of a grid anchored at the object-frame origin (the grid does not depend on the cloud).
  The view store filters each view, so a union of stored views is their concatenation
  (points of overlapping views are not merged). A point moves by less than the voxel
  diagonal ``sqrt(3) * v``, so every pairwise distance changes by less than
  ``2 * sqrt(3) * v``: only features whose scale lies that close to a radius can change.
  Default 0.5 mm: measured (``bench/tur_bench.py --betti``, table in
  ``trainer/tur/README.md``) to leave beta0/beta1 at 2, 3, 4 mm of a single view
  unchanged; from 1 mm on beta1 at 2 mm drifts, at 2 mm the complex falls apart.
* statistical outlier removal (off by default: it erodes thin structures and the
  topology is what is measured): drop points whose mean distance to their
  ``outlier_neighbours`` nearest neighbours exceeds the global mean by
  ``outlier_std_ratio`` standard deviations.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trainer.errors import ConfigError
from trainer.tur import defaults

DEFAULT_VOXEL_SIZE_M = defaults.VOXEL_SIZE_M


@dataclass(frozen=True)
class UnionConfig:
    """Filters applied to each registered view (and to ad-hoc unions)."""

    voxel_size_m: float | None = DEFAULT_VOXEL_SIZE_M  # None: no voxel filter
    outlier_removal: bool = False
    outlier_neighbours: int = 20
    outlier_std_ratio: float = 2.0

    def __post_init__(self) -> None:
        if self.voxel_size_m is not None and not self.voxel_size_m > 0:
            raise ConfigError(f"union.voxel_size_m must be > 0 or None, got {self.voxel_size_m}")
        if self.outlier_neighbours < 1:
            raise ConfigError(
                f"union.outlier_neighbours must be >= 1, got {self.outlier_neighbours}"
            )
        if not self.outlier_std_ratio > 0:
            raise ConfigError(f"union.outlier_std_ratio must be > 0, got {self.outlier_std_ratio}")


def _as_cloud(points: NDArray[np.floating[Any]]) -> NDArray[np.float64]:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"expected an (N, 3) cloud, got shape {pts.shape}")
    return pts


def voxel_filter(
    points: NDArray[np.floating[Any]], voxel_m: float, origin_m: NDArray[np.float64] | None = None
) -> NDArray[np.float32]:
    """Centroid of the points of each occupied voxel (grid anchored at ``origin_m``,
    default the origin); output ordered by voxel index (deterministic)."""
    if not voxel_m > 0:
        raise ValueError(f"voxel size must be > 0, got {voxel_m}")
    pts = _as_cloud(points)
    if len(pts) == 0:
        return np.zeros((0, 3), dtype=np.float32)
    origin = np.zeros(3) if origin_m is None else np.asarray(origin_m, dtype=np.float64)
    idx = np.floor((pts - origin) / voxel_m).astype(np.int64)
    idx -= idx.min(axis=0)
    span = idx.max(axis=0) + 1
    # one int64 key per voxel, increasing in (ix, iy, iz) lexicographic order
    key = (idx[:, 0] * span[1] + idx[:, 1]) * span[2] + idx[:, 2]
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    sums = np.stack(
        [np.bincount(inverse, weights=pts[:, k], minlength=len(counts)) for k in range(3)], axis=1
    )
    return (sums / counts[:, None]).astype(np.float32)


def voxel_filter_open3d(points: NDArray[np.floating[Any]], voxel_m: float) -> NDArray[np.float32]:
    """open3d's voxel_down_sample (grid anchored at min_bound - voxel/2), for checks."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(_as_cloud(points))
    return np.asarray(pcd.voxel_down_sample(voxel_m).points, dtype=np.float32)


def remove_statistical_outliers(
    points: NDArray[np.floating[Any]], neighbours: int, std_ratio: float
) -> NDArray[np.float32]:
    """Drop points whose mean k-NN distance exceeds mean + std_ratio * std."""
    from scipy.spatial import cKDTree

    pts = _as_cloud(points)
    if len(pts) <= neighbours:
        return pts.astype(np.float32)
    d, _ = cKDTree(pts).query(pts, k=neighbours + 1)
    mean_d = d[:, 1:].mean(axis=1)
    keep = mean_d <= mean_d.mean() + std_ratio * mean_d.std()
    return pts[keep].astype(np.float32)


def filter_cloud(points: NDArray[np.floating[Any]], cfg: UnionConfig) -> NDArray[np.float32]:
    """Apply the configured filters to one cloud."""
    out = np.asarray(points, dtype=np.float32)
    if cfg.voxel_size_m is not None:
        out = voxel_filter(out, cfg.voxel_size_m)
    if cfg.outlier_removal:
        out = remove_statistical_outliers(out, cfg.outlier_neighbours, cfg.outlier_std_ratio)
    return out


def union(
    clouds: Sequence[NDArray[np.floating[Any]]], cfg: UnionConfig | None = None
) -> NDArray[np.float32]:
    """Concatenate registered clouds; with ``cfg``, filter the result too."""
    parts = [np.asarray(c, dtype=np.float32).reshape(-1, 3) for c in clouds]
    out = np.concatenate(parts) if parts else np.zeros((0, 3), dtype=np.float32)
    return out if cfg is None else filter_cloud(out, cfg)
