"""The options of ``nbv-train explore`` (:class:`ExploreConfig`) and the policy names,
apart from the loop so that the CLI's ``--help`` imports neither numpy nor the client."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from trainer.errors import ConfigError

POLICY_NAMES = ("model", "random", "new-surface", "fixed")


@dataclass(frozen=True)
class ExploreConfig:
    """Options of ``nbv-train explore``."""

    out: Path
    rig_url: str | None = None  # unix:///path or tcp://host:port; None with sim_object
    sim_object: str | None = None  # --sim --object NAME: start an emulated server
    model: Path | None = None
    policy: str = "model"
    views: int = 6
    patience: int = 2
    min_point_gain: float = 0.01  # a step improves the point count by this fraction
    seed: int = 0
    resume: bool = False
    episode_id: str | None = None
    start_yaw_ticks: int | None = None
    start_pitch_ticks: int | None = None
    voxel_m: float | None = None  # None: the model's view voxel, else DEFAULT_VOXEL_M
    radii_m: tuple[float, ...] | None = None  # None: the model's, else DEFAULT_RADII_M
    alpha: float | None = None  # None: the model's, else DEFAULT_ALPHA
    grid: tuple[int, int] | None = None  # (n_yaw, n_pitch) without a model; default 20x10
    icp: bool = True
    token: str | None = None
    sim_args: tuple[str, ...] = ()  # more options for `nbv-capture serve --sim`
    timeout_s: float = 120.0
    echo: Callable[[str], None] | None = None

    def __post_init__(self) -> None:
        if self.policy not in POLICY_NAMES:
            raise ConfigError(f"policy must be one of {', '.join(POLICY_NAMES)}, "
                              f"got {self.policy!r}")
        if self.policy == "model" and self.model is None:
            raise ConfigError("the model policy needs --model FILE (or choose a baseline "
                              "with --policy random|new-surface|fixed)")
        if (self.rig_url is None) == (self.sim_object is None):
            raise ConfigError("give either --rig URL or --sim --object NAME")
        if not 1 <= self.views <= 10_000:
            raise ConfigError(f"views must be within 1..10000, got {self.views}")
        if self.patience < 1:
            raise ConfigError(f"patience must be >= 1, got {self.patience}")
        if not (math.isfinite(self.min_point_gain) and self.min_point_gain >= 0):
            raise ConfigError(f"min_point_gain must be >= 0, got {self.min_point_gain}")
        if self.voxel_m is not None and not (math.isfinite(self.voxel_m)
                                             and 1e-5 <= self.voxel_m <= 0.05):
            raise ConfigError(f"voxel must be within 1e-5..0.05 m, got {self.voxel_m}")
        if not 0 <= self.seed < 2**63:
            raise ConfigError(f"seed must be within 0..2**63-1, got {self.seed}")
        if (self.start_yaw_ticks is None) != (self.start_pitch_ticks is None):
            raise ConfigError("give both start ticks or neither")
