"""Greedy multi-view NBV episodes against the ground truth.

An episode starts from an initial view of an object and takes ``k_views`` further views
one at a time; the state is the union (concatenation) of the views taken so far. At each
step the chooser scores every action and the runner takes the allowed action (has a view,
not yet taken) of highest score. Conventions:

* Ties go to the lowest action index. NaN and -inf mean "never"; when no allowed action
  has a usable score (all NaN or -inf), the runner takes the lowest allowed index and
  counts the step as a fallback (:attr:`ChooserEpisodes.fallbacks`).
* Initial views: for each object, a seeded uniform sample of its views without
  replacement (seed from ``(cfg.seed, object name)``; starts repeat only when an object
  has fewer views than episodes), the same for every chooser.
* A chooser is run ``repeats`` times from each start (default: ``cfg.random_repeats``
  for a :class:`RandomChooser`, 1 otherwise); per-episode values are means over repeats.
* Index ``j`` of every curve is the state after ``j`` further views (0: initial view
  alone). Coverage and Chamfer follow :mod:`trainer.benchmark.coverage` and are kept
  incrementally (covered masks ORed, nearest distances minimised), which equals
  evaluating the union cloud.
* Coverage AUC over the first k further views is the mean of the coverage after
  1, ..., k further views (the initial view, shared by all choosers, is left out).
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Protocol

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from tqdm import tqdm

from trainer.benchmark.coverage import (
    GroundTruth,
    cloud_to_gt_distances_m,
    covered_mask,
    gt_to_cloud_distances_m,
)
from trainer.errors import ConfigError, DataError
from trainer.topology import BettiNumbers, compute_betti
from trainer.topology.edges import check_radii


@dataclass(frozen=True, eq=False)
class EpisodeObject:
    """One object of the benchmark: its registered views and its ground truth."""

    name: str
    family: str
    views: Mapping[int, NDArray[np.float32]]  # action (bucket) -> view cloud, object frame, m
    n_actions: int  # size of the action grid (actions without a view are never chosen)
    ground_truth: GroundTruth

    def __post_init__(self) -> None:
        if self.n_actions < 1:
            raise DataError(f"object {self.name!r}: n_actions must be >= 1, got {self.n_actions}")
        for a, cloud in self.views.items():
            if not 0 <= int(a) < self.n_actions:
                raise DataError(
                    f"object {self.name!r}: view of action {a} outside [0, {self.n_actions})"
                )
            shape = np.shape(cloud)
            if len(shape) != 2 or shape[1] != 3:
                raise DataError(
                    f"object {self.name!r}: view of action {a} must be (N, 3), got {shape}"
                )

    @property
    def actions(self) -> tuple[int, ...]:
        """The actions with a view, ascending."""
        return tuple(sorted(int(a) for a in self.views))

    @cached_property
    def geometry(self) -> _ViewGeometry:
        """Per-view coverage and Chamfer terms against the ground truth (computed once,
        shared by the runner and the coverage oracle)."""
        return _ViewGeometry.of(self)


@dataclass
class EpisodeState:
    """What a chooser sees at one step of an episode (arrays are read-only)."""

    object_name: str
    taken: tuple[int, ...]  # actions taken so far; taken[0] is the initial view
    cloud: NDArray[np.float32]  # concatenation of the taken views (object frame, metres)
    allowed: NDArray[np.bool_]  # (A,) has a view and not yet taken
    radii_m: tuple[float, ...] = (0.002, 0.003, 0.004)  # radii of betti()
    _betti: BettiNumbers | None = field(default=None, init=False, repr=False)

    @property
    def n_actions(self) -> int:
        return int(self.allowed.shape[0])

    @property
    def betti_evaluations(self) -> int:
        """1 once :meth:`betti` has been computed for this state, else 0."""
        return 0 if self._betti is None else 1

    def betti(self) -> BettiNumbers:
        """Betti numbers of :attr:`cloud` at :attr:`radii_m` (computed on the first call,
        then cached)."""
        if self._betti is None:
            self._betti = compute_betti(self.cloud, self.radii_m)
        return self._betti


class ViewChooser(Protocol):
    """A method choosing the next view from the state of an episode."""

    @property
    def name(self) -> str: ...

    @property
    def privileged(self) -> bool:
        """True if it sees more than the policy (candidate clouds or the ground truth)."""
        ...

    def scores(self, state: EpisodeState) -> NDArray[np.float64]:
        """(A,) scores, higher is better; NaN or -inf: never."""
        ...


def _objects_by_name(objects: Sequence[EpisodeObject]) -> dict[str, EpisodeObject]:
    out: dict[str, EpisodeObject] = {}
    for o in objects:
        if o.name in out:
            raise ConfigError(f"object name {o.name!r} appears twice")
        out[o.name] = o
    return out


def _lookup(objects: Mapping[str, EpisodeObject], name: str, chooser: str) -> EpisodeObject:
    obj = objects.get(name)
    if obj is None:
        raise DataError(f"{chooser}: no views of object {name!r} (known: {sorted(objects)})")
    return obj


class RandomChooser:
    """A uniformly random allowed action: the scores are i.i.d. uniform numbers from one
    generator seeded once (a run is reproducible for the same objects, choosers and
    configuration; repeats draw different actions)."""

    def __init__(self, seed: int = 0, name: str = "random") -> None:
        self.seed = seed
        self._name = name
        self._rng = np.random.default_rng(seed)

    @property
    def name(self) -> str:
        return self._name

    @property
    def privileged(self) -> bool:
        return False

    def scores(self, state: EpisodeState) -> NDArray[np.float64]:
        return self._rng.random(state.n_actions)


class NewSurfaceChooser:
    """PRIVILEGED (sees the candidates' clouds): the candidate view with most points
    farther than ``distance_m`` from the current union. With ``sample_points`` set, the
    count is estimated from a fixed seeded sample of each candidate's points, scaled to
    its size; ``None``: every point."""

    def __init__(
        self,
        objects: Sequence[EpisodeObject],
        distance_m: float = 0.002,
        sample_points: int | None = 2000,
        seed: int = 0,
        name: str = "new surface",
    ) -> None:
        if not distance_m > 0.0:
            raise ConfigError(f"NewSurfaceChooser: distance_m must be > 0, got {distance_m}")
        if sample_points is not None and sample_points < 1:
            raise ConfigError(f"NewSurfaceChooser: sample_points must be >= 1, got {sample_points}")
        self._objects = _objects_by_name(objects)
        self.distance_m = distance_m
        self.sample_points = sample_points
        self.seed = seed
        self._name = name
        self._samples: dict[str, dict[int, tuple[NDArray[np.float64], float]]] = {}

    @property
    def name(self) -> str:
        return self._name

    @property
    def privileged(self) -> bool:
        return True

    def _candidate_samples(
        self, obj: EpisodeObject
    ) -> dict[int, tuple[NDArray[np.float64], float]]:
        """action -> (sampled points, scale = view size / sample size)."""
        got = self._samples.get(obj.name)
        if got is None:
            rng = np.random.default_rng([self.seed, zlib.crc32(obj.name.encode())])
            got = {}
            for a in obj.actions:
                pts = np.asarray(obj.views[a], dtype=np.float64)
                n = pts.shape[0]
                if self.sample_points is not None and n > self.sample_points:
                    pick = rng.choice(n, size=self.sample_points, replace=False)
                    got[a] = (pts[pick], n / self.sample_points)
                else:
                    got[a] = (pts, 1.0)
            self._samples[obj.name] = got
        return got

    def scores(self, state: EpisodeState) -> NDArray[np.float64]:
        obj = _lookup(self._objects, state.object_name, self.name)
        samples = self._candidate_samples(obj)
        out = np.full(state.n_actions, np.nan)
        tree = cKDTree(np.asarray(state.cloud, dtype=np.float64)) if state.cloud.size else None
        for a in np.flatnonzero(state.allowed):
            pts, scale = samples[int(a)]
            if tree is None or pts.shape[0] == 0:
                out[a] = float(pts.shape[0]) * scale
                continue
            d, _ = tree.query(pts, k=1, distance_upper_bound=self.distance_m * (1 + 1e-9))
            out[a] = float(np.count_nonzero(d > self.distance_m)) * scale
        return out


@dataclass(frozen=True, eq=False)
class _ViewGeometry:
    """Per-view quantities of one object from which every state's coverage and Chamfer
    follow exactly: covered masks, GT-to-view nearest distances, and the sum and count
    of the view-to-GT distances."""

    masks: Mapping[int, NDArray[np.bool_]]  # action -> (n,) covered GT samples
    gt_to_view_m: Mapping[int, NDArray[np.float64]]  # action -> (n,) GT -> view distance
    view_to_gt_sum_m: Mapping[int, float]  # action -> sum over view points of view -> GT
    n_points: Mapping[int, int]  # action -> points in the view

    @staticmethod
    def of(obj: EpisodeObject) -> _ViewGeometry:
        gt = obj.ground_truth
        masks, fwd, bwd, count = {}, {}, {}, {}
        for a in obj.actions:
            v = obj.views[a]
            masks[a] = covered_mask(gt, v)
            fwd[a] = gt_to_cloud_distances_m(gt, v)
            bwd[a] = float(cloud_to_gt_distances_m(gt, v).sum())
            count[a] = int(np.shape(v)[0])
        return _ViewGeometry(masks, fwd, bwd, count)

    def union_mask(self, taken: Sequence[int]) -> NDArray[np.bool_]:
        m = np.zeros_like(self.masks[taken[0]])
        for a in taken:
            m |= self.masks[a]
        return m


class CoverageOracle:
    """PRIVILEGED (sees the ground truth): the candidate maximising the coverage of the
    ground truth after it is added (greedy; covered masks precomputed once per object)."""

    def __init__(self, objects: Sequence[EpisodeObject], name: str = "coverage oracle") -> None:
        self._objects = _objects_by_name(objects)
        self._name = name

    @property
    def name(self) -> str:
        return self._name

    @property
    def privileged(self) -> bool:
        return True

    def scores(self, state: EpisodeState) -> NDArray[np.float64]:
        obj = _lookup(self._objects, state.object_name, self.name)
        geo = obj.geometry
        base = geo.union_mask(state.taken)
        n = base.size
        out = np.full(state.n_actions, np.nan)
        for a in np.flatnonzero(state.allowed):
            out[a] = np.count_nonzero(base | geo.masks[int(a)]) / n
        return out


@dataclass(frozen=True)
class EpisodeConfig:
    """How episodes are run (validated on construction)."""

    n_episodes_per_object: int = 8
    k_views: int = 8  # further views after the initial one
    seed: int = 0  # initial views: seeded uniform sample of each object's views
    radii_m: tuple[float, ...] = (0.002, 0.003, 0.004)  # of EpisodeState.betti()
    random_repeats: int = 8  # repeats of every RandomChooser from each start

    def __post_init__(self) -> None:
        if self.k_views < 1:
            raise ConfigError(f"EpisodeConfig: k_views must be >= 1, got {self.k_views}")
        if self.n_episodes_per_object < 1:
            raise ConfigError(
                "EpisodeConfig: n_episodes_per_object must be >= 1, got "
                f"{self.n_episodes_per_object}"
            )
        if self.random_repeats < 1:
            raise ConfigError(
                f"EpisodeConfig: random_repeats must be >= 1, got {self.random_repeats}"
            )
        object.__setattr__(self, "radii_m", check_radii(self.radii_m))


@dataclass(frozen=True, eq=False)
class ChooserEpisodes:
    """Every episode of one chooser. Shapes: O objects, E episodes per object, R repeats,
    K further views; index j of the last axis of the curves is after j further views."""

    chooser: str
    privileged: bool
    repeats: int
    actions: NDArray[np.int64]  # (O, E, R, K+1) actions taken; [..., 0] the initial view
    coverage: NDArray[np.float64]  # (O, E, R, K+1) share of the GT covered
    chamfer_m: NDArray[np.float64]  # (O, E, R, K+1) symmetric Chamfer distance
    n_points: NDArray[np.int64]  # (O, E, R, K+1) points in the union
    betti_evaluations: NDArray[np.int64]  # (O, E, R) states whose betti() was computed
    fallbacks: NDArray[np.int64]  # (O, E, R) steps with no usable score (lowest allowed)

    @property
    def k_views(self) -> int:
        return int(self.coverage.shape[-1]) - 1


@dataclass(frozen=True)
class PerEpisode:
    """One value per episode (mean over repeats), with the object of each episode, for
    bootstrap intervals over objects and episodes."""

    values: NDArray[np.float64]  # (O*E,) object-major
    object_names: tuple[str, ...]  # (O*E,)
    families: tuple[str, ...]  # (O*E,)
    episode: NDArray[np.int64]  # (O*E,) episode index within its object


@dataclass(frozen=True)
class FamilyMeans:
    """Means over the episodes of one family's objects, at k further views."""

    family: str
    n_objects: int
    n_episodes: int
    k: int
    auc: float
    final_coverage: float
    final_chamfer_m: float


@dataclass(frozen=True, eq=False)
class EpisodeResults:
    """Episodes of every chooser on the same objects from the same initial views."""

    config: EpisodeConfig
    object_names: tuple[str, ...]  # (O,)
    families: tuple[str, ...]  # (O,)
    initial: NDArray[np.int64]  # (O, E) initial action of each episode
    choosers: tuple[ChooserEpisodes, ...]

    @property
    def chooser_names(self) -> tuple[str, ...]:
        return tuple(c.chooser for c in self.choosers)

    def of(self, chooser: str) -> ChooserEpisodes:
        for c in self.choosers:
            if c.chooser == chooser:
                return c
        raise DataError(f"no episodes of chooser {chooser!r} (have {list(self.chooser_names)})")

    def _check_k(self, k: int) -> None:
        if not 1 <= k <= self.config.k_views:
            raise ConfigError(f"k must be in [1, {self.config.k_views}], got {k}")

    def coverage_curve(self, chooser: str) -> NDArray[np.float64]:
        """(K+1,) mean coverage over all episodes (and repeats) after 0..K further views."""
        return np.asarray(self.of(chooser).coverage.mean(axis=(0, 1, 2)))

    def chamfer_curve_m(self, chooser: str) -> NDArray[np.float64]:
        """(K+1,) mean Chamfer distance after 0..K further views."""
        return np.asarray(self.of(chooser).chamfer_m.mean(axis=(0, 1, 2)))

    def _per_episode(self, values: NDArray[np.float64]) -> PerEpisode:
        """``values`` (O, E, R) -> per-episode means over the repeats."""
        n_obj, n_ep = values.shape[:2]
        return PerEpisode(
            values=np.asarray(values.mean(axis=2).reshape(-1)),
            object_names=tuple(n for n in self.object_names for _ in range(n_ep)),
            families=tuple(f for f in self.families for _ in range(n_ep)),
            episode=np.tile(np.arange(n_ep, dtype=np.int64), n_obj),
        )

    def per_episode_auc(self, chooser: str, k: int) -> PerEpisode:
        """Coverage AUC of each episode: mean coverage after 1..k further views."""
        self._check_k(k)
        return self._per_episode(self.of(chooser).coverage[..., 1 : k + 1].mean(axis=-1))

    def per_episode_coverage(self, chooser: str, k: int) -> PerEpisode:
        """Coverage of each episode after k further views."""
        self._check_k(k)
        return self._per_episode(self.of(chooser).coverage[..., k])

    def per_episode_chamfer_m(self, chooser: str, k: int) -> PerEpisode:
        """Chamfer distance of each episode after k further views."""
        self._check_k(k)
        return self._per_episode(self.of(chooser).chamfer_m[..., k])

    def auc(self, chooser: str, k: int) -> float:
        """Coverage AUC over the first k further views: the mean of the coverage after
        1, ..., k further views, averaged over all episodes (in [0, 1])."""
        return float(self.per_episode_auc(chooser, k).values.mean())

    def final_coverage(self, chooser: str, k: int) -> float:
        """Mean coverage after k further views."""
        return float(self.per_episode_coverage(chooser, k).values.mean())

    def final_chamfer_m(self, chooser: str, k: int) -> float:
        """Mean Chamfer distance after k further views."""
        return float(self.per_episode_chamfer_m(chooser, k).values.mean())

    def fallbacks(self, chooser: str) -> int:
        """Steps where no allowed action had a usable score (all repeats counted)."""
        return int(self.of(chooser).fallbacks.sum())

    def betti_evaluations(self, chooser: str) -> int:
        """Betti evaluations the chooser caused (all repeats counted)."""
        return int(self.of(chooser).betti_evaluations.sum())

    def family_means(self, chooser: str, k: int) -> tuple[FamilyMeans, ...]:
        """Per family (sorted by name): AUC, coverage and Chamfer at k."""
        auc = self.per_episode_auc(chooser, k)
        cov = self.per_episode_coverage(chooser, k).values
        ch = self.per_episode_chamfer_m(chooser, k).values
        fam = np.array(auc.families, dtype=object)
        out = []
        for f in sorted(set(self.families)):
            m = fam == f
            out.append(
                FamilyMeans(
                    family=f,
                    n_objects=sum(1 for g in self.families if g == f),
                    n_episodes=int(m.sum()),
                    k=k,
                    auc=float(auc.values[m].mean()),
                    final_coverage=float(cov[m].mean()),
                    final_chamfer_m=float(ch[m].mean()),
                )
            )
        return tuple(out)


def initial_views(obj: EpisodeObject, n_episodes: int, seed: int) -> NDArray[np.int64]:
    """(E,) initial actions: a seeded uniform sample of the object's views without
    replacement (further permutations appended if it has fewer views than episodes)."""
    acts = np.array(obj.actions, dtype=np.int64)
    rng = np.random.default_rng([seed, zlib.crc32(obj.name.encode())])
    reps = -(-n_episodes // acts.size)
    return np.concatenate([rng.permutation(acts) for _ in range(reps)])[:n_episodes]


def pick_action(scores: NDArray[np.float64], allowed: NDArray[np.bool_]) -> tuple[int, bool]:
    """The allowed action of highest score (ties: lowest index) and False; or, if no
    allowed score is usable (all NaN or -inf), the lowest allowed action and True."""
    s = np.where(allowed & ~np.isnan(scores), scores, -np.inf)
    best = int(np.argmax(s))
    if allowed[best] and s[best] > -np.inf:
        return best, False
    return int(np.flatnonzero(allowed)[0]), True


def _default_repeats(chooser: ViewChooser, cfg: EpisodeConfig) -> int:
    return cfg.random_repeats if isinstance(chooser, RandomChooser) else 1


def _run_one(
    obj: EpisodeObject,
    geo: _ViewGeometry,
    chooser: ViewChooser,
    initial: int,
    cfg: EpisodeConfig,
) -> tuple[list[int], list[float], list[float], list[int], int, int]:
    """One episode: actions, coverage, Chamfer, point counts, Betti evaluations, fallbacks."""
    gt_n = obj.ground_truth.n_points
    taken = [initial]
    mask = geo.masks[initial].copy()
    fwd = geo.gt_to_view_m[initial].copy()
    bwd_sum, count = geo.view_to_gt_sum_m[initial], geo.n_points[initial]
    parts = [np.asarray(obj.views[initial], dtype=np.float32)]
    allowed = np.zeros(obj.n_actions, dtype=bool)
    allowed[list(obj.actions)] = True
    allowed[initial] = False

    def chamfer() -> float:
        return float("inf") if count == 0 else 0.5 * (float(fwd.mean()) + bwd_sum / count)

    cov, ch, npts = [float(np.count_nonzero(mask)) / gt_n], [chamfer()], [count]
    n_betti = n_fallback = 0
    for _ in range(cfg.k_views):
        cloud = np.concatenate(parts) if len(parts) > 1 else parts[0].copy()
        parts = [cloud]
        cloud.flags.writeable = False
        view_allowed = allowed.copy()
        view_allowed.flags.writeable = False
        state = EpisodeState(obj.name, tuple(taken), cloud, view_allowed, cfg.radii_m)
        scores = np.asarray(chooser.scores(state), dtype=np.float64)
        if scores.shape != (obj.n_actions,):
            raise DataError(
                f"{chooser.name}: scores of shape {scores.shape} for object {obj.name!r}, "
                f"expected ({obj.n_actions},)"
            )
        n_betti += state.betti_evaluations
        a, fell_back = pick_action(scores, allowed)
        n_fallback += int(fell_back)
        taken.append(a)
        allowed[a] = False
        parts.append(np.asarray(obj.views[a], dtype=np.float32))
        mask |= geo.masks[a]
        np.minimum(fwd, geo.gt_to_view_m[a], out=fwd)
        bwd_sum += geo.view_to_gt_sum_m[a]
        count += geo.n_points[a]
        cov.append(float(np.count_nonzero(mask)) / gt_n)
        ch.append(chamfer())
        npts.append(count)
    return taken, cov, ch, npts, n_betti, n_fallback


def run_episodes(
    objects: Sequence[EpisodeObject],
    choosers: Sequence[ViewChooser],
    cfg: EpisodeConfig,
    progress: bool = False,
    *,
    repeats: Mapping[str, int] | None = None,
) -> EpisodeResults:
    """Run ``cfg.n_episodes_per_object`` episodes of ``cfg.k_views`` further views per
    object for every chooser, from the same initial views.

    ``repeats``: chooser name -> runs from each start (overrides the default of
    ``cfg.random_repeats`` for a :class:`RandomChooser`, 1 otherwise). Raises
    :class:`ConfigError` for an object with fewer than ``k_views + 1`` views, duplicate
    object or chooser names, or a bad repeat count.
    """
    if not objects:
        raise ConfigError("run_episodes: no objects")
    if not choosers:
        raise ConfigError("run_episodes: no choosers")
    _objects_by_name(objects)
    names = [c.name for c in choosers]
    if len(set(names)) != len(names):
        raise ConfigError(f"run_episodes: chooser names must be unique, got {names}")
    for obj in objects:
        if len(obj.views) < cfg.k_views + 1:
            raise ConfigError(
                f"object {obj.name!r} has {len(obj.views)} views, fewer than k_views + 1 = "
                f"{cfg.k_views + 1}"
            )
    rep = {c.name: _default_repeats(c, cfg) for c in choosers}
    for name, r in (repeats or {}).items():
        if name not in rep:
            raise ConfigError(f"run_episodes: repeats for unknown chooser {name!r} (have {names})")
        if r < 1:
            raise ConfigError(f"run_episodes: repeats of {name!r} must be >= 1, got {r}")
        rep[name] = r

    n_obj, n_ep, k1 = len(objects), cfg.n_episodes_per_object, cfg.k_views + 1
    initial = np.stack([initial_views(o, n_ep, cfg.seed) for o in objects])
    shape = {c.name: (n_obj, n_ep, rep[c.name]) for c in choosers}
    actions = {n: np.zeros((*s, k1), dtype=np.int64) for n, s in shape.items()}
    cov = {n: np.zeros((*s, k1)) for n, s in shape.items()}
    ch = {n: np.zeros((*s, k1)) for n, s in shape.items()}
    npts = {n: np.zeros((*s, k1), dtype=np.int64) for n, s in shape.items()}
    n_betti = {n: np.zeros(s, dtype=np.int64) for n, s in shape.items()}
    n_fall = {n: np.zeros(s, dtype=np.int64) for n, s in shape.items()}

    bar = tqdm(total=n_obj * len(choosers), desc="episodes", unit="run", disable=not progress)
    try:
        for o, obj in enumerate(objects):
            geo = obj.geometry
            for chooser in choosers:
                n = chooser.name
                bar.set_postfix_str(f"{obj.name} / {n}", refresh=False)
                for e in range(n_ep):
                    for r in range(rep[n]):
                        t, c, d, p, b, f = _run_one(obj, geo, chooser, int(initial[o, e]), cfg)
                        actions[n][o, e, r] = t
                        cov[n][o, e, r] = c
                        ch[n][o, e, r] = d
                        npts[n][o, e, r] = p
                        n_betti[n][o, e, r] = b
                        n_fall[n][o, e, r] = f
                bar.update(1)
    finally:
        bar.close()

    return EpisodeResults(
        config=cfg,
        object_names=tuple(o.name for o in objects),
        families=tuple(o.family for o in objects),
        initial=initial,
        choosers=tuple(
            ChooserEpisodes(
                chooser=c.name,
                privileged=bool(c.privileged),
                repeats=rep[c.name],
                actions=actions[c.name],
                coverage=cov[c.name],
                chamfer_m=ch[c.name],
                n_points=npts[c.name],
                betti_evaluations=n_betti[c.name],
                fallbacks=n_fall[c.name],
            )
            for c in choosers
        ),
    )
