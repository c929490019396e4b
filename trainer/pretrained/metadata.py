"""What a portable model file says about itself: the JSON metadata of :mod:`.format`.

Typed records with ``to_dict`` / ``from_dict``; ``from_dict`` raises
:class:`~trainer.errors.DataError` naming the file and the key on a malformed document.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

from trainer.errors import DataError


class _Doc:
    """Typed access to one JSON object of the metadata (errors name file and key)."""

    def __init__(self, data: object, where: str) -> None:
        if not isinstance(data, Mapping):
            raise DataError(f"{where}: expected a JSON object, got {type(data).__name__}")
        self.data = data
        self.where = where

    def _get(self, key: str) -> Any:
        if key not in self.data:
            raise DataError(f"{self.where}: no {key!r}")
        return self.data[key]

    def text(self, key: str) -> str:
        v = self._get(key)
        if not isinstance(v, str):
            raise DataError(f"{self.where}.{key}: expected a string, got {v!r}")
        return v

    def opt_text(self, key: str) -> str | None:
        return None if self.data.get(key) is None else self.text(key)

    def integer(self, key: str) -> int:
        v = self._get(key)
        if isinstance(v, bool) or not isinstance(v, int):
            raise DataError(f"{self.where}.{key}: expected an integer, got {v!r}")
        return v

    def opt_integer(self, key: str) -> int | None:
        return None if self.data.get(key) is None else self.integer(key)

    def number(self, key: str) -> float:
        v = self._get(key)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise DataError(f"{self.where}.{key}: expected a number, got {v!r}")
        return float(v)

    def opt_number(self, key: str) -> float | None:
        return None if self.data.get(key) is None else self.number(key)

    def flag(self, key: str) -> bool:
        v = self._get(key)
        if not isinstance(v, bool):
            raise DataError(f"{self.where}.{key}: expected true or false, got {v!r}")
        return v

    def opt_flag(self, key: str) -> bool | None:
        return None if self.data.get(key) is None else self.flag(key)

    def items(self, key: str) -> Sequence[Any]:
        v = self._get(key)
        if not isinstance(v, list):
            raise DataError(f"{self.where}.{key}: expected a list, got {type(v).__name__}")
        return v

    def texts(self, key: str) -> tuple[str, ...]:
        out = tuple(self.items(key))
        if not all(isinstance(s, str) for s in out):
            raise DataError(f"{self.where}.{key}: expected a list of strings")
        return out

    def numbers(self, key: str, *, optional_items: bool = False) -> tuple[Any, ...]:
        out = tuple(self.items(key))
        for v in out:
            if v is None and optional_items:
                continue
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise DataError(f"{self.where}.{key}: expected a list of numbers, got {v!r}")
        return tuple(None if v is None else float(v) for v in out)

    def obj(self, key: str) -> _Doc:
        return _Doc(self._get(key), f"{self.where}.{key}")

    def opt_obj(self, key: str) -> _Doc | None:
        return None if self.data.get(key) is None else self.obj(key)

    def objs(self, key: str) -> list[_Doc]:
        return [_Doc(v, f"{self.where}.{key}[{i}]") for i, v in enumerate(self.items(key))]

    def text_map(self, key: str) -> dict[str, str]:
        v = self._get(key)
        if not isinstance(v, Mapping) or not all(
                isinstance(k, str) and isinstance(x, str) for k, x in v.items()):
            raise DataError(f"{self.where}.{key}: expected an object of strings")
        return dict(v)

    def raw(self, key: str) -> Any:
        return self._get(key)


@dataclass(frozen=True)
class MemberConfig:
    """One tree model (a :class:`~trainer.benchmark.methods.FeaturePolicy`)."""

    label: str
    feature_set: str  # "pose" | "view" | "view_only"
    residual: bool
    weighting: str  # "none" | "spread"
    target: str  # "z" | "centred"
    max_iter: int
    learning_rate: float
    max_leaf_nodes: int
    l2: float
    seed: int
    description: str  # trainer.benchmark.methods.describe()
    n_trees: int
    n_nodes: int
    has_prior: bool  # its pose table is stored (the prior is one of its features)

    @classmethod
    def from_doc(cls, d: _Doc) -> MemberConfig:
        for key, allowed in (("feature_set", ("pose", "view", "view_only")),
                             ("weighting", ("none", "spread")), ("target", ("z", "centred"))):
            if d.text(key) not in allowed:
                raise DataError(f"{d.where}.{key}: {d.text(key)!r} is not one of {allowed}")
        return cls(d.text("label"), d.text("feature_set"), d.flag("residual"),
                   d.text("weighting"), d.text("target"), d.integer("max_iter"),
                   d.number("learning_rate"), d.integer("max_leaf_nodes"), d.number("l2"),
                   d.integer("seed"), d.text("description"), d.integer("n_trees"),
                   d.integer("n_nodes"), d.flag("has_prior"))


@dataclass(frozen=True)
class FeatureSettings:
    """What the features were computed with (:mod:`trainer.benchmark.features`): a model
    is refused where the code computes them differently."""

    features_version: int  # trainer.benchmark.data.FEATURES_VERSION
    feature_names: tuple[str, ...]  # columns of the rows the trees split on
    radii_m: tuple[float, ...]  # of the Betti numbers
    view_voxel_m: float | None  # voxel filter of the views (the view store's); None: none
    normal_radius_m: float
    normal_neighbours: int
    facing_cos: float
    grazing_cos: float
    incidence_floor: float
    projection_cell_m: float
    coarse_cell_m: float
    hull_sample: int

    @classmethod
    def current(cls, feature_names: tuple[str, ...], radii_m: tuple[float, ...],
                view_voxel_m: float | None) -> FeatureSettings:
        """The settings of the code as it is (constants of the features module)."""
        from trainer.benchmark import features as f
        from trainer.benchmark.data import FEATURES_VERSION

        return cls(FEATURES_VERSION, tuple(feature_names), tuple(float(r) for r in radii_m),
                   view_voxel_m, f.NORMAL_RADIUS_M, f.NORMAL_NEIGHBOURS, f.FACING_COS,
                   f.GRAZING_COS, f.INCIDENCE_FLOOR, f.PROJECTION_CELL_M, f.COARSE_CELL_M,
                   f.HULL_SAMPLE)

    def code_mismatches(self) -> list[str]:
        """How the code's feature computation differs from this model's (empty: none)."""
        now = FeatureSettings.current(self.feature_names, self.radii_m, self.view_voxel_m)
        return [f"{k} {v!r} in the model, {getattr(now, k)!r} in the code"
                for k, v in asdict(self).items() if v != asdict(now)[k]
                and k not in ("features_version", "feature_names", "radii_m", "view_voxel_m")]

    @classmethod
    def from_doc(cls, d: _Doc) -> FeatureSettings:
        return cls(d.integer("features_version"), d.texts("feature_names"),
                   tuple(float(r) for r in d.numbers("radii_m")), d.opt_number("view_voxel_m"),
                   d.number("normal_radius_m"), d.integer("normal_neighbours"),
                   d.number("facing_cos"), d.number("grazing_cos"), d.number("incidence_floor"),
                   d.number("projection_cell_m"), d.number("coarse_cell_m"),
                   d.integer("hull_sample"))


@dataclass(frozen=True)
class TrainingData:
    """What the model was trained on."""

    alpha: float  # weight of beta1 in the topological value V
    bench_size: str | None  # demo | medium | paper (None: unknown)
    training_objects: tuple[str, ...]
    families: dict[str, str]  # training object -> family ("unknown" where not known)
    split_version: int
    n_yaw: int
    n_pitch: int

    @property
    def training_families(self) -> tuple[str, ...]:
        return tuple(sorted(set(self.families.values())))

    @classmethod
    def from_doc(cls, d: _Doc) -> TrainingData:
        return cls(d.number("alpha"), d.opt_text("bench_size"), d.texts("training_objects"),
                   d.text_map("families"), d.integer("split_version"), d.integer("n_yaw"),
                   d.integer("n_pitch"))


@dataclass(frozen=True)
class Figure:
    """A point estimate with its 95 % bootstrap interval."""

    estimate: float | None
    low: float | None
    high: float | None

    @classmethod
    def from_doc(cls, d: _Doc) -> Figure:
        return cls(d.opt_number("estimate"), d.opt_number("low"), d.opt_number("high"))

    def text(self) -> str:
        if self.estimate is None:
            return "n/a"
        if self.low is None or self.high is None:
            return f"{self.estimate:.3f}"
        return f"{self.estimate:.3f} [{self.low:.3f}, {self.high:.3f}]"


@dataclass(frozen=True)
class CandidateFigures:
    """One candidate configuration on the validation folds."""

    label: str
    description: str
    validation_score: float | None  # pooled over the folds (normalised score)
    per_fold: tuple[float | None, ...]

    @classmethod
    def from_doc(cls, d: _Doc) -> CandidateFigures:
        return cls(d.text("label"), d.text("description"), d.opt_number("validation_score"),
                   d.numbers("per_fold", optional_items=True))


@dataclass(frozen=True)
class ValidationFigures:
    """The bench's figures for the run the model comes from (its ``results.json``)."""

    results_file: str
    chosen: str  # the candidate cross-validation chose
    candidates: tuple[CandidateFigures, ...]
    test_score: Figure | None  # the default policy's normalised score, test families
    test_states: int | None
    test_objects: tuple[str, ...]

    @classmethod
    def from_doc(cls, d: _Doc) -> ValidationFigures:
        ts = d.opt_obj("test_score")
        return cls(d.text("results_file"), d.text("chosen"),
                   tuple(CandidateFigures.from_doc(c) for c in d.objs("candidates")),
                   None if ts is None else Figure.from_doc(ts), d.opt_integer("test_states"),
                   d.texts("test_objects"))


@dataclass(frozen=True)
class Provenance:
    """Where and when the file was made."""

    created_utc: str  # ISO 8601
    git_commit: str | None
    git_dirty: bool | None  # the working tree had uncommitted changes
    source_bundle: str
    source_bundle_sha256: str
    sklearn_version: str
    topo_nbv_version: str

    @classmethod
    def from_doc(cls, d: _Doc) -> Provenance:
        return cls(d.text("created_utc"), d.opt_text("git_commit"), d.opt_flag("git_dirty"),
                   d.text("source_bundle"), d.text("source_bundle_sha256"),
                   d.text("sklearn_version"), d.text("topo_nbv_version"))


@dataclass(frozen=True)
class ModelMetadata:
    """The metadata document of a model file."""

    candidate: str  # the benchmark candidate's label, e.g. view_only_ensemble
    description: str  # trainer.benchmark.methods.describe() of the policy
    ensemble: bool  # scores: mean of the members' per-state standardised scores
    rig: dict[str, Any]  # recordings.rig.RigGeometry of the grid, as a dict
    members: tuple[MemberConfig, ...]
    features: FeatureSettings
    training: TrainingData
    validation: ValidationFigures | None
    provenance: Provenance

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: object, where: str) -> ModelMetadata:
        d = _Doc(data, where)
        val = d.opt_obj("validation")
        rig = d.raw("rig")
        if not isinstance(rig, dict):
            raise DataError(f"{where}.rig: expected a JSON object")
        return cls(d.text("candidate"), d.text("description"), d.flag("ensemble"), rig,
                   tuple(MemberConfig.from_doc(m) for m in d.objs("members")),
                   FeatureSettings.from_doc(d.obj("features")),
                   TrainingData.from_doc(d.obj("training")),
                   None if val is None else ValidationFigures.from_doc(val),
                   Provenance.from_doc(d.obj("provenance")))

    def summary(self) -> str:
        """One line: what the model is (used by ``predict`` when it picks the shipped one)."""
        t = self.training
        size = f" at size {t.bench_size}" if t.bench_size else ""
        return (f"{self.candidate}, trained on {len(t.training_objects)} objects{size}, "
                f"{t.n_yaw} x {t.n_pitch} grid")
