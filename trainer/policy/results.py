"""What an evaluation of a trained policy produces (:mod:`trainer.policy.evaluate`
computes it; :mod:`trainer.policy.report` and :mod:`trainer.policy.plots` render it)."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

from trainer.policy.metrics import MethodMetrics

if TYPE_CHECKING:
    from trainer.policy.checkpoint import CycleRecord



@dataclass(frozen=True)
class PaperReference:
    """Figures the paper reports (Collander et al., ICRA 2021, Experimental Results)."""

    angular_difference_mean_deg: float = 61.8
    angular_difference_std_deg: float = 19.2
    angular_difference_tests: int = 160  # 16 ShapeNet objects x 10 initial views
    most_chosen_yaw_bucket: int = 17
    most_chosen_pitch_bucket: int = 3
    most_chosen_share: float = 0.42


@dataclass(frozen=True)
class SplitReport:
    name: str
    description: str
    objects: tuple[str, ...]
    n_states: int
    methods: tuple[MethodMetrics, ...]
    states: tuple[tuple[str, int], ...]  # (object, initial bucket) of every state, in order

    def method(self, name: str) -> MethodMetrics:
        for m in self.methods:
            if m.method == name:
                return m
        raise KeyError(f"no method {name!r} in split {self.name!r}")


@dataclass(frozen=True)
class HeatmapSample:
    """Predicted and true values of every action of one state (reward units)."""

    split: str
    object_name: str
    initial_action: int
    predicted: tuple[float, ...]
    rewards: tuple[float, ...]  # NaN where masked
    chosen_action: int  # the policy's NBV
    oracle_action: int


@dataclass(frozen=True)
class EvalReport:
    model: str
    db: str
    view_store: str | None
    mode: str
    alpha: float
    cycles_done: int
    n_yaw: int
    n_pitch: int
    training_objects: tuple[str, ...]
    policy_name: str
    splits: tuple[SplitReport, ...]
    samples: tuple[HeatmapSample, ...]
    history: tuple[CycleRecord, ...]
    paper: PaperReference
    notes: tuple[str, ...]

    def split(self, name: str) -> SplitReport:
        for s in self.splits:
            if s.name == name:
                return s
        raise KeyError(f"no split {name!r} in the report")

    def to_json(self) -> str:
        """JSON (NaN and infinities as null)."""
        return json.dumps(_jsonable(asdict(self)), indent=1, allow_nan=False)


def _jsonable(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    return v
