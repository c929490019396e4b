"""The observation the benchmark's policy sees, from clouds and the poses they were taken
from, with the benchmark's own feature functions (:mod:`trainer.benchmark.features`).

* one view (:func:`observe_view`), as :func:`trainer.benchmark.data.view_features` makes
  a state of the single-step benchmark: normals oriented towards the camera at the
  view's read-back pose, the cloud's features with its Betti numbers, the directional
  features towards every bucket centre; the state's bucket is the pose's;
* a union of views (:func:`observe_union`), as the benchmark's multi-view episodes
  (:class:`trainer.benchmark.choosers.FeaturePolicyChooser`): the views concatenated, the
  normals of each view towards its own camera, per-point camera directions, the union's
  Betti numbers; the state's bucket is the last view's.

The views are in the object frame (see :func:`trainer.policy.predict.prepare_view`) and
float32, as the view store keeps them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from trainer.actions import ActionGrid
from trainer.benchmark.features import (
    action_directions,
    camera_direction,
    cloud_features,
    directional_features,
    view_normals,
)
from trainer.benchmark.methods import StateObservation
from trainer.errors import ConfigError
from trainer.policy.predict import BettiLike

BettiFn = Callable[[NDArray[np.float64], tuple[float, ...]], BettiLike]


@dataclass(frozen=True)
class PosedView:
    """One view in the object frame and the read-back pose it was taken from."""

    points_m: NDArray[np.float32]  # (N, 3), object frame
    yaw_ticks: float
    pitch_ticks: float


@dataclass(frozen=True)
class Observed:
    """An observation with what it was computed from."""

    observation: StateObservation
    beta0: tuple[int, ...]
    beta1: tuple[int, ...]
    n_points: int


def _bucket(grid: ActionGrid, yaw_ticks: float, pitch_ticks: float) -> int:
    a = grid.bucket_of(yaw_ticks, pitch_ticks)
    if a is None:
        ax = grid.pitch_axis
        raise ConfigError(f"pitch {pitch_ticks} ticks is outside the pitch limits "
                          f"{ax.min_ticks}..{ax.max_ticks}")
    return a


def view_normals_of(grid: ActionGrid, view: PosedView) -> NDArray[np.float32]:
    """The view's normals, oriented towards its camera (as the benchmark's views)."""
    return view_normals(view.points_m, camera_direction(grid, view.yaw_ticks, view.pitch_ticks))


def observe_view(grid: ActionGrid, view: PosedView, radii_m: tuple[float, ...],
                 betti_fn: BettiFn) -> Observed:
    """A single-view state (see the module)."""
    return observe_union(grid, [view], radii_m, betti_fn)


def observe_union(grid: ActionGrid, views: Sequence[PosedView], radii_m: tuple[float, ...],
                  betti_fn: BettiFn,
                  normals: Sequence[NDArray[np.float32]] | None = None) -> Observed:
    """The state of the union of ``views`` (the last one taken last); ``normals``: each
    view's from :func:`view_normals_of` when already computed."""
    if not views:
        raise ConfigError("an observation needs at least one view")
    last = _bucket(grid, views[-1].yaw_ticks, views[-1].pitch_ticks)
    cams = [camera_direction(grid, v.yaw_ticks, v.pitch_ticks) for v in views]
    if normals is None:
        normals = [view_normals(v.points_m, c) for v, c in zip(views, cams, strict=True)]
    if len(normals) != len(views):
        raise ConfigError(f"{len(normals)} normal arrays for {len(views)} views")
    pts = np.concatenate([np.asarray(v.points_m, dtype=np.float32) for v in views])
    b = betti_fn(np.asarray(pts, dtype=np.float64), tuple(radii_m))
    b0, b1 = tuple(int(x) for x in b.beta0), tuple(int(x) for x in b.beta1)
    cf = cloud_features(pts, b0, b1)
    dirs = action_directions(grid)
    if len(views) == 1:  # exactly the benchmark's per-view call (one camera direction)
        directional = directional_features(pts, normals[0], dirs, cams[0])
    else:
        n_all = np.concatenate(normals)
        cam_all = np.concatenate([np.broadcast_to(c, nv.shape)
                                  for c, nv in zip(cams, normals, strict=True)])
        directional = directional_features(pts, n_all, dirs, cam_all)
    return Observed(StateObservation(last, cf, directional), b0, b1, int(pts.shape[0]))
