"""Baselines the policy is compared with, on the same states.

Each baseline gives a score to every action of every state (higher is better); its
choice is the allowed action of highest score, exactly as for the policy.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from trainer.actions import ActionGrid
from trainer.policy.dataset import StateSet
from trainer.policy.geometry import new_surface_matrix


class Baseline(Protocol):
    """A method that scores every action of every state."""

    @property
    def name(self) -> str: ...

    def scores(self, states: StateSet) -> NDArray[np.float64]:
        """(N, A) scores; the allowed action of highest score is chosen."""
        ...


@dataclass(frozen=True)
class RandomBaseline:
    """A uniformly random allowed action (seeded)."""

    seed: int = 0
    name: str = "random"

    def scores(self, states: StateSet) -> NDArray[np.float64]:
        rng = np.random.default_rng(self.seed)
        return rng.random((states.n_states, states.n_actions))


@dataclass(frozen=True)
class BestFixedBaseline:
    """The single action of highest mean reward over the training states, always (the
    next best allowed one where it is masked)."""

    action_mean_reward: tuple[float, ...]  # (A,) NaN: never allowed in training
    name: str = "best fixed action"

    @property
    def action(self) -> int:
        v = np.asarray(self.action_mean_reward, dtype=np.float64)
        return int(np.nanargmax(v)) if np.isfinite(v).any() else 0

    def scores(self, states: StateSet) -> NDArray[np.float64]:
        v = np.asarray(self.action_mean_reward, dtype=np.float64)
        v = np.where(np.isfinite(v), v, -np.inf)
        return np.broadcast_to(v, (states.n_states, states.n_actions)).copy()


@dataclass(frozen=True)
class OffsetBaseline:
    """A fixed offset from the initial view (default: yaw + 180 degrees, same pitch);
    where that bucket is masked, the allowed bucket nearest to it in viewing angle."""

    grid: ActionGrid
    angles_deg: NDArray[np.float64]  # (A, A) between bucket viewing directions
    yaw_offset_deg: float = 180.0
    pitch_offset_deg: float = 0.0

    @property
    def name(self) -> str:
        return f"offset (yaw {self.yaw_offset_deg:+g} deg, pitch {self.pitch_offset_deg:+g} deg)"

    def target(self, initial: int) -> int:
        g = self.grid
        yi, pj = g.split(initial)
        dy = round(self.yaw_offset_deg / (360.0 / g.n_yaw))
        ax = g.pitch_axis
        pitch_range_deg = math.degrees(ax.angle_rad(ax.max_ticks) - ax.angle_rad(ax.min_ticks))
        dp = round(self.pitch_offset_deg / (pitch_range_deg / g.n_pitch))
        return g.index((yi + dy) % g.n_yaw, min(max(pj + dp, 0), g.n_pitch - 1))

    def scores(self, states: StateSet) -> NDArray[np.float64]:
        targets = np.array([self.target(int(s)) for s in states.action], dtype=np.int64)
        return np.asarray(-self.angles_deg[targets])


@dataclass(frozen=True)
class NewSurfaceBaseline:
    """Classical information gain without topology: the candidate adding the most new
    surface (points farther than ``distance_m`` from the initial view)."""

    clouds: Mapping[str, Mapping[int, NDArray[np.float32]]]  # object -> bucket -> cloud
    distance_m: float = 0.002
    sample_points: int = 1000
    seed: int = 0
    name: str = "new surface"

    def scores(self, states: StateSet) -> NDArray[np.float64]:
        out = np.full((states.n_states, states.n_actions), np.nan)
        for o, obj in enumerate(states.object_names):
            rows = np.flatnonzero(states.object_idx == o)
            if rows.size == 0 or obj not in self.clouds:
                continue
            out[rows] = new_surface_matrix(
                self.clouds[obj],
                states.action[rows],
                states.n_actions,
                distance_m=self.distance_m,
                sample_points=self.sample_points,
                seed=self.seed,
            )
        return out
