"""Observation features of a view (or of a union of views) for the benchmark's policy.

Everything here is computed from what the policy has seen: the captured cloud(s) in
the object frame, the poses they were taken from, and their Betti numbers. Nothing
looks at a candidate view's own cloud.

Per cloud (state) features, :class:`CloudFeatures`: point count, the extents along the
cloud's principal axes, the convex hull's volume, and the Betti numbers per radius.
Per (state, candidate) features, :func:`directional_features`: with the cloud's normals
(estimated per view and oriented towards the camera that saw it) and the candidate's
viewing direction ``d`` (unit, object centre -> camera), how much of what is already seen
the candidate would see again and how: the shares of points facing it, at a grazing
angle and frontally, the share on its side of the centre, the area the cloud (and its
part facing the candidate) covers projected along ``d``, and the cloud's depth spread
along ``d`` and extents across it.

Then the known surface's *area* as each candidate would see it. A depth camera samples
a surface with one point per pixel, so a point seen at incidence cosine ``c`` (its normal
against the direction to the camera that saw it) stands for an area ~ ``1 / c`` pixels.
Summed with these weights, ``max(0, n . d)`` is the known area projected onto the
candidate's image (what it would see again) and ``max(0, -n . d)`` the area of the known
surface seen from the opposite side, ``-d``. An object's silhouette from ``d`` is the
same as from ``-d``, and under a central-symmetry prior the surface the candidate sees
but nobody has seen yet mirrors what faces ``-d``: so the second sum estimates the new
surface the candidate would bring, from the state alone. These estimates raised the
pooled validation score of the policy more than any other change (the report's
candidate table has the figures).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from trainer.actions import ActionGrid

NORMAL_RADIUS_M = 0.006
NORMAL_NEIGHBOURS = 20
FACING_COS = 0.3
HULL_SAMPLE = 2000


def camera_direction(grid: ActionGrid, yaw_ticks: float,
                     pitch_ticks: float) -> NDArray[np.float64]:
    """Unit vector from the object centre towards the camera at this pose (object frame)."""
    return np.asarray(-grid.view_direction(yaw_ticks, pitch_ticks))


def action_directions(grid: ActionGrid) -> NDArray[np.float64]:
    """(A, 3) camera directions of the bucket centres (minus their optical axes)."""
    from trainer.policy.geometry import view_directions

    return np.asarray(-view_directions(grid))


def view_normals(cloud: NDArray[np.floating],
                 camera_dir: NDArray[np.float64]) -> NDArray[np.float32]:
    """(N, 3) unit normals of one view, oriented towards its camera (far away along
    ``camera_dir``)."""
    pts = np.asarray(cloud, dtype=np.float64)
    if pts.shape[0] < 3:
        return np.tile(np.asarray(camera_dir, dtype=np.float32), (pts.shape[0], 1))
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(
        radius=NORMAL_RADIUS_M, max_nn=NORMAL_NEIGHBOURS))
    n = np.asarray(pc.normals, dtype=np.float64)
    flip = (n @ camera_dir) < 0.0
    n[flip] *= -1.0
    return n.astype(np.float32)


@dataclass(frozen=True)
class CloudFeatures:
    """Summary of one state's cloud."""

    n_points: int
    extents_m: tuple[float, float, float]  # std along principal axes, largest first
    hull_volume_m3: float
    beta0: tuple[int, ...]
    beta1: tuple[int, ...]

    def vector(self) -> NDArray[np.float64]:
        return np.array([
            math.log1p(self.n_points), *(1000.0 * e for e in self.extents_m),
            math.log1p(1e6 * self.hull_volume_m3),
            *(math.log1p(max(b, 0)) for b in self.beta0),
            *(math.log1p(max(b, 0)) for b in self.beta1),
        ])

    @staticmethod
    def names(n_radii: int) -> tuple[str, ...]:
        return ("log_points", "extent0_mm", "extent1_mm", "extent2_mm", "log_hull_cm3",
                *(f"log_beta0_r{i}" for i in range(n_radii)),
                *(f"log_beta1_r{i}" for i in range(n_radii)))


def cloud_features(cloud: NDArray[np.floating], beta0: Sequence[int], beta1: Sequence[int],
                   seed: int = 0) -> CloudFeatures:
    pts = np.asarray(cloud, dtype=np.float64)
    n = pts.shape[0]
    if n < 4:
        return CloudFeatures(n, (0.0, 0.0, 0.0), 0.0, tuple(beta0), tuple(beta1))
    centred = pts - pts.mean(axis=0)
    ev = np.sort(np.linalg.eigvalsh(centred.T @ centred / n))[::-1]
    ext = tuple(float(math.sqrt(max(v, 0.0))) for v in ev)
    sample = pts
    if n > HULL_SAMPLE:
        sample = pts[np.random.default_rng(seed).choice(n, HULL_SAMPLE, replace=False)]
    try:
        from scipy.spatial import ConvexHull

        vol = float(ConvexHull(sample).volume)
    except Exception:  # flat or degenerate clouds have no 3-D hull (qhull raises)
        vol = 0.0
    return CloudFeatures(n, (ext[0], ext[1], ext[2]), vol, tuple(beta0), tuple(beta1))


GEOMETRY_NAMES = ("facing_share", "facing_mean", "side_share", "projected_cm2",
                  "facing_projected_cm2", "grazing_share", "frontal_share", "depth_std_mm",
                  "width_mm", "height_mm", "coarse_projected_cm2")
AREA_NAMES = ("log_seen_area", "log_opposite_area", "opposite_area_share", "seen_area_share",
              "log_opposite_grazing_area", "log_seen_grazing_area", "log_silhouette_area")
DIRECTIONAL_NAMES = (*GEOMETRY_NAMES, *AREA_NAMES)
#: Incidence cosines below this count as this one in the area weights (a grazing point's
#: 1 / cos would otherwise dominate a sum on a noisy normal).
INCIDENCE_FLOOR = 0.35
GRAZING_COS = 0.3
PROJECTION_CELL_M = 0.004
COARSE_CELL_M = 0.008


def image_axes(direction: NDArray[np.float64]) -> tuple[NDArray[np.float64],
                                                        NDArray[np.float64]]:
    """Two unit vectors spanning the plane normal to ``direction``."""
    d = direction / np.linalg.norm(direction)
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(d, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(d, u)


def projected_area_m2(points: NDArray[np.float64], direction: NDArray[np.float64],
                      cell_m: float = PROJECTION_CELL_M) -> float:
    """Area of the cells (``cell_m`` squares) that ``points`` occupy when projected along
    ``direction`` onto the plane through the centre normal to it."""
    if points.shape[0] == 0:
        return 0.0
    u, v = image_axes(direction)
    ij = np.floor(np.stack([points @ u, points @ v], axis=1) / cell_m).astype(np.int64)
    keys = (ij[:, 0] + (1 << 20)) * (1 << 21) + (ij[:, 1] + (1 << 20))
    return float(np.unique(keys).size) * cell_m * cell_m


def area_features(normals: NDArray[np.floating], camera_dirs: NDArray[np.floating],
                  directions: NDArray[np.float64]) -> NDArray[np.float64]:
    """(A, len(AREA_NAMES)) per candidate direction ``d``: the known surface's area as
    ``d`` would see it, from the points' ``normals`` and the directions towards the
    cameras that saw them (``camera_dirs``: (N, 3), or (3,) for one view); see the
    module. Columns: log of the area seen again, log of the area facing ``-d`` (the
    estimate of new surface), their shares of the known area, the logs of both
    restricted to grazing incidence (cos < ``GRAZING_COS``: sparse, fragmenting
    samples), and the log of their sum (the silhouette's estimate). Areas in pixel units
    of the cameras that saw them."""
    n = np.asarray(normals, dtype=np.float64)
    if n.shape[0] == 0:
        return np.zeros((directions.shape[0], len(AREA_NAMES)))
    cams = np.broadcast_to(np.asarray(camera_dirs, dtype=np.float64), n.shape)
    w = 1.0 / np.clip(np.einsum("ij,ij->i", n, cams), INCIDENCE_FLOOR, None)
    nd = n @ directions.T  # (N, A)
    seen = w @ np.clip(nd, 0.0, None)
    opposite = w @ np.clip(-nd, 0.0, None)
    seen_grazing = w @ ((nd > 0.0) & (nd < GRAZING_COS))
    opposite_grazing = w @ ((nd < 0.0) & (nd > -GRAZING_COS))
    total = float(w.sum())
    return np.stack([np.log1p(seen), np.log1p(opposite), opposite / total, seen / total,
                     np.log1p(opposite_grazing), np.log1p(seen_grazing),
                     np.log1p(seen + opposite)], axis=1)


def directional_features(cloud: NDArray[np.floating], normals: NDArray[np.floating],
                         directions: NDArray[np.float64],
                         camera_dirs: NDArray[np.floating]) -> NDArray[np.float64]:
    """(A, F) per candidate direction (:data:`DIRECTIONAL_NAMES`): share of points facing
    it, mean facing cosine, share of points on its side of the centre, the projected area
    of the cloud seen along it and of its points facing it (cm^2; what of the known
    surface it would see again), the shares seen at a grazing angle and frontally, the
    cloud's depth spread along it and its extents across it (mm), and the projected area
    on a coarser grid; then :func:`area_features` (``camera_dirs``: towards the camera
    that saw each point, (N, 3), or (3,) for one view)."""
    if len(cloud) == 0:
        return np.zeros((directions.shape[0], len(DIRECTIONAL_NAMES)))
    pts = np.asarray(cloud, dtype=np.float64)
    nd = np.asarray(normals, dtype=np.float64) @ directions.T  # (N, A)
    pd = pts @ directions.T
    facing = nd > FACING_COS
    area = np.array([projected_area_m2(pts, d) for d in directions]) * 1e4
    coarse = np.array([projected_area_m2(pts, d, COARSE_CELL_M) for d in directions]) * 1e4
    facing_area = np.array([projected_area_m2(pts[facing[:, a]], directions[a])
                            for a in range(directions.shape[0])]) * 1e4
    extents = []
    for d in directions:
        u, v = image_axes(d)
        extents.append((1000.0 * float(np.std(pts @ u)), 1000.0 * float(np.std(pts @ v))))
    ext = np.sort(np.array(extents), axis=1)[:, ::-1]  # larger first
    return np.stack([facing.mean(axis=0), np.clip(nd, 0.0, None).mean(axis=0),
                     (pd > 0.0).mean(axis=0), area, facing_area,
                     ((nd > 0.0) & (nd < FACING_COS)).mean(axis=0), (nd > 0.8).mean(axis=0),
                     1000.0 * pd.std(axis=0), ext[:, 0], ext[:, 1], coarse,
                     *area_features(normals, camera_dirs, directions).T], axis=1)
