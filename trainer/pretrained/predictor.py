"""Next best views from a portable model file (the benchmark's default policy).

>>> p = TreePredictor.load(Path("trainer/pretrained/default.npz"))
>>> nbv = p.predict(points_m, yaw_ticks=2048, pitch_ticks=1800, top_k=5)

The cloud is prepared as the paper network's predictor prepares it
(:func:`trainer.policy.predict.prepare_view`: camera frame -> object frame with the
kinematic transform at the pose, then the view store's voxel filter, kept in the model),
then observed as the benchmark observes a state (:mod:`.observe`), and every action is
scored by the policy's own code (``FeaturePolicy.score_observations``)
with the file's trees. The initial bucket is never chosen (the benchmark masks it); ties
go to the lowest action index, as the benchmark's choice does. The values are scores
(per-state standardised for the ensemble): only their order means something.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from recordings.rig import RigGeometry
from trainer.actions import ActionGrid
from trainer.errors import ConfigError
from trainer.policy.predict import Frame, NbvPrediction, choice_of, prepare_view
from trainer.pretrained.format import PortableModel, read_model
from trainer.pretrained.observe import BettiFn, Observed, PosedView, observe_union


def _default_betti_fn(points_m: NDArray[np.float64], radii_m: tuple[float, ...]) -> Any:
    from trainer.topology import compute_betti

    return compute_betti(points_m, radii_m)


class TreePredictor:
    """A loaded portable model that maps views to their next best views."""

    def __init__(self, model: PortableModel, betti_fn: BettiFn | None = None) -> None:
        self.model = model
        self.policy = model.policy()
        self.grid: ActionGrid = self.policy.grid
        self._betti_fn = betti_fn or _default_betti_fn

    @classmethod
    def load(cls, path: Path, betti_fn: BettiFn | None = None) -> TreePredictor:
        return cls(read_model(path), betti_fn)

    @property
    def radii_m(self) -> tuple[float, ...]:
        return self.model.radii_m

    @property
    def view_voxel_m(self) -> float | None:
        return self.model.view_voxel_m

    def prepare_cloud(self, points_m: NDArray[np.floating[Any]], yaw_ticks: float,
                      pitch_ticks: float, *, frame: Frame = "camera",
                      rig: RigGeometry | None = None) -> NDArray[np.float32]:
        """The view in the object frame, voxel-filtered, float32 (as the view store's)."""
        pts = prepare_view(points_m, yaw_ticks, pitch_ticks, rig=rig or self.grid.rig,
                           voxel_m=self.view_voxel_m, frame=frame)
        return pts.astype(np.float32)

    def observe(self, views: Sequence[PosedView],
                normals: Sequence[NDArray[np.float32]] | None = None) -> Observed:
        """The observation of the union of ``views`` (object frame, prepared)."""
        return observe_union(self.grid, views, self.radii_m, self._betti_fn, normals)

    def scores(self, observed: Observed) -> NDArray[np.float64]:
        """(A,) score of every action (higher is better)."""
        return np.asarray(self.policy.score_observations([observed.observation])[0])

    def rank(self, observed: Observed, yaw_ticks: float, pitch_ticks: float, top_k: int = 5,
             *, allowed: NDArray[np.bool_] | None = None) -> NbvPrediction:
        """The ranked allowed actions of an observation (the initial bucket excluded)."""
        if top_k < 1:
            raise ConfigError(f"top_k must be >= 1, got {top_k}")
        s = self.scores(observed)
        A = self.grid.n_actions
        mask = np.ones(A, dtype=bool) if allowed is None else np.asarray(allowed, dtype=bool)
        if mask.shape != (A,):
            raise ConfigError(f"allowed must have shape ({A},), got {mask.shape}")
        mask = mask.copy()
        mask[observed.observation.last_action] = False
        if not mask.any():
            raise ConfigError("no allowed action to choose from")
        keyed = np.where(mask & ~np.isnan(s), s, -np.inf)
        order = np.argsort(-keyed, kind="stable")[:min(top_k, int(mask.sum()))]
        ranked = tuple(choice_of(self.grid, int(a), float(s[a])) for a in order
                       if math.isfinite(float(keyed[a])))
        return NbvPrediction(
            ranked=ranked, initial_action=observed.observation.last_action,
            initial_yaw_ticks=float(yaw_ticks), initial_pitch_ticks=float(pitch_ticks),
            radii_m=self.radii_m, beta0=observed.beta0, beta1=observed.beta1,
            n_points=observed.n_points, value_kind="score",
            model=str(self.model.path or ""))

    def predict(self, points_m: NDArray[np.floating[Any]], yaw_ticks: float,
                pitch_ticks: float, top_k: int = 5, *, frame: Frame = "camera",
                rig: RigGeometry | None = None,
                allowed: NDArray[np.bool_] | None = None) -> NbvPrediction:
        """NBV of the single view ``points_m`` (N, 3, metres, in ``frame``) at this pose."""
        pts = self.prepare_cloud(points_m, yaw_ticks, pitch_ticks, frame=frame, rig=rig)
        obs = self.observe([PosedView(pts, yaw_ticks, pitch_ticks)])
        return self.rank(obs, yaw_ticks, pitch_ticks, top_k, allowed=allowed)
