"""The benchmark's settings: the methods' names, the candidate configurations of the
feature policy compared on the validation folds, and :class:`BenchConfig`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from trainer.actions import ActionGrid
from trainer.benchmark.methods import (
    EnsemblePolicy,
    FeaturePolicy,
    FeatureSet,
    Policy,
    Target,
    Weighting,
)
from trainer.benchmark.paper import PaperSettings
from trainer.errors import ConfigError

DEFAULT = "policy (default)"
PAPER = "paper network"
LOOKUP = "lookup (bucket, action)"
BEST_FIXED = "best fixed action"
OFFSET = "offset (yaw +180 deg)"
NEW_SURFACE = "new surface"

@dataclass(frozen=True)
class Candidate:
    """One configuration of the feature policy compared on the validation folds."""

    label: str
    feature_set: FeatureSet
    residual: bool = False
    weighting: Weighting = "none"
    target: Target = "z"
    max_iter: int = 300
    max_leaf_nodes: int = 31
    learning_rate: float = 0.05
    members: tuple[Candidate, ...] = ()  # non-empty: an ensemble of these (the rest unused)

    def policy(self, grid: ActionGrid, seed: int) -> Policy:
        if self.members:
            return EnsemblePolicy(tuple(m.single(grid, seed) for m in self.members))
        return self.single(grid, seed)

    def single(self, grid: ActionGrid, seed: int) -> FeaturePolicy:
        return FeaturePolicy(grid, self.feature_set, residual=self.residual,
                             weighting=self.weighting, target=self.target,
                             max_iter=self.max_iter,
                             max_leaf_nodes=self.max_leaf_nodes,
                             learning_rate=self.learning_rate, seed=seed)


#: Configurations of the feature policy compared on the validation folds.
CANDIDATES: tuple[Candidate, ...] = (
    Candidate("pose", "pose"),
    Candidate("view", "view"),
    Candidate("view_only", "view_only"),
    Candidate("view_residual", "view", residual=True),
    Candidate("view_only_spread", "view_only", weighting="spread"),
    Candidate("view_only_centred", "view_only", target="centred", max_iter=600),
    Candidate("view_centred", "view", target="centred", max_iter=600),
    Candidate("view_only_ensemble", "view_only", members=(
        Candidate("view_only_spread", "view_only", weighting="spread"),
        Candidate("view_only_centred", "view_only", target="centred", max_iter=600))),
)


@dataclass(frozen=True)
class BenchConfig:
    """Inputs and settings of one benchmark evaluation."""

    recordings: tuple[Path, ...]
    store_dir: Path
    db: Path
    out_dir: Path
    alpha: float = 0.15
    paper: PaperSettings = field(default_factory=PaperSettings)
    n_boot: int = 2000
    episodes_per_object: int = 6
    k_views: int = 8
    auc_views: int = 6
    seed: int = 0
    objects: tuple[str, ...] | None = None
    cv_only: bool = False  # stop after the choice on the validation folds (no test figures)
    feature_cache_dir: Path | None = None  # view features kept here for reruns
    progress: bool = True

    def __post_init__(self) -> None:
        if not 0.0 <= self.alpha <= 1.0:
            raise ConfigError(f"alpha must be in [0, 1], got {self.alpha}")
        for name in ("n_boot", "episodes_per_object", "k_views", "auc_views"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.auc_views > self.k_views:
            raise ConfigError(f"auc_views ({self.auc_views}) > k_views ({self.k_views})")
