"""What a benchmark run produces (:mod:`trainer.benchmark.run` computes it,
:mod:`trainer.benchmark.report` writes it)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from trainer.actions import ActionGrid
from trainer.benchmark.single import ScoreTable
from trainer.benchmark.split import BenchmarkSplit


@dataclass(frozen=True)
class CandidateResult:
    label: str
    description: str
    validation_score: float
    per_fold: tuple[float, ...]


@dataclass(frozen=True)
class BenchResult:
    split: BenchmarkSplit
    grid: ActionGrid
    validation: ScoreTable
    candidates: tuple[CandidateResult, ...]
    chosen: str
    test: ScoreTable | None  # None: cross-validation only (nothing looked at the test)
    episodes: object | None  # trainer.benchmark.episodes.EpisodeResults
    seconds: Mapping[str, float]
    training_objects: tuple[str, ...]
    external: ScoreTable | None = None  # objects outside the split (e.g. --mesh), if any


@dataclass(frozen=True)
class ModelEvaluation:
    """A given model evaluated on given objects (no training)."""

    bundle: Path
    table: ScoreTable
    episodes: object | None
    training_objects: tuple[str, ...]
    leaked: tuple[str, ...]  # evaluated objects the model was trained on
