"""Coverage of an object's ground-truth surface by captured points (pure numpy/scipy).

The ground truth of an object is a set of points sampled uniformly (by area) on its mesh
surface (:func:`sample_surface`). Conventions, all distances Euclidean, in metres:

* A ground-truth sample is *covered* by a cloud when some point of the cloud lies within
  ``tolerance_m`` of it (distance <= tolerance). :func:`coverage` is the share of covered
  samples, in [0, 1]; 0 for an empty cloud.
* Coverage is a union over points: the covered mask of a union of clouds is the logical
  OR of the clouds' masks (:func:`covered_mask`), so coverage over an episode of views is
  kept incrementally from one mask per view.
* :func:`chamfer_m` is the symmetric Chamfer distance, the mean of the two one-sided mean
  nearest-neighbour distances (not squared, not summed):
  ``(mean_{g in GT} d(g, cloud) + mean_{p in cloud} d(p, GT)) / 2``; inf for an empty cloud.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from trainer.errors import ConfigError, DataError

DEFAULT_TOLERANCE_M = 0.002


def _as_cloud(points: ArrayLike, what: str) -> NDArray[np.float64]:
    """(N, 3) float64 copy-free view of ``points`` (N may be 0), or :class:`DataError`."""
    arr = np.asarray(points)
    if arr.size == 0:
        return np.zeros((0, 3), dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.dtype.kind not in "fiu":
        raise DataError(f"{what} must be an (N, 3) array of metres, got {arr.dtype} {arr.shape}")
    out = np.ascontiguousarray(arr, dtype=np.float64)
    if not np.isfinite(out).all():
        raise DataError(f"{what} of shape {arr.shape} has non-finite coordinates")
    return out


def triangle_areas_m2(
    vertices: NDArray[np.float64], faces: NDArray[np.integer]
) -> NDArray[np.float64]:
    """(F,) area of each triangle (square metres)."""
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    return np.asarray(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1))


def sample_surface(
    vertices: ArrayLike, faces: ArrayLike, n_points: int, seed: int
) -> NDArray[np.float64]:
    """(n_points, 3) points uniform on the mesh surface: a triangle drawn with probability
    proportional to its area, then a uniform point in it (square-root barycentric trick).

    ``vertices`` (V, 3) metres, ``faces`` (F, 3) vertex indices. Seeded
    (``np.random.default_rng(seed)``). Raises :class:`DataError` for a mesh without faces,
    with bad indices or of zero total area, :class:`ConfigError` for ``n_points < 1``.
    """
    if n_points < 1:
        raise ConfigError(f"sample_surface: n_points must be >= 1, got {n_points}")
    v = _as_cloud(vertices, "mesh vertices")
    f = np.asarray(faces)
    if f.size == 0:
        raise DataError("sample_surface: the mesh has no faces")
    if f.ndim != 2 or f.shape[1] != 3 or f.dtype.kind not in "iu":
        raise DataError(f"sample_surface: faces must be (F, 3) integers, got {f.dtype} {f.shape}")
    if v.shape[0] == 0 or f.min() < 0 or f.max() >= v.shape[0]:
        raise DataError(
            f"sample_surface: face indices span [{int(f.min())}, {int(f.max())}] but the mesh "
            f"has {v.shape[0]} vertices"
        )
    areas = triangle_areas_m2(v, f)
    total = float(areas.sum())
    if not (np.isfinite(total) and total > 0.0):
        raise DataError(
            f"sample_surface: the mesh is degenerate ({f.shape[0]} faces of total area {total})"
        )
    rng = np.random.default_rng(seed)
    tri = rng.choice(f.shape[0], size=n_points, p=areas / total)
    r1 = np.sqrt(rng.random(n_points))
    r2 = rng.random(n_points)
    a, b, c = v[f[tri, 0]], v[f[tri, 1]], v[f[tri, 2]]
    w_a = (1.0 - r1)[:, None]
    w_b = (r1 * (1.0 - r2))[:, None]
    w_c = (r1 * r2)[:, None]
    return np.asarray(w_a * a + w_b * b + w_c * c, dtype=np.float64)


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """The ground-truth surface of one object: ``points_m`` (n, 3) samples on it (object
    frame, metres) and the coverage tolerance. The KD-tree of the samples is built on first
    use and kept (:attr:`tree`). Compared by identity (it holds arrays)."""

    object_name: str
    points_m: NDArray[np.float64]
    tolerance_m: float = DEFAULT_TOLERANCE_M

    def __post_init__(self) -> None:
        pts = _as_cloud(self.points_m, f"ground truth of {self.object_name!r}")
        if pts.shape[0] == 0:
            raise DataError(f"ground truth of {self.object_name!r} has no surface samples")
        if not (np.isfinite(self.tolerance_m) and self.tolerance_m > 0.0):
            raise ConfigError(
                f"ground truth of {self.object_name!r}: tolerance_m must be finite and > 0, "
                f"got {self.tolerance_m}"
            )
        pts.flags.writeable = False
        object.__setattr__(self, "points_m", pts)

    @property
    def n_points(self) -> int:
        return int(self.points_m.shape[0])

    @cached_property
    def tree(self) -> cKDTree:
        """KD-tree of the samples (lazy; a frozen dataclass without slots keeps it in the
        instance dict)."""
        return cKDTree(self.points_m)


def _nearest_gt_to_cloud_m(
    gt: GroundTruth, cloud: NDArray[np.float64], bound_m: float
) -> NDArray[np.float64]:
    """(n,) distance of each GT sample to its nearest cloud point (inf beyond ``bound_m``)."""
    d, _ = cKDTree(cloud).query(gt.points_m, k=1, distance_upper_bound=bound_m)
    return np.asarray(d, dtype=np.float64)


def gt_to_cloud_distances_m(gt: GroundTruth, cloud: ArrayLike) -> NDArray[np.float64]:
    """(n,) distance of each GT sample to the nearest point of ``cloud`` (inf if empty).
    The distances to a union of clouds are the element-wise minimum over the clouds."""
    c = _as_cloud(cloud, "cloud")
    if c.shape[0] == 0:
        return np.full(gt.n_points, np.inf)
    return _nearest_gt_to_cloud_m(gt, c, np.inf)


def cloud_to_gt_distances_m(gt: GroundTruth, cloud: ArrayLike) -> NDArray[np.float64]:
    """(N,) distance of each cloud point to the nearest GT sample (empty for an empty cloud)."""
    c = _as_cloud(cloud, "cloud")
    if c.shape[0] == 0:
        return np.zeros(0, dtype=np.float64)
    d, _ = gt.tree.query(c, k=1)
    return np.asarray(d, dtype=np.float64)


def covered_mask(gt: GroundTruth, cloud: ArrayLike) -> NDArray[np.bool_]:
    """(n,) True where a GT sample has a cloud point within ``gt.tolerance_m`` (<=).
    The mask of a union of clouds is the OR of their masks."""
    c = _as_cloud(cloud, "cloud")
    if c.shape[0] == 0:
        return np.zeros(gt.n_points, dtype=bool)
    tol = gt.tolerance_m
    # the tree's bound is a pruning hint; compare against the tolerance ourselves (<=)
    d = _nearest_gt_to_cloud_m(gt, c, tol * (1.0 + 1e-9) + 1e-15)
    return np.asarray(d <= tol)


def coverage(gt: GroundTruth, cloud: ArrayLike) -> float:
    """Share of GT samples covered by ``cloud`` (see :func:`covered_mask`); 0 if empty."""
    return float(np.count_nonzero(covered_mask(gt, cloud)) / gt.n_points)


def chamfer_m(gt: GroundTruth, cloud: ArrayLike) -> float:
    """Symmetric Chamfer distance (metres): ``(mean over GT samples of the distance to the
    nearest cloud point + mean over cloud points of the distance to the nearest GT
    sample) / 2``; plain (not squared) distances; inf for an empty cloud."""
    c = _as_cloud(cloud, "cloud")
    if c.shape[0] == 0:
        return float("inf")
    forward = float(gt_to_cloud_distances_m(gt, c).mean())
    backward = float(cloud_to_gt_distances_m(gt, c).mean())
    return 0.5 * (forward + backward)
