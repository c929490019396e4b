"""The benchmark's split of the catalogue, by family, fixed in code before any tuning.

Objects are grouped by family (recorded by the simulator in each session's metadata,
``extra["object_family"]``). Every object of a family has the same role:

* ``test``: the families the reported figures are computed on. They are looked at once
  per reported run: nothing trains, tunes or selects on them.
* ``dev``: the development families, used for k-fold cross-validation grouped by
  family (each fold holds out the families of :data:`DEV_FOLDS` ``[k]`` for validation
  and trains on the others) and, once a configuration is chosen, for training the model
  that is tested.
* ``external``: any other family (a lab's own meshes: ``user``, real recordings without
  a family): never trained on, evaluated when asked.

Changing these tuples changes the benchmark; they are part of its version
(:data:`SPLIT_VERSION`), which the report prints.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

from trainer.errors import ConfigError

SPLIT_VERSION = 1

TEST_FAMILIES: tuple[str, ...] = ("knot", "pipe", "frame")

#: Development families by cross-validation fold (k = 4).
DEV_FOLDS: tuple[tuple[str, ...], ...] = (
    ("perforated", "furniture"),
    ("bracket", "organic"),
    ("gear", "lattice"),
    ("vessel",),
)

Role = Literal["dev", "test", "external"]


def family_role(family: str) -> Role:
    if family in TEST_FAMILIES:
        return "test"
    if any(family in fold for fold in DEV_FOLDS):
        return "dev"
    return "external"


def fold_of(family: str) -> int | None:
    """The cross-validation fold a development family is validated in (None otherwise)."""
    for k, fold in enumerate(DEV_FOLDS):
        if family in fold:
            return k
    return None


@dataclass(frozen=True)
class Fold:
    """One cross-validation fold: objects to train on and to validate on."""

    index: int
    train_objects: tuple[str, ...]
    val_objects: tuple[str, ...]


@dataclass(frozen=True)
class BenchmarkSplit:
    """The objects at hand, by role and fold."""

    families: Mapping[str, str]  # object -> family
    dev_objects: tuple[str, ...]
    test_objects: tuple[str, ...]
    external_objects: tuple[str, ...]
    folds: tuple[Fold, ...]

    def role(self, object_name: str) -> Role:
        return family_role(self.families[object_name])


def make_split(families: Mapping[str, str], *, min_folds: int = 2) -> BenchmarkSplit:
    """The split of the objects ``families`` (object -> family) by the fixed tables.

    Folds whose validation families have no object here are dropped; fewer than
    ``min_folds`` usable folds is an error naming the families present.
    """
    names = sorted(families)
    dev = tuple(n for n in names if family_role(families[n]) == "dev")
    test = tuple(n for n in names if family_role(families[n]) == "test")
    external = tuple(n for n in names if family_role(families[n]) == "external")
    folds: list[Fold] = []
    for k, fams in enumerate(DEV_FOLDS):
        val = tuple(n for n in dev if families[n] in fams)
        train = tuple(n for n in dev if families[n] not in fams)
        if val and train:
            folds.append(Fold(k, train, val))
    if len(folds) < min_folds:
        present = sorted({families[n] for n in names})
        raise ConfigError(
            f"only {len(folds)} usable cross-validation folds (need {min_folds}): the "
            f"development families present are {sorted({families[n] for n in dev})}; "
            f"families present: {present}; folds: {[list(f) for f in DEV_FOLDS]}"
        )
    return BenchmarkSplit(dict(families), dev, test, external, tuple(folds))


def check_disjoint(trained_on: Sequence[str], split: BenchmarkSplit) -> None:
    """Raise if any test-family object is among ``trained_on`` (a leak)."""
    leaked = sorted(set(trained_on) & set(split.test_objects))
    if leaked:
        raise ConfigError(f"test-family objects reached training: {leaked}")
