"""The benchmark's trained methods as multi-view choosers, and the test episodes.

In an episode the state is the union of the views taken so far. "farthest view" takes
the view whose direction is farthest from all views taken (a geometric baseline that
needs no training). The pose-only methods
condition on the last view taken (the lookup: mean training reward of (last bucket,
action)); the feature policy sees the union's features (its Betti numbers computed on
the fly, normals from each view's own camera) with the last view as its pose; the paper
network sees the union's Betti numbers and the last view's bucket centre.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from trainer.actions import ActionGrid
from trainer.benchmark.coverage import GroundTruth, sample_surface
from trainer.benchmark.data import BenchObject
from trainer.benchmark.episodes import (
    CoverageOracle,
    EpisodeConfig,
    EpisodeObject,
    EpisodeResults,
    EpisodeState,
    NewSurfaceChooser,
    RandomChooser,
    ViewChooser,
    run_episodes,
)
from trainer.benchmark.features import action_directions, cloud_features, directional_features
from trainer.benchmark.methods import BestFixedMethod, LookupMethod, Policy, StateObservation
from trainer.benchmark.paper import PaperNetwork
from trainer.errors import DataError
from trainer.policy.geometry import angle_matrix_deg

if TYPE_CHECKING:
    from trainer.benchmark.config import BenchConfig

GT_SAMPLES = 20_000
RANDOM_REPEATS = 4
NEW_SURFACE_SAMPLES = 1000  # as the single-step new-surface baseline


class TableChooser:
    """Scores from a fixed table: row = the last view taken (or one row for all)."""

    privileged = False

    def __init__(self, name: str, table: NDArray[np.float64]) -> None:
        self.name = name
        self.table = table

    def scores(self, state: EpisodeState) -> NDArray[np.float64]:
        if self.table.ndim == 1:
            return self.table
        return np.asarray(self.table[state.taken[-1]])


class FarthestChooser:
    """The view farthest from every view taken (largest smallest angle between viewing
    directions): spreads the views over the sphere, sees nothing of the clouds."""

    privileged = False

    def __init__(self, name: str, grid: ActionGrid) -> None:
        self.name = name
        self.angles = angle_matrix_deg(grid)

    def scores(self, state: EpisodeState) -> NDArray[np.float64]:
        return np.asarray(self.angles[list(state.taken)].min(axis=0))


class FeaturePolicyChooser:
    privileged = False

    def __init__(self, name: str, policy: Policy, objects: Mapping[str, BenchObject],
                 grid: ActionGrid) -> None:
        self.name = name
        self.policy = policy
        self.objects = objects
        self.dirs = action_directions(grid)

    def scores(self, state: EpisodeState) -> NDArray[np.float64]:
        obj = self.objects[state.object_name]
        assert obj.features is not None
        normals = np.concatenate([obj.features.normals[a] for a in state.taken])
        if normals.shape[0] != state.cloud.shape[0]:
            raise DataError(f"{obj.name}: the episode's cloud is not its views' concatenation")
        cams = np.concatenate([np.broadcast_to(obj.camera_dirs[a], obj.features.normals[a].shape)
                               for a in state.taken])
        b = state.betti()
        cf = cloud_features(state.cloud, b.beta0, b.beta1)
        obs = StateObservation(state.taken[-1], cf,
                               directional_features(state.cloud, normals, self.dirs, cams))
        return self.policy.score_observations([obs])[0]


class PaperChooser:
    privileged = False

    def __init__(self, name: str, net: PaperNetwork, grid: ActionGrid) -> None:
        self.name = name
        self.net = net
        self.grid = grid

    def scores(self, state: EpisodeState) -> NDArray[np.float64]:
        b = state.betti()
        betti = np.stack([np.asarray(b.beta0), np.asarray(b.beta1)], axis=1)
        return self.net.score_observation(betti, state.taken[-1], self.grid)


def episode_objects(objects: Mapping[str, BenchObject], names: Sequence[str], grid: ActionGrid,
                    seed: int = 0) -> list[EpisodeObject]:
    out = []
    for n in names:
        o = objects[n]
        if o.mesh is None:
            raise DataError(f"{n}: the recording has no ground-truth mesh (simulated rigs "
                            "attach one): multi-view coverage needs it")
        pts = sample_surface(o.mesh[0], o.mesh[1], GT_SAMPLES, seed)
        out.append(EpisodeObject(n, o.family, o.views, grid.n_actions, GroundTruth(n, pts)))
    return out


def run_test_episodes(
    objects: Mapping[str, BenchObject], names: Sequence[str], grid: ActionGrid,
    cfg: BenchConfig, *, policy: Policy, paper: PaperNetwork, lookup: LookupMethod,
    best_fixed: BestFixedMethod, radii_m: tuple[float, ...],
) -> EpisodeResults:
    from trainer.benchmark.config import BEST_FIXED, DEFAULT, LOOKUP, NEW_SURFACE, PAPER

    eps = episode_objects(objects, names, grid, cfg.seed)
    assert lookup.table is not None and best_fixed.marginal is not None
    choosers: list[ViewChooser] = [
        RandomChooser(cfg.seed, name="random"),
        TableChooser(BEST_FIXED, best_fixed.marginal),
        TableChooser(LOOKUP, lookup.table),
        FarthestChooser("farthest view", grid),
        PaperChooser(PAPER, paper, grid),
        FeaturePolicyChooser(DEFAULT, policy, objects, grid),
        NewSurfaceChooser(eps, sample_points=NEW_SURFACE_SAMPLES, seed=cfg.seed,
                          name=NEW_SURFACE),
        CoverageOracle(eps, name="coverage oracle (privileged)"),
    ]
    ecfg = EpisodeConfig(n_episodes_per_object=cfg.episodes_per_object, k_views=cfg.k_views,
                         seed=cfg.seed, random_repeats=RANDOM_REPEATS, radii_m=radii_m)
    return run_episodes(eps, choosers, ecfg, progress=cfg.progress)
