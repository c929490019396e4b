"""Typed configuration of the policy stage (network, observation, split, training).

Every field that changes a result lives here; the whole :class:`TrainConfig` is saved
with the checkpoint (as JSON) so that a run is reproducible from its checkpoint alone.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Literal

from recordings.rig import RigGeometry, RigGeometryError
from trainer.actions import ActionGrid
from trainer.errors import ConfigError

Mode = Literal["paper", "online"]
BettiTransform = Literal["log1p", "none"]
EpsilonKind = Literal["linear", "exponential"]
TestOn = Literal["heldout_views", "train"]

#: Fields of :class:`TrainConfig` that may differ between a run and its ``--resume``.
RESUMABLE_FIELDS = frozenset(
    {"cycles", "checkpoint_every", "resume", "overwrite", "show_progress", "db"}
)


@dataclass(frozen=True)
class NetworkConfig:
    """The paper's dense network: hidden layers with batch norm, leaky ReLU, dropout."""

    hidden_sizes: tuple[int, ...] = (64, 128)
    leaky_slope: float = 0.01
    dropout: float = 0.2
    batch_norm: bool = True

    def __post_init__(self) -> None:
        if not self.hidden_sizes or any(h < 1 for h in self.hidden_sizes):
            raise ConfigError(f"network.hidden_sizes must be positive, got {self.hidden_sizes}")
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"network.dropout must be in [0, 1), got {self.dropout}")
        if self.leaky_slope < 0.0:
            raise ConfigError(f"network.leaky_slope must be >= 0, got {self.leaky_slope}")


@dataclass(frozen=True)
class ObservationConfig:
    """Observation layout: Betti pairs at every radius, then sin/cos yaw and pitch.

    Features, in order: ``beta0@r`` for every radius, ``beta1@r`` for every radius,
    ``sin_yaw``, ``cos_yaw``, ``pitch`` (pitch scaled to [-1, 1] over its limits).
    Betti numbers go through ``betti_transform`` and, if ``standardise``, are then
    standardised with the training states' mean and std (saved in the checkpoint).
    """

    betti_transform: BettiTransform = "log1p"
    standardise: bool = True
    include_pose: bool = True

    def __post_init__(self) -> None:
        if self.betti_transform not in ("log1p", "none"):
            raise ConfigError(
                f"observation.betti_transform must be 'log1p' or 'none', got "
                f"{self.betti_transform!r}"
            )

    def feature_names(self, radii_m: tuple[float, ...]) -> tuple[str, ...]:
        names = [f"beta{k}@{r:g}" for k in (0, 1) for r in radii_m]
        if self.include_pose:
            names += ["sin_yaw", "cos_yaw", "pitch"]
        return tuple(names)


@dataclass(frozen=True)
class SplitConfig:
    """Evaluation split: whole objects held out, plus a fraction of each training
    object's initial views (seeded)."""

    heldout_objects: tuple[str, ...] = ()
    heldout_view_fraction: float = 0.2
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.heldout_view_fraction < 1.0:
            raise ConfigError(
                f"split.heldout_view_fraction must be in [0, 1), got {self.heldout_view_fraction}"
            )


@dataclass(frozen=True)
class EpsilonConfig:
    """Exploration schedule of the online mode: epsilon from ``start`` to ``end`` over
    the first ``decay_fraction`` of all training batches, then ``end``."""

    start: float = 1.0
    end: float = 0.0
    decay_fraction: float = 0.8
    kind: EpsilonKind = "linear"

    def __post_init__(self) -> None:
        for name in ("start", "end"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"epsilon.{name} must be in [0, 1], got {v}")
        if not 0.0 < self.decay_fraction <= 1.0:
            raise ConfigError(
                f"epsilon.decay_fraction must be in (0, 1], got {self.decay_fraction}"
            )
        if self.kind not in ("linear", "exponential"):
            raise ConfigError(f"epsilon.kind must be 'linear' or 'exponential', got {self.kind!r}")

    def value(self, step: int, total_steps: int) -> float:
        """Epsilon at training batch ``step`` (0-based) of ``total_steps``."""
        decay_steps = max(1.0, self.decay_fraction * total_steps)
        t = min(1.0, step / decay_steps)
        if self.kind == "linear":
            return self.start + (self.end - self.start) * t
        if t >= 1.0:
            return self.end
        # exponential: 1 % of the range left at the end of the decay, then ``end``
        return self.end + (self.start - self.end) * math.pow(0.01, t)


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on."""

    db: Path
    out: Path
    mode: Mode = "paper"
    alpha: float = 0.15
    n_yaw: int = 20
    n_pitch: int = 10
    objects: tuple[str, ...] = ()  # empty: every object of the table except held-out ones
    cycles: int = 1000
    train_batches: int = 512
    test_batches: int = 512
    batch_size: int = 64
    learning_rate: float = 1e-3
    weight_decay: float = 1e-4
    seed: int = 0
    num_threads: int = 1
    allow_same_view: bool = False  # the initial bucket itself as a "next" view (reward 0)
    test_on: TestOn = "heldout_views"
    checkpoint_every: int = 25
    resume: bool = False  # continue the run saved at ``out``
    overwrite: bool = False  # replace an existing checkpoint at ``out``
    show_progress: bool = True
    network: NetworkConfig = field(default_factory=NetworkConfig)
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    epsilon: EpsilonConfig = field(default_factory=EpsilonConfig)
    rig: RigGeometry = field(default_factory=RigGeometry)

    def __post_init__(self) -> None:
        if self.mode not in ("paper", "online"):
            raise ConfigError(f"mode must be 'paper' or 'online', got {self.mode!r}")
        if not 0.0 <= self.alpha <= 1.0:
            raise ConfigError(f"alpha must be in [0, 1], got {self.alpha}")
        for name in ("cycles", "train_batches", "batch_size", "num_threads", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.test_batches < 0:
            raise ConfigError(f"test_batches must be >= 0, got {self.test_batches}")
        if self.batch_size < 2 and self.network.batch_norm:
            raise ConfigError(f"batch_size must be >= 2 with batch norm, got {self.batch_size}")
        if self.learning_rate <= 0.0:
            raise ConfigError(f"learning_rate must be > 0, got {self.learning_rate}")
        if self.weight_decay < 0.0:
            raise ConfigError(f"weight_decay must be >= 0, got {self.weight_decay}")
        if self.test_on not in ("heldout_views", "train"):
            raise ConfigError(f"test_on must be 'heldout_views' or 'train', got {self.test_on!r}")
        overlap = set(self.objects) & set(self.split.heldout_objects)
        if overlap:
            raise ConfigError(f"objects both trained on and held out: {sorted(overlap)}")
        ActionGrid(self.n_yaw, self.n_pitch, self.rig)  # validates the bucket counts

    @property
    def grid(self) -> ActionGrid:
        return ActionGrid(self.n_yaw, self.n_pitch, self.rig)

    # ------------------------------------------------------------ serialisation
    def to_json(self) -> str:
        d = asdict(self)
        d["db"] = str(self.db)
        d["out"] = str(self.out)
        d["rig"] = json.loads(self.rig.to_json())
        return json.dumps(d, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> TrainConfig:
        try:
            d: dict[str, Any] = json.loads(text)
            d["db"] = Path(d["db"])
            d["out"] = Path(d["out"])
            d["objects"] = tuple(d["objects"])
            d["rig"] = RigGeometry.from_dict(d["rig"])
            net = d["network"]
            net["hidden_sizes"] = tuple(net["hidden_sizes"])
            d["network"] = NetworkConfig(**net)
            d["observation"] = ObservationConfig(**d["observation"])
            sp = d["split"]
            sp["heldout_objects"] = tuple(sp["heldout_objects"])
            d["split"] = SplitConfig(**sp)
            d["epsilon"] = EpsilonConfig(**d["epsilon"])
            return cls(**d)
        except (KeyError, TypeError, ValueError, RigGeometryError) as exc:
            raise ConfigError(f"malformed training configuration: {exc!r}") from exc

    def differences(self, other: TrainConfig) -> list[str]:
        """Names of the fields that differ and are not allowed to on resume."""
        return [
            f.name
            for f in fields(self)
            if f.name not in RESUMABLE_FIELDS and getattr(self, f.name) != getattr(other, f.name)
        ]

    def with_(self, **changes: Any) -> TrainConfig:
        return replace(self, **changes)


SPLITS = ("train", "heldout_views", "heldout_objects")
SPLIT_DESCRIPTIONS = {
    "train": "training states (initial views the policy was trained on)",
    "heldout_views": "held-out initial views of the training objects",
    "heldout_objects": "objects the policy was not trained on",
}

#: The evaluation's baselines (:mod:`trainer.policy.baselines`), by their option names.
BASELINE_NAMES = ("random", "best_fixed", "offset", "new_surface")


@dataclass(frozen=True)
class EvalConfig:
    """What to evaluate, against which baselines, and where the report goes."""

    model: Path
    db: Path | None = None  # default: the tables the model was trained on
    view_store: Path | None = None  # registered views: new-surface baseline, coverage gain
    out_dir: Path | None = None  # write report.md, metrics.json and plots here
    splits: tuple[str, ...] = SPLITS
    baselines: tuple[str, ...] = BASELINE_NAMES
    offset_yaw_deg: float = 180.0
    offset_pitch_deg: float = 0.0
    new_surface_distance_m: float = 0.002
    new_surface_sample_points: int = 1000
    coverage_voxel_m: float = 0.005
    top_k: int = 5
    max_states_per_split: int | None = None  # seeded subset (the same for every method)
    n_heatmaps: int = 4
    seed: int = 0
    show_progress: bool = True

    def __post_init__(self) -> None:
        bad = [s for s in self.splits if s not in SPLITS]
        if bad:
            raise ConfigError(f"unknown splits {bad}; choose from {list(SPLITS)}")
        bad = [b for b in self.baselines if b not in BASELINE_NAMES]
        if bad:
            raise ConfigError(f"unknown baselines {bad}; choose from {list(BASELINE_NAMES)}")
        if self.top_k < 1:
            raise ConfigError(f"top_k must be >= 1, got {self.top_k}")
        for name in ("new_surface_distance_m", "coverage_voxel_m"):
            if getattr(self, name) <= 0.0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.max_states_per_split is not None and self.max_states_per_split < 1:
            raise ConfigError(
                f"max_states_per_split must be >= 1, got {self.max_states_per_split}"
            )
