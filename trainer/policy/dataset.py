"""States of the bandit: every (object, initial view) with its observation and rewards.

Everything the policy trains and is evaluated on is precomputed here once, as arrays:
the Betti pairs of each initial view, the reward of every action from the hash table
(``R[s, a] = V(s U a) - V(s)``), and the mask of the actions whose reward is known.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from trainer.actions import ActionGrid
from trainer.errors import ConfigError, DataError
from trainer.policy.config import ObservationConfig, SplitConfig
from trainer.tables import ObjectTable

NPZ_SUFFIX = ".npz"


# --------------------------------------------------------------------------- tables I/O
def load_tables(path: Path) -> dict[str, ObjectTable]:
    """Tables of a Betti hash table (SQLite, :mod:`trainer.hashtable`) or of an ``.npz``
    written by :func:`save_tables_npz` (synthetic tables for tests and benchmarks)."""
    if not path.exists():
        raise DataError(f"table file {path} does not exist")
    if path.suffix == NPZ_SUFFIX:
        return load_tables_npz(path)
    from trainer.hashtable import load_tables as load_db

    tables: dict[str, ObjectTable] = load_db(path)
    return tables


def table_voxel_size_m(path: Path) -> float | None:
    """Voxel size of the per-view filter the hash table's views went through (None: no
    filter, or a synthetic ``.npz`` table). Prediction applies the same filter."""
    if path.suffix == NPZ_SUFFIX:
        return None
    from trainer.hashtable import HashDB

    with HashDB.open(path, readonly=True) as db:
        settings = db.settings()
    if settings is None:
        return None
    voxel: float | None = settings.voxel_size_m
    return voxel


def save_tables_npz(path: Path, tables: Mapping[str, ObjectTable]) -> None:
    """Write tables to one ``.npz`` (names, radii, betti and valid arrays per object)."""
    arrays: dict[str, NDArray[np.generic]] = {"names": np.array(sorted(tables), dtype=np.str_)}
    for i, name in enumerate(sorted(tables)):
        t = tables[name]
        arrays[f"radii_{i}"] = np.asarray(t.radii_m, dtype=np.float64)
        arrays[f"betti_{i}"] = t.betti.astype(np.int32)
        arrays[f"valid_{i}"] = t.valid.astype(np.bool_)
    np.savez_compressed(path, **arrays)  # type: ignore[arg-type]


def load_tables_npz(path: Path) -> dict[str, ObjectTable]:
    try:
        with np.load(path) as z:
            names = [str(n) for n in z["names"]]
            return {
                name: ObjectTable(
                    name,
                    tuple(float(r) for r in z[f"radii_{i}"]),
                    z[f"betti_{i}"].astype(np.int32),
                    z[f"valid_{i}"].astype(np.bool_),
                )
                for i, name in enumerate(names)
            }
    except (KeyError, ValueError, OSError) as exc:
        raise DataError(f"{path} is not a table file written by save_tables_npz: {exc}") from exc


# --------------------------------------------------------------------------- states
@dataclass(frozen=True)
class StateSet:
    """N states (object, initial view) with their Betti pairs and action rewards."""

    object_names: tuple[str, ...]  # distinct objects; ``object_idx`` indexes this
    object_idx: NDArray[np.int64]  # (N,)
    action: NDArray[np.int64]  # (N,) bucket of the initial view
    betti: NDArray[np.float64]  # (N, R, 2) Betti pairs of the initial view
    rewards: NDArray[np.float64]  # (N, A) reward of each action, NaN where masked
    mask: NDArray[np.bool_]  # (N, A) actions with a known reward
    radii_m: tuple[float, ...]

    @property
    def n_states(self) -> int:
        return int(self.action.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.rewards.shape[1])

    def subset(self, idx: NDArray[np.int64]) -> StateSet:
        return StateSet(
            self.object_names,
            self.object_idx[idx],
            self.action[idx],
            self.betti[idx],
            self.rewards[idx],
            self.mask[idx],
            self.radii_m,
        )

    def keys(self) -> list[tuple[str, int]]:
        """(object name, initial bucket) of every state."""
        return [
            (self.object_names[int(o)], int(a))
            for o, a in zip(self.object_idx, self.action, strict=True)
        ]

    def select(self, keys: Sequence[tuple[str, int]]) -> NDArray[np.int64]:
        """Indices of the given (object, bucket) states that are present (in key order)."""
        where = {k: i for i, k in enumerate(self.keys())}
        return np.array([where[k] for k in keys if k in where], dtype=np.int64)

    def oracle_rewards(self) -> NDArray[np.float64]:
        """(N,) reward of the best action of each state."""
        return np.asarray(np.where(self.mask, self.rewards, -np.inf).max(axis=1))

    def random_rewards(self) -> NDArray[np.float64]:
        """(N,) expected reward of a uniformly random valid action."""
        r = np.where(self.mask, self.rewards, 0.0).sum(axis=1)
        return np.asarray(r / self.mask.sum(axis=1))


def build_states(
    tables: Mapping[str, ObjectTable],
    alpha: float,
    allow_same_view: bool = False,
    objects: Sequence[str] | None = None,
) -> StateSet:
    """All usable states of the given objects (sorted by object, then bucket).

    A state is a valid bucket whose single-view Betti numbers are known and that has at
    least one action with a known reward. The initial bucket itself is masked unless
    ``allow_same_view`` (its reward is 0 by definition).
    """
    names = sorted(tables) if objects is None else list(objects)
    missing = [n for n in names if n not in tables]
    if missing:
        raise DataError(f"objects not in the table: {missing} (have {sorted(tables)})")
    if not names:
        raise DataError("no objects to build states from")
    radii = tables[names[0]].radii_m
    n_actions = tables[names[0]].n_actions
    obj_idx: list[NDArray[np.int64]] = []
    acts: list[NDArray[np.int64]] = []
    bettis: list[NDArray[np.float64]] = []
    rews: list[NDArray[np.float64]] = []
    for i, name in enumerate(names):
        t = tables[name]
        if t.radii_m != radii:
            raise DataError(f"table {name!r} has radii {t.radii_m}, {names[0]!r} has {radii}")
        if t.n_actions != n_actions:
            raise DataError(
                f"table {name!r} has {t.n_actions} actions, {names[0]!r} has {n_actions}"
            )
        r = t.rewards(alpha)
        if not allow_same_view:
            np.fill_diagonal(r, np.nan)
        single = np.stack([t.observation_betti(s) for s in range(t.n_actions)])  # (A, R, 2)
        ok = t.valid & (single >= 0).all(axis=(1, 2)) & np.isfinite(r).any(axis=1)
        states = np.flatnonzero(ok).astype(np.int64)
        obj_idx.append(np.full(states.shape, i, dtype=np.int64))
        acts.append(states)
        bettis.append(single[states].astype(np.float64))
        rews.append(r[states])
    rewards = np.concatenate(rews)
    if rewards.shape[0] == 0:
        raise DataError(f"no usable states in the tables of {names}")
    return StateSet(
        tuple(names),
        np.concatenate(obj_idx),
        np.concatenate(acts),
        np.concatenate(bettis),
        rewards,
        np.isfinite(rewards),
        radii,
    )


@dataclass(frozen=True)
class SplitIndices:
    """Indices into a :class:`StateSet` of the training objects."""

    train: NDArray[np.int64]
    heldout_views: NDArray[np.int64]


def split_views(states: StateSet, cfg: SplitConfig) -> SplitIndices:
    """Hold out ``cfg.heldout_view_fraction`` of each object's states (seeded), keeping
    at least one training state per object."""
    rng = np.random.default_rng(cfg.seed)
    train: list[NDArray[np.int64]] = []
    held: list[NDArray[np.int64]] = []
    for o in range(len(states.object_names)):
        idx = np.flatnonzero(states.object_idx == o).astype(np.int64)
        perm = rng.permutation(idx)
        n_held = min(math.floor(cfg.heldout_view_fraction * idx.size + 0.5), idx.size - 1)
        n_held = max(n_held, 0)
        held.append(np.sort(perm[:n_held]))
        train.append(np.sort(perm[n_held:]))
    return SplitIndices(np.concatenate(train), np.concatenate(held))


# --------------------------------------------------------------------------- observations
@dataclass(frozen=True)
class Normalisation:
    """Statistics fitted on the training states; saved with the checkpoint."""

    betti_mean: tuple[float, ...]  # (2R,) after the transform
    betti_std: tuple[float, ...]
    reward_scale: float  # rewards are divided by this for training

    def to_dict(self) -> dict[str, object]:
        return {
            "betti_mean": list(self.betti_mean),
            "betti_std": list(self.betti_std),
            "reward_scale": self.reward_scale,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, object]) -> Normalisation:
        mean = d["betti_mean"]
        std = d["betti_std"]
        scale = d["reward_scale"]
        if not isinstance(mean, list | tuple) or not isinstance(std, list | tuple):
            raise DataError(f"malformed normalisation in checkpoint: {d}")
        if not isinstance(scale, float | int):
            raise DataError(f"malformed reward scale in checkpoint: {scale!r}")
        return cls(tuple(float(v) for v in mean), tuple(float(v) for v in std), float(scale))


def transform_betti(betti: NDArray[np.floating], cfg: ObservationConfig) -> NDArray[np.float64]:
    """(N, R, 2) Betti pairs -> (N, 2R) features: beta0 at every radius, then beta1."""
    b = np.asarray(betti, dtype=np.float64)
    flat = np.concatenate([b[..., 0], b[..., 1]], axis=1)
    return np.log1p(flat) if cfg.betti_transform == "log1p" else flat


def fit_normalisation(states: StateSet, cfg: ObservationConfig) -> Normalisation:
    f = transform_betti(states.betti, cfg)
    n = f.shape[1]
    if cfg.standardise:
        mean = f.mean(axis=0)
        std = f.std(axis=0)
        std = np.where(std > 1e-8, std, 1.0)
    else:
        mean, std = np.zeros(n), np.ones(n)
    rv = states.rewards[states.mask]
    scale = float(np.std(rv)) if rv.size else 1.0
    if not np.isfinite(scale) or scale < 1e-8:
        scale = max(float(np.max(np.abs(rv))) if rv.size else 1.0, 1.0)
    return Normalisation(tuple(map(float, mean)), tuple(map(float, std)), scale)


def pose_features(
    yaw_rad: NDArray[np.float64], pitch_rad: NDArray[np.float64], grid: ActionGrid
) -> NDArray[np.float64]:
    """(N, 3): sin yaw, cos yaw, pitch scaled to [-1, 1] over the pitch limits."""
    ax = grid.pitch_axis
    lo, hi = ax.angle_rad(ax.min_ticks), ax.angle_rad(ax.max_ticks)
    p = 2.0 * (np.asarray(pitch_rad) - lo) / (hi - lo) - 1.0
    y = np.asarray(yaw_rad)
    return np.stack([np.sin(y), np.cos(y), p], axis=1)


def encode(
    betti: NDArray[np.floating],
    yaw_rad: NDArray[np.float64],
    pitch_rad: NDArray[np.float64],
    *,
    grid: ActionGrid,
    cfg: ObservationConfig,
    norm: Normalisation,
) -> NDArray[np.float32]:
    """Observations (N, D) in the layout of :meth:`ObservationConfig.feature_names`."""
    f = transform_betti(betti, cfg)
    mean = np.asarray(norm.betti_mean)
    std = np.asarray(norm.betti_std)
    if f.shape[1] != mean.shape[0]:
        raise ConfigError(
            f"observation has {f.shape[1] // 2} radii, the model was trained on "
            f"{mean.shape[0] // 2}"
        )
    f = (f - mean) / std
    if cfg.include_pose:
        f = np.concatenate([f, pose_features(yaw_rad, pitch_rad, grid)], axis=1)
    return f.astype(np.float32)


def bucket_angles(actions: NDArray[np.int64], grid: ActionGrid) -> tuple[
    NDArray[np.float64], NDArray[np.float64]
]:
    """Centre (yaw, pitch) angles in radians of the given buckets."""
    ang = np.array([grid.centre_angles_rad(int(a)) for a in actions], dtype=np.float64)
    ang = ang.reshape(-1, 2)
    return ang[:, 0], ang[:, 1]


def encode_states(
    states: StateSet, grid: ActionGrid, cfg: ObservationConfig, norm: Normalisation
) -> NDArray[np.float32]:
    """Observations of table states (pose = the centre of the initial bucket)."""
    yaw, pitch = bucket_angles(states.action, grid)
    return encode(states.betti, yaw, pitch, grid=grid, cfg=cfg, norm=norm)
