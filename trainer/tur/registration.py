"""TUR, step 2: ICP refinement of one view against a target, with an acceptance check.

open3d's legacy point-to-plane ICP (``o3d.pipelines.registration.registration_icp``; the
tensor API is ~30x slower on this CPU) with a Tukey robust kernel, on *registration
clouds*: each view voxel-downsampled to ``icp_voxel_m`` with normals estimated once
(:func:`prepare`) and carried along by rigid transforms, so a view can be a source and a
target many times for the price of one normal estimation. The registered transform is
then applied to the full view.

A registration is *accepted* only when all checks pass, else it is rejected with a
reason and the caller falls back to the kinematic transform:

* ``fitness`` (fraction of source points within ``check_distance_m`` of the target
  after alignment) >= ``min_fitness``;
* ``inlier_rmse_m`` (ICP's RMSE over correspondences within ``max_correspondence_m``)
  <= ``max_rmse_m``;
* the correction (the ICP result relative to the initial guess) is within
  ``max_correction_deg`` and ``max_correction_m``: the kinematics are good to a few
  degrees / millimetres, a larger jump means ICP locked onto the wrong structure.

An accepted outcome carries the 6x6 information matrix of the alignment (for the pose
graph), computed from the check's correspondences (as open3d's
``get_information_matrix_from_point_clouds``, without a second KD-tree).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trainer.errors import ConfigError
from trainer.tur.transform import rotation_angle_deg, translation_m


@dataclass(frozen=True)
class RegistrationConfig:
    """ICP parameters and acceptance thresholds (lengths in metres)."""

    max_correspondence_m: float = 0.008
    max_iterations: int = 20
    relative_fitness: float = 1e-6  # ICP convergence criteria
    relative_rmse: float = 1e-6
    normal_radius_m: float = 0.004
    normal_max_nn: int = 30
    robust_kernel_m: float | None = 0.002  # Tukey loss scale (None: plain least squares)
    icp_voxel_m: float | None = 0.0015  # registration clouds are voxel-downsampled to this
    # left out of registration clouds: points this close to the yaw axis (the rod the
    # object hangs from sits there and does not follow the object's bending); None: keep
    exclude_axis_radius_m: float | None = 0.005
    check_distance_m: float = 0.002
    min_fitness: float = 0.3
    max_rmse_m: float = 0.003
    max_correction_deg: float = 10.0
    max_correction_m: float = 0.015
    min_points: int = 100

    def __post_init__(self) -> None:
        for name in (
            "max_correspondence_m",
            "normal_radius_m",
            "check_distance_m",
            "max_rmse_m",
            "max_correction_m",
        ):
            if not getattr(self, name) > 0:
                raise ConfigError(f"registration.{name} must be > 0, got {getattr(self, name)}")
        if self.max_iterations < 1:
            raise ConfigError(
                f"registration.max_iterations must be >= 1, got {self.max_iterations}"
            )
        if not 0 <= self.min_fitness <= 1:
            raise ConfigError(f"registration.min_fitness must be in [0, 1], got {self.min_fitness}")
        if self.exclude_axis_radius_m is not None and not self.exclude_axis_radius_m > 0:
            raise ConfigError(
                "registration.exclude_axis_radius_m must be > 0 or None, got "
                f"{self.exclude_axis_radius_m}"
            )
        if self.icp_voxel_m is not None and not self.icp_voxel_m > 0:
            raise ConfigError(
                f"registration.icp_voxel_m must be > 0 or None, got {self.icp_voxel_m}"
            )


@dataclass(frozen=True)
class RegistrationOutcome:
    """Result of one ICP run: ``transformation`` maps the source onto the target."""

    transformation: NDArray[np.float64]  # 4x4 (identity-based correction when rejected)
    fitness: float
    inlier_rmse_m: float
    correction_deg: float
    correction_m: float
    accepted: bool
    reason: str = ""  # why it was rejected ("" when accepted)
    information: NDArray[np.float64] | None = None  # 6x6, of an accepted alignment


class PreparedCloud:
    """The registration cloud of a view: an open3d cloud (voxel-downsampled when
    ``icp_voxel_m`` is set) with normals, estimated once; cheap to transform and reuse."""

    def __init__(self, pcd: Any) -> None:
        self.pcd = pcd
        self._tree: Any = None

    def __len__(self) -> int:
        return len(self.pcd.points)

    @property
    def points(self) -> NDArray[np.float64]:
        return np.asarray(self.pcd.points)

    def tree(self) -> Any:
        """A scipy KD-tree of the points, built on first use and kept (as a target, a
        view is checked against several times)."""
        if self._tree is None:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.points)
        return self._tree

    def transformed(self, T: NDArray[np.float64]) -> PreparedCloud:
        """A copy moved by ``T`` (normals rotated with it)."""
        import copy

        return PreparedCloud(copy.deepcopy(self.pcd).transform(T))


def to_o3d(points: NDArray[np.floating[Any]]) -> Any:
    """An (N, 3) array as an open3d legacy PointCloud (float64)."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64))
    return pcd


def estimate_normals(
    pcd: Any, cfg: RegistrationConfig, viewpoint_m: NDArray[np.float64] | None = None
) -> None:
    """Normals by local PCA (hybrid radius / k search), optionally oriented to a viewpoint."""
    import open3d as o3d

    pcd.estimate_normals(
        o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.normal_radius_m, max_nn=cfg.normal_max_nn)
    )
    if viewpoint_m is not None:
        pcd.orient_normals_towards_camera_location(np.asarray(viewpoint_m, dtype=np.float64))


AXES = {"x": 0, "y": 1, "z": 2}


def axis_mask(points: NDArray[np.floating[Any]], axis: str, radius_m: float) -> NDArray[np.bool_]:
    """True for points farther than ``radius_m`` from the coordinate axis ``axis``
    (through the origin)."""
    if axis not in AXES:
        raise ConfigError(f"axis must be one of x, y, z, got {axis!r}")
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    others = [i for i in range(3) if i != AXES[axis]]
    return np.asarray(np.hypot(pts[:, others[0]], pts[:, others[1]]) > radius_m)


def prepare(
    points: NDArray[np.floating[Any]],
    cfg: RegistrationConfig,
    viewpoint_m: NDArray[np.float64] | None = None,
    exclude_axis: str | None = None,
) -> PreparedCloud:
    """The registration cloud of a view (object frame): points near ``exclude_axis``
    dropped (when ``cfg.exclude_axis_radius_m`` is set), voxel-downsampled to
    ``icp_voxel_m`` (if set), normals estimated once (oriented towards ``viewpoint_m``,
    e.g. the camera position in the same frame, when given)."""
    pts = np.asarray(points)
    if exclude_axis is not None and cfg.exclude_axis_radius_m is not None and len(pts):
        pts = pts[axis_mask(pts, exclude_axis, cfg.exclude_axis_radius_m)]
    pcd = to_o3d(pts)
    if cfg.icp_voxel_m is not None and len(pcd.points):
        pcd = pcd.voxel_down_sample(cfg.icp_voxel_m)
    if len(pcd.points):
        estimate_normals(pcd, cfg, viewpoint_m)
    return PreparedCloud(pcd)


def _rejected(
    reason: str,
    fitness: float = 0.0,
    rmse: float = float("inf"),
    T: NDArray[np.float64] | None = None,
    init: NDArray[np.float64] | None = None,
) -> RegistrationOutcome:
    corr = np.eye(4) if T is None or init is None else T @ np.linalg.inv(init)
    return RegistrationOutcome(
        transformation=np.eye(4) if init is None else init.copy(),
        fitness=fitness,
        inlier_rmse_m=rmse,
        correction_deg=rotation_angle_deg(corr),
        correction_m=translation_m(corr),
        accepted=False,
        reason=reason,
    )


def register(
    source: PreparedCloud,
    target: PreparedCloud,
    cfg: RegistrationConfig,
    init: NDArray[np.float64] | None = None,
) -> RegistrationOutcome:
    """Point-to-plane ICP of ``source`` onto ``target`` (which must carry normals),
    starting from ``init`` (identity: the kinematic guess), then the acceptance check.

    A rejected outcome's ``transformation`` is ``init`` (the fallback)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    init_T = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)
    if len(source.pcd.points) < cfg.min_points or len(target) < cfg.min_points:
        return _rejected(
            f"too few points (source {len(source.pcd.points)}, target {len(target)}; "
            f"need {cfg.min_points})",
            init=init_T,
        )
    if not target.pcd.has_normals():
        raise ConfigError("the registration target has no normals: build it with prepare()")
    estimation = (
        reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=cfg.robust_kernel_m))
        if cfg.robust_kernel_m is not None
        else reg.TransformationEstimationPointToPlane()
    )
    result = reg.registration_icp(
        source.pcd,
        target.pcd,
        cfg.max_correspondence_m,
        init_T,
        estimation,
        reg.ICPConvergenceCriteria(
            relative_fitness=cfg.relative_fitness,
            relative_rmse=cfg.relative_rmse,
            max_iteration=cfg.max_iterations,
        ),
    )
    T = np.asarray(result.transformation, dtype=np.float64)
    rmse = float(result.inlier_rmse) if len(result.correspondence_set) else float("inf")
    fitness, matched = _check_from_correspondences(
        source, target, T, result.correspondence_set, cfg.check_distance_m
    )
    corr = T @ np.linalg.inv(init_T)
    corr_deg, corr_m = rotation_angle_deg(corr), translation_m(corr)
    reasons = []
    if not np.all(np.isfinite(T)):
        reasons.append("non-finite transform")
    if fitness < cfg.min_fitness:
        reasons.append(f"fitness {fitness:.3f} < {cfg.min_fitness}")
    if not rmse <= cfg.max_rmse_m:
        reasons.append(f"rmse {rmse * 1e3:.2f} mm > {cfg.max_rmse_m * 1e3:.2f} mm")
    if corr_deg > cfg.max_correction_deg:
        reasons.append(f"rotation correction {corr_deg:.1f} deg > {cfg.max_correction_deg}")
    if corr_m > cfg.max_correction_m:
        reasons.append(
            f"translation correction {corr_m * 1e3:.1f} mm > {cfg.max_correction_m * 1e3:.1f} mm"
        )
    if reasons:
        return _rejected("; ".join(reasons), fitness, rmse, T, init_T)
    info = information_from_points(target.points[matched])
    return RegistrationOutcome(T, fitness, rmse, corr_deg, corr_m, True, information=info)


def _check_from_correspondences(
    source: PreparedCloud,
    target: PreparedCloud,
    T: NDArray[np.float64],
    pairs: Any,
    distance_m: float,
) -> tuple[float, NDArray[np.int64]]:
    """:func:`check_alignment` from ICP's final correspondences (each source point's
    nearest target point within ``max_correspondence_m`` >= ``distance_m``, at the final
    transform), without another nearest-neighbour search."""
    cs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if len(source) == 0 or len(cs) == 0:
        return 0.0, np.zeros(0, dtype=np.int64)
    moved = source.points[cs[:, 0]] @ T[:3, :3].T + T[:3, 3]
    d = np.linalg.norm(moved - target.points[cs[:, 1]], axis=1)
    ok = d <= distance_m
    return float(ok.sum()) / len(source), cs[ok, 1]


def check_alignment(
    source: PreparedCloud, target: PreparedCloud, T: NDArray[np.float64], distance_m: float
) -> tuple[float, NDArray[np.int64]]:
    """Fraction of ``T @ source`` points within ``distance_m`` of the target, and the
    target indices of those correspondences (nearest neighbours; a KD-tree search)."""
    if len(source) == 0 or len(target) == 0:
        return 0.0, np.zeros(0, dtype=np.int64)
    moved = source.points @ T[:3, :3].T + T[:3, 3]
    d, idx = target.tree().query(moved, k=1, distance_upper_bound=distance_m)
    ok = np.isfinite(d)
    return float(ok.mean()), np.asarray(idx[ok], dtype=np.int64)


def information_from_points(target_points: NDArray[np.float64]) -> NDArray[np.float64]:
    """6x6 information matrix of an alignment from its matched target points:
    ``sum G^T G`` with ``G = [-[q]x | I]`` (rotation first, as open3d's pose graph)."""
    q = np.asarray(target_points, dtype=np.float64).reshape(-1, 3)
    x, y, z = q[:, 0], q[:, 1], q[:, 2]
    zero, one = np.zeros(len(q)), np.ones(len(q))
    G = np.stack(
        [
            np.stack([zero, z, -y, one, zero, zero], axis=1),
            np.stack([-z, zero, x, zero, one, zero], axis=1),
            np.stack([y, -x, zero, zero, zero, one], axis=1),
        ],
        axis=1,
    )  # (M, 3, 6)
    return np.asarray(np.einsum("mki,mkj->ij", G, G))


def information_matrix_open3d(
    source: PreparedCloud, target: PreparedCloud, distance_m: float, T: NDArray[np.float64]
) -> NDArray[np.float64]:
    """open3d's information matrix of an alignment (for checks of the one above)."""
    import open3d as o3d

    info = o3d.pipelines.registration.get_information_matrix_from_point_clouds(
        source.pcd, target.pcd, distance_m, T
    )
    return np.asarray(info, dtype=np.float64)
