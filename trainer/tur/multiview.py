"""TUR, step 3: registering many views of one object into a common object frame.

Every view starts at its kinematic pose (:mod:`trainer.tur.transform`); registration
finds a small *correction* ``X_i`` (a rigid transform in the object frame), so the
registered cloud is ``X_i @ object_from_camera_i`` applied to the camera-frame points.
A view whose registration fails the check keeps ``X_i = I`` (the kinematic transform)
and is counted in the report, never silently accepted.

Modes
-----
``global`` (default): every view is registered once into one frame, so the union of
any two registered views is a plain concatenation (200 registrations per object, not
19,900 unions to register). Two methods, which agree within their accuracy:

* ``posegraph`` (default): ICP between each view and its nearest views (by viewing
  direction), then a pose-graph optimisation (open3d ``global_optimization``,
  Levenberg-Marquardt with line-process pruning of inconsistent edges). Each view is
  also tied to the kinematic frame by a weak prior edge (``prior_weight`` times the mean
  ICP information), which fixes the gauge and keeps a view without accepted edges at
  its kinematic pose.
* ``reference``: each view is registered to a reference model, the voxel-filtered union
  of all views at their current poses (first the kinematic union), for
  ``reference_rounds`` rounds.

``pairwise`` (the paper's TUR): views in the given order, each registered to the
growing union of the registered views before it (``pairwise_target="union"``) or to the
previous view (``"previous"``). Errors accumulate along the order.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from recordings.rig import RigGeometry
from trainer.errors import ConfigError
from trainer.tur import defaults
from trainer.tur.registration import (
    PreparedCloud,
    RegistrationConfig,
    RegistrationOutcome,
    estimate_normals,
    prepare,
    register,
)
from trainer.tur.transform import (
    camera_position_object_m,
    kinematic_transform,
    rotation_angle_deg,
    to_object_frame,
    translation_m,
)

log = logging.getLogger(__name__)

MODES = ("global", "pairwise")
GLOBAL_METHODS = ("posegraph", "reference")
PAIRWISE_TARGETS = ("union", "previous")


@dataclass(frozen=True)
class MultiviewConfig:
    """How the views of one object are registered together."""

    mode: str = defaults.REGISTRATION_MODE  # "global" | "pairwise"
    global_method: str = "posegraph"  # "posegraph" | "reference"
    neighbours: int = 3  # posegraph: ICP edges to this many nearest views (per view)
    max_edge_angle_deg: float = 40.0  # posegraph: no edge between views further apart
    prior_weight: float = 1e-3  # posegraph: weight of the kinematic prior edges
    edge_prune_threshold: float = 0.25  # posegraph: line-process pruning threshold
    reference_rounds: int = 3  # reference: rounds over all views
    reference_neighbours: int = 6  # reference: a view's model is its nearest views ...
    reference_angle_deg: float = 60.0  # ... within this angle
    reference_voxel_m: float = 0.0015  # reference / pairwise union target voxel
    pairwise_target: str = "union"  # pairwise: "union" (the paper) or "previous"

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"registration mode must be one of {MODES}, got {self.mode!r}")
        if self.global_method not in GLOBAL_METHODS:
            raise ConfigError(
                f"global method must be one of {GLOBAL_METHODS}, got {self.global_method!r}"
            )
        if self.pairwise_target not in PAIRWISE_TARGETS:
            raise ConfigError(
                f"pairwise target must be one of {PAIRWISE_TARGETS}, got {self.pairwise_target!r}"
            )
        if self.neighbours < 1:
            raise ConfigError(f"neighbours must be >= 1, got {self.neighbours}")
        if self.reference_neighbours < 1:
            raise ConfigError(f"reference_neighbours must be >= 1, got {self.reference_neighbours}")
        if self.reference_rounds < 1:
            raise ConfigError(f"reference_rounds must be >= 1, got {self.reference_rounds}")
        if not self.reference_voxel_m > 0:
            raise ConfigError(f"reference_voxel_m must be > 0, got {self.reference_voxel_m}")


@dataclass(frozen=True)
class ViewInput:
    """One view to register: a camera-frame cloud and the pose it was taken at."""

    key: int  # the caller's identifier, returned in the results
    points_camera_m: NDArray[np.float32]
    yaw_ticks: float
    pitch_ticks: float
    rig: RigGeometry

    @property
    def kinematic(self) -> NDArray[np.float64]:
        return kinematic_transform(self.rig, self.yaw_ticks, self.pitch_ticks)

    def object_points(self) -> NDArray[np.float32]:
        return to_object_frame(self.points_camera_m, self.rig, self.yaw_ticks, self.pitch_ticks)

    def camera_position_m(self) -> NDArray[np.float64]:
        return camera_position_object_m(self.rig, self.yaw_ticks, self.pitch_ticks)

    def prepared(self, cfg: RegistrationConfig) -> PreparedCloud:
        """The view's registration cloud (kinematic object frame; the rod on the
        recorded yaw axis left out, see ``RegistrationConfig.exclude_axis_radius_m``)."""
        return prepare(
            self.object_points(),
            cfg,
            self.camera_position_m(),
            exclude_axis=self.rig.yaw.rotation_axis,
        )


@dataclass(frozen=True)
class ViewRegistration:
    """Where one view ended up: ``transform = correction @ kinematic`` (camera -> object)."""

    key: int
    kinematic: NDArray[np.float64]
    correction: NDArray[np.float64]
    fallback: bool  # True: no accepted registration, the kinematic transform is used
    fitness: float  # mean fitness of its accepted registrations (nan: none)
    rmse_m: float
    reason: str = ""

    @property
    def transform(self) -> NDArray[np.float64]:
        return np.asarray(self.correction @ self.kinematic)

    @property
    def correction_deg(self) -> float:
        return rotation_angle_deg(self.correction)

    @property
    def correction_m(self) -> float:
        return translation_m(self.correction)


@dataclass(frozen=True)
class RejectedRegistration:
    source_key: int
    target_key: int  # -1: a reference model or the growing union
    reason: str


@dataclass(frozen=True)
class MultiviewReport:
    """Counts of one multi-view registration, for logs and the view store's index."""

    mode: str
    method: str
    n_views: int
    n_registrations: int
    n_rejected: int
    n_pruned: int
    fallback_keys: tuple[int, ...]
    duration_s: float
    rejected: tuple[RejectedRegistration, ...] = field(default=())

    @property
    def n_fallback(self) -> int:
        return len(self.fallback_keys)

    def summary(self) -> str:
        return (
            f"{self.mode}/{self.method}: {self.n_views} views, {self.n_registrations} "
            f"registrations ({self.n_rejected} rejected, {self.n_pruned} pruned), "
            f"{self.n_fallback} views on the kinematic transform, {self.duration_s:.1f} s"
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "method": self.method,
            "n_views": self.n_views,
            "n_registrations": self.n_registrations,
            "n_rejected": self.n_rejected,
            "n_pruned": self.n_pruned,
            "fallback_keys": list(self.fallback_keys),
            "duration_s": self.duration_s,
            "rejected": [[r.source_key, r.target_key, r.reason] for r in self.rejected],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MultiviewReport:
        return cls(
            mode=str(d["mode"]),
            method=str(d["method"]),
            n_views=int(d["n_views"]),
            n_registrations=int(d["n_registrations"]),
            n_rejected=int(d["n_rejected"]),
            n_pruned=int(d["n_pruned"]),
            fallback_keys=tuple(int(k) for k in d["fallback_keys"]),
            duration_s=float(d["duration_s"]),
            rejected=tuple(
                RejectedRegistration(int(s), int(t), str(r)) for s, t, r in d.get("rejected", [])
            ),
        )


@dataclass(frozen=True)
class MultiviewResult:
    views: tuple[ViewRegistration, ...]  # in input order
    report: MultiviewReport

    def by_key(self) -> dict[int, ViewRegistration]:
        return {v.key: v for v in self.views}


# ------------------------------------------------------------------------------ helpers
def _progress(total: int, desc: str, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="reg", disable=None if enabled else True, leave=False)


def _within_bounds(X: NDArray[np.float64], cfg: RegistrationConfig) -> str:
    deg, m = rotation_angle_deg(X), translation_m(X)
    if deg > cfg.max_correction_deg or m > cfg.max_correction_m:
        return (
            f"correction {deg:.1f} deg / {m * 1e3:.1f} mm exceeds "
            f"{cfg.max_correction_deg} deg / {cfg.max_correction_m * 1e3:.1f} mm"
        )
    return ""


def _prepare_all(views: Sequence[ViewInput], cfg: RegistrationConfig) -> list[PreparedCloud]:
    return [v.prepared(cfg) for v in views]


def _merge(
    clouds: Sequence[PreparedCloud], voxel_m: float, cfg: RegistrationConfig, renormals: bool
) -> PreparedCloud:
    """Voxel-filtered union of prepared clouds; normals averaged (or re-estimated)."""
    import open3d as o3d

    merged = o3d.geometry.PointCloud()
    for c in clouds:
        merged += c.pcd
    merged = merged.voxel_down_sample(voxel_m)
    if renormals:
        estimate_normals(merged, cfg)
    else:
        merged.normalize_normals()
    return PreparedCloud(merged)


def view_directions(views: Sequence[ViewInput]) -> NDArray[np.float64]:
    """(n, 3) unit vectors from the object centre towards each view's camera."""
    d = np.array([v.camera_position_m() for v in views], dtype=np.float64).reshape(-1, 3)
    return np.asarray(d / np.linalg.norm(d, axis=1, keepdims=True))


def _nearest(views: Sequence[ViewInput], k: int, max_angle_deg: float) -> list[list[int]]:
    """For each view, the indices of its k nearest other views within the angle."""
    n = len(views)
    if n < 2:
        return [[] for _ in range(n)]
    d = view_directions(views)
    cos = np.clip(d @ d.T, -1.0, 1.0)
    np.fill_diagonal(cos, -2.0)
    min_cos = math.cos(math.radians(max_angle_deg))
    out = []
    for i in range(n):
        order = np.argsort(-cos[i], kind="stable")[: min(k, n - 1)]
        out.append([int(j) for j in order if cos[i, j] >= min_cos])
    return out


def neighbour_edges(
    views: Sequence[ViewInput], k: int, max_angle_deg: float
) -> list[tuple[int, int]]:
    """Unordered pairs (i < j) linking each view to its k nearest views by viewing
    direction, within ``max_angle_deg``."""
    edges = {
        (min(i, j), max(i, j))
        for i, near in enumerate(_nearest(views, k, max_angle_deg))
        for j in near
    }
    return sorted(edges)


def _finish(
    views: Sequence[ViewInput],
    corrections: Sequence[NDArray[np.float64]],
    outcomes: Sequence[Sequence[RegistrationOutcome]],
    reasons: Sequence[str],
    cfg: RegistrationConfig,
) -> tuple[list[ViewRegistration], tuple[int, ...]]:
    """Per-view results: a view with a reason (or an out-of-bounds correction) falls
    back to the kinematic transform."""
    regs: list[ViewRegistration] = []
    fallback: list[int] = []
    for v, X_opt, outs, why in zip(views, corrections, outcomes, reasons, strict=True):
        reason = why or _within_bounds(X_opt, cfg)
        X = np.eye(4) if reason else X_opt
        if reason:
            fallback.append(v.key)
        ok = [o for o in outs if o.accepted]
        fit = float(np.mean([o.fitness for o in ok])) if ok else float("nan")
        rmse = float(np.mean([o.inlier_rmse_m for o in ok])) if ok else float("nan")
        regs.append(
            ViewRegistration(v.key, v.kinematic, np.asarray(X), bool(reason), fit, rmse, reason)
        )
    return regs, tuple(fallback)


def _done(regs: list[ViewRegistration], report: MultiviewReport) -> MultiviewResult:
    if report.n_fallback or report.n_rejected:
        log.warning("registration: %s", report.summary())
    else:
        log.info("registration: %s", report.summary())
    return MultiviewResult(tuple(regs), report)


# ------------------------------------------------------------------------------ modes
def register_views(
    views: Sequence[ViewInput],
    reg_cfg: RegistrationConfig | None = None,
    cfg: MultiviewConfig | None = None,
    progress: bool = False,
) -> MultiviewResult:
    """Register ``views`` (of one object) into a common object frame."""
    reg_cfg = reg_cfg or RegistrationConfig()
    cfg = cfg or MultiviewConfig()
    keys = [v.key for v in views]
    if len(set(keys)) != len(keys):
        raise ConfigError("view keys must be unique")
    if cfg.mode == "pairwise":
        return _pairwise(views, reg_cfg, cfg, progress)
    if cfg.global_method == "reference":
        return _reference(views, reg_cfg, cfg, progress)
    return _posegraph(views, reg_cfg, cfg, progress)


def _pairwise(
    views: Sequence[ViewInput], reg_cfg: RegistrationConfig, cfg: MultiviewConfig, progress: bool
) -> MultiviewResult:
    t0 = time.perf_counter()
    n = len(views)
    corrections: list[NDArray[np.float64]] = [np.eye(4) for _ in range(n)]
    outcomes: list[list[RegistrationOutcome]] = [[] for _ in range(n)]
    reasons = [""] * n
    rejected: list[RejectedRegistration] = []
    target: PreparedCloud | None = None
    with _progress(max(n - 1, 0), "pairwise ICP", progress) as bar:
        for i, v in enumerate(views):
            prepared = v.prepared(reg_cfg)
            if target is not None:
                out = register(prepared, target, reg_cfg)
                outcomes[i].append(out)
                if out.accepted:
                    corrections[i] = out.transformation
                else:
                    reasons[i] = out.reason
                    tkey = views[i - 1].key if cfg.pairwise_target == "previous" else -1
                    rejected.append(RejectedRegistration(v.key, tkey, out.reason))
                bar.update(1)
            placed = prepared.transformed(corrections[i])
            if cfg.pairwise_target == "previous" or target is None:
                target = placed
            else:
                target = _merge([target, placed], cfg.reference_voxel_m, reg_cfg, renormals=False)
    regs, fallback = _finish(views, corrections, outcomes, reasons, reg_cfg)
    report = MultiviewReport(
        mode="pairwise",
        method=cfg.pairwise_target,
        n_views=n,
        n_registrations=max(n - 1, 0),
        n_rejected=len(rejected),
        n_pruned=0,
        duration_s=time.perf_counter() - t0,
        rejected=tuple(rejected),
        fallback_keys=fallback,
    )
    return _done(regs, report)


def _mean_rigid(Xs: Sequence[NDArray[np.float64]]) -> NDArray[np.float64]:
    """The rigid transform nearest to the mean of ``Xs`` (rotation projected by SVD)."""
    M = np.mean([X[:3, :3] for X in Xs], axis=0)
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    G = np.eye(4)
    G[:3, :3] = R
    G[:3, 3] = np.mean([X[:3, 3] for X in Xs], axis=0)
    return G


def _reference(
    views: Sequence[ViewInput], reg_cfg: RegistrationConfig, cfg: MultiviewConfig, progress: bool
) -> MultiviewResult:
    """Each view to the union of its overlapping neighbours (leave-one-out: a reference
    that contains the view itself pins it where it is), updated in place, for
    ``reference_rounds`` rounds; the mean correction is removed after each round."""
    t0 = time.perf_counter()
    n = len(views)
    prepared = _prepare_all(views, reg_cfg)
    near = _nearest(views, cfg.reference_neighbours, cfg.reference_angle_deg)
    corrections: list[NDArray[np.float64]] = [np.eye(4) for _ in range(n)]
    placed = list(prepared)
    outcomes: list[list[RegistrationOutcome]] = [[] for _ in range(n)]
    reasons = [""] * n
    rejected: list[RejectedRegistration] = []
    with _progress(n * cfg.reference_rounds, "ICP to reference", progress) as bar:
        for _round in range(cfg.reference_rounds):
            rejected = []
            for i in range(n):
                others = [placed[j] for j in near[i]]
                bar.update(1)
                if not others:
                    outcomes[i], reasons[i] = [], "no overlapping view"
                    rejected.append(RejectedRegistration(views[i].key, -1, reasons[i]))
                    continue
                model = _merge(others, cfg.reference_voxel_m, reg_cfg, renormals=False)
                out = register(prepared[i], model, reg_cfg, init=corrections[i])
                outcomes[i] = [out]
                reasons[i] = "" if out.accepted else out.reason
                if out.accepted:
                    corrections[i] = out.transformation
                    placed[i] = prepared[i].transformed(corrections[i])
                else:
                    rejected.append(RejectedRegistration(views[i].key, -1, out.reason))
            ok = [X for X, r in zip(corrections, reasons, strict=True) if not r]
            if ok:
                G_inv = np.linalg.inv(_mean_rigid(ok))
                corrections = [
                    G_inv @ X if not r else X for X, r in zip(corrections, reasons, strict=True)
                ]
                placed = [p.transformed(X) for p, X in zip(prepared, corrections, strict=True)]
    regs, fallback = _finish(views, corrections, outcomes, reasons, reg_cfg)
    report = MultiviewReport(
        mode="global",
        method="reference",
        n_views=n,
        n_registrations=n * cfg.reference_rounds,
        n_rejected=len(rejected),
        n_pruned=0,
        duration_s=time.perf_counter() - t0,
        rejected=tuple(rejected),
        fallback_keys=fallback,
    )
    return _done(regs, report)


def _posegraph(
    views: Sequence[ViewInput], reg_cfg: RegistrationConfig, cfg: MultiviewConfig, progress: bool
) -> MultiviewResult:
    import open3d as o3d

    reg = o3d.pipelines.registration
    t0 = time.perf_counter()
    n = len(views)
    prepared = _prepare_all(views, reg_cfg)
    edges = neighbour_edges(views, cfg.neighbours, cfg.max_edge_angle_deg)
    outcomes: list[list[RegistrationOutcome]] = [[] for _ in range(n)]
    accepted: list[tuple[int, int, NDArray[np.float64], NDArray[np.float64]]] = []
    rejected: list[RejectedRegistration] = []
    with _progress(len(edges), "ICP edges", progress) as bar:
        for i, j in edges:
            out = register(prepared[i], prepared[j], reg_cfg)
            outcomes[i].append(out)
            outcomes[j].append(out)
            if out.accepted and out.information is not None:
                accepted.append((i, j, out.transformation, out.information))
            else:
                rejected.append(RejectedRegistration(views[i].key, views[j].key, out.reason))
            bar.update(1)

    corrections: list[NDArray[np.float64]] = [np.eye(4) for _ in range(n)]
    n_pruned = 0
    surviving: set[tuple[int, int]] = set()
    if accepted:
        graph = reg.PoseGraph()
        graph.nodes.append(reg.PoseGraphNode(np.eye(4)))  # node 0: the kinematic object frame
        for _ in range(n):
            graph.nodes.append(reg.PoseGraphNode(np.eye(4)))
        prior = cfg.prior_weight * np.mean([a[3] for a in accepted], axis=0)
        for i in range(n):
            graph.edges.append(reg.PoseGraphEdge(i + 1, 0, np.eye(4), prior, uncertain=False))
        for i, j, T, info in accepted:
            graph.edges.append(reg.PoseGraphEdge(i + 1, j + 1, T, info, uncertain=True))
        option = reg.GlobalOptimizationOption(
            max_correspondence_distance=reg_cfg.max_correspondence_m,
            edge_prune_threshold=cfg.edge_prune_threshold,
            preference_loop_closure=1.0,
            reference_node=0,
        )
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            reg.global_optimization(
                graph,
                reg.GlobalOptimizationLevenbergMarquardt(),
                reg.GlobalOptimizationConvergenceCriteria(),
                option,
            )
        anchor_inv = np.linalg.inv(np.asarray(graph.nodes[0].pose))
        corrections = [anchor_inv @ np.asarray(graph.nodes[i + 1].pose) for i in range(n)]
        surviving = {
            (e.source_node_id - 1, e.target_node_id - 1) for e in graph.edges if e.uncertain
        }
        n_pruned = sum(1 for i, j, _, _ in accepted if (i, j) not in surviving)
        for i, j, _, _ in accepted:
            if (i, j) not in surviving:
                rejected.append(
                    RejectedRegistration(
                        views[i].key, views[j].key, "pruned by the pose-graph optimisation"
                    )
                )
    linked = {i for i, j in surviving} | {j for i, j in surviving}
    reasons = ["" if i in linked else "no accepted registration" for i in range(n)]
    regs, fallback = _finish(views, corrections, outcomes, reasons, reg_cfg)
    report = MultiviewReport(
        mode="global",
        method="posegraph",
        n_views=n,
        n_registrations=len(edges),
        n_rejected=len(rejected) - n_pruned,
        n_pruned=n_pruned,
        duration_s=time.perf_counter() - t0,
        rejected=tuple(rejected),
        fallback_keys=fallback,
    )
    return _done(regs, report)


def register_to_anchor(
    view: ViewInput, anchor: ViewInput, anchor_reg: ViewRegistration, reg_cfg: RegistrationConfig
) -> ViewRegistration:
    """Register an extra view of a bucket onto that bucket's registered representative
    (starting from the representative's correction: nearby poses have similar errors)."""
    src = view.prepared(reg_cfg)
    tgt = anchor.prepared(reg_cfg).transformed(anchor_reg.correction)
    out = register(src, tgt, reg_cfg, init=anchor_reg.correction)
    X = out.transformation if out.accepted else np.eye(4)
    reason = out.reason if not out.accepted else _within_bounds(X, reg_cfg)
    if reason:
        X = np.eye(4)
    return ViewRegistration(
        view.key,
        view.kinematic,
        np.asarray(X),
        bool(reason),
        out.fitness if out.accepted else float("nan"),
        out.inlier_rmse_m if out.accepted else float("nan"),
        reason,
    )
