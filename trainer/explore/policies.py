"""How the explorer chooses the next view: the trained model or a baseline.

Every policy sees the same :class:`Observation` (the union so far in the object frame,
its Betti numbers, the last read-back pose, the buckets already taken) and picks an
allowed bucket of the action grid; the loop moves to the bucket's centre.

* ``model``: the trained network (:class:`trainer.policy.predict.NbvPredictor`), from the
  union's Betti numbers at the model's radii and the last pose; its predicted reward is
  reported next to the realised one. Or a portable tree model (the benchmark's default
  policy, :class:`trainer.pretrained.predictor.TreePredictor`, e.g. the shipped one):
  it sees what the benchmark's multi-view episodes show it, the views taken so far
  concatenated, each view's normals oriented towards its own camera, the concatenation's
  Betti numbers, the last view's bucket; it has scores, not predicted rewards.
* ``random``: a uniformly random allowed bucket (seeded per step, so a resumed episode
  chooses as an uninterrupted one).
* ``new-surface``: classical coverage without topology and without candidate clouds
  (which a live rig does not have): the bucket from which the least of the known surface
  is seen, i.e. the fewest union points whose outward direction (from the union's
  centroid) lies within 60 degrees of the direction to the camera.
* ``fixed``: the turntable sweep: yaw steps of ``n_yaw / views`` buckets at the first
  view's pitch (the nearest allowed bucket where that one is taken).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from trainer.actions import ActionGrid
from trainer.errors import ConfigError
from trainer.explore.config import POLICY_NAMES  # noqa: F401  (re-exported)

_FACING_COS = math.cos(math.radians(60.0))


@dataclass(frozen=True)
class Observation:
    """What a policy sees before choosing the next view."""

    grid: ActionGrid
    union_m: NDArray[np.float64]  # object frame, as the Betti numbers were computed on
    beta0: tuple[int, ...]
    beta1: tuple[int, ...]
    yaw_ticks: int  # read back at the last view
    pitch_ticks: int
    taken: frozenset[int]  # buckets already viewed
    step: int  # views taken so far
    first_action: int
    views: tuple[NDArray[np.float32], ...] = ()  # registered views (object frame), in order
    view_poses: tuple[tuple[int, int], ...] = ()  # read-back (yaw, pitch) ticks of each


@dataclass(frozen=True)
class Choice:
    action: int
    predicted_reward: float | None = None  # the model's; None for baselines


class Policy(Protocol):
    @property
    def name(self) -> str: ...

    def choose(self, obs: Observation, allowed: NDArray[np.bool_]) -> Choice: ...


def _nearest_allowed(grid: ActionGrid, target: int, allowed: NDArray[np.bool_]) -> int:
    from trainer.policy.geometry import angle_matrix_deg  # scipy: only when needed

    if allowed[target]:
        return target
    angles = angle_matrix_deg(grid)[target]
    return int(np.argmin(np.where(allowed, angles, np.inf)))


@dataclass(frozen=True)
class RandomPolicy:
    seed: int = 0
    name: str = "random"

    def choose(self, obs: Observation, allowed: NDArray[np.bool_]) -> Choice:
        rng = np.random.default_rng([self.seed, obs.step])
        return Choice(int(rng.choice(np.flatnonzero(allowed))))


@dataclass(frozen=True)
class FixedPolicy:
    views: int
    name: str = "fixed"

    def choose(self, obs: Observation, allowed: NDArray[np.bool_]) -> Choice:
        g = obs.grid
        yi, pj = g.split(obs.first_action)
        stride = max(1, round(g.n_yaw / max(1, self.views)))
        target = g.index((yi + obs.step * stride) % g.n_yaw, pj)
        return Choice(_nearest_allowed(g, target, allowed))


@dataclass(frozen=True)
class NewSurfacePolicy:
    sample_points: int = 5000
    seed: int = 0
    name: str = "new-surface"

    def seen_fraction(self, grid: ActionGrid, union_m: NDArray[np.float64]
                      ) -> NDArray[np.float64]:
        """(A,) fraction of the union's points facing each bucket's camera."""
        from trainer.policy.geometry import view_directions

        pts = np.asarray(union_m, dtype=np.float64)
        if pts.shape[0] == 0:
            return np.zeros(grid.n_actions)
        if pts.shape[0] > self.sample_points:
            rng = np.random.default_rng(self.seed)
            pts = pts[rng.choice(pts.shape[0], self.sample_points, replace=False)]
        out = pts - pts.mean(axis=0)
        norm = np.linalg.norm(out, axis=1, keepdims=True)
        out = out / np.where(norm > 0, norm, 1.0)
        to_camera = -view_directions(grid)  # (A, 3) from the object towards each camera
        return np.asarray((out @ to_camera.T > _FACING_COS).mean(axis=0))

    def choose(self, obs: Observation, allowed: NDArray[np.bool_]) -> Choice:
        seen = self.seen_fraction(obs.grid, obs.union_m)
        return Choice(int(np.argmin(np.where(allowed, seen, np.inf))))


class ModelPolicy:
    """The trained network on the union's Betti numbers."""

    name = "model"

    def __init__(self, predictor: object) -> None:
        from trainer.policy.predict import NbvPredictor

        if not isinstance(predictor, NbvPredictor):
            raise ConfigError("ModelPolicy needs an NbvPredictor")
        self.predictor = predictor

    def choose(self, obs: Observation, allowed: NDArray[np.bool_]) -> Choice:
        pred = self.predictor.predict_from_betti(
            obs.beta0, obs.beta1, obs.yaw_ticks, obs.pitch_ticks, top_k=1, allowed=allowed,
            n_points=int(obs.union_m.shape[0]))
        best = pred.best
        return Choice(best.action, float(best.predicted_value))


class TreeModelPolicy:
    """A portable tree model on the views taken so far (see the module)."""

    name = "model"

    def __init__(self, predictor: object) -> None:
        from trainer.pretrained.predictor import TreePredictor

        if not isinstance(predictor, TreePredictor):
            raise ConfigError("TreeModelPolicy needs a TreePredictor")
        self.predictor = predictor
        self._normals: dict[int, NDArray[np.float32]] = {}  # view index -> its normals

    def choose(self, obs: Observation, allowed: NDArray[np.bool_]) -> Choice:
        from trainer.pretrained.observe import PosedView, view_normals_of

        if not obs.views or len(obs.views) != len(obs.view_poses):
            raise ConfigError("the tree model needs every view taken and its pose")
        views = [PosedView(np.asarray(v, dtype=np.float32), y, p)
                 for v, (y, p) in zip(obs.views, obs.view_poses, strict=True)]
        normals = []
        for i, v in enumerate(views):  # a registered view never changes: normals once
            if i not in self._normals or self._normals[i].shape[0] != v.points_m.shape[0]:
                self._normals[i] = view_normals_of(self.predictor.grid, v)
            normals.append(self._normals[i])
        observed = self.predictor.observe(views, normals)
        pred = self.predictor.rank(observed, obs.yaw_ticks, obs.pitch_ticks, top_k=1,
                                   allowed=allowed)
        return Choice(pred.best.action, None)
