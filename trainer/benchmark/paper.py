"""The paper's network as a benchmark method: the bandit policy of
:mod:`trainer.policy` in its ``paper`` mode, trained on the fold's training objects."""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray

from trainer.actions import ActionGrid
from trainer.policy.checkpoint import Checkpoint
from trainer.policy.config import SplitConfig, TrainConfig
from trainer.policy.dataset import StateSet, bucket_angles, encode, encode_states
from trainer.policy.train import adopt_table_grid, greedy_values, train
from trainer.tables import ObjectTable


@dataclass(frozen=True)
class PaperSettings:
    """Training size of the paper network in the benchmark (the paper: 1,000 cycles of
    512 + 512 batches of 64)."""

    cycles: int = 60
    train_batches: int = 128
    test_batches: int = 16
    batch_size: int = 64
    seed: int = 0


def tables_fingerprint(tables: Mapping[str, ObjectTable]) -> str:
    """SHA-256 of the tables' contents (names, radii, Betti numbers, valid buckets)."""
    h = hashlib.sha256()
    for name in sorted(tables):
        t = tables[name]
        h.update(name.encode())
        h.update(repr(t.radii_m).encode())
        h.update(np.ascontiguousarray(t.betti, dtype=np.int32).tobytes())
        h.update(np.ascontiguousarray(t.valid, dtype=np.bool_).tobytes())
    return h.hexdigest()


def file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class PaperNetwork:
    """The paper network, trained (or reloaded) at ``path``."""

    privileged = False

    def __init__(self, path: Path, name: str = "paper network") -> None:
        self.path = path
        self.name = name
        self._ck: Checkpoint | None = None
        self._net: torch.nn.Module | None = None

    def fit(self, tables: Mapping[str, ObjectTable], settings: PaperSettings,
            alpha: float, *, db: Path, view_voxel_m: float | None = None) -> PaperNetwork:
        """Train on ``tables`` (or reload a finished run at ``path`` with the same
        configuration and table contents: the fingerprint beside it, ``path.tables``);
        ``db``: the hash table they come from (kept in the checkpoint for ``nbv-train
        eval``); ``view_voxel_m``: the views' voxel filter, kept for ``nbv-train predict``."""
        fingerprint = tables_fingerprint(tables)
        stamp = self.path.with_name(self.path.name + ".tables")
        cfg = TrainConfig(
            db=db, out=self.path, mode="paper", alpha=alpha,
            objects=tuple(sorted(tables)), cycles=settings.cycles,
            train_batches=settings.train_batches, test_batches=settings.test_batches,
            batch_size=settings.batch_size, seed=settings.seed, show_progress=False,
            split=SplitConfig(heldout_view_fraction=0.1, seed=settings.seed), overwrite=True,
        )
        cfg = adopt_table_grid(cfg, tables)
        if self.path.exists() and stamp.is_file() and stamp.read_text() == fingerprint:
            old = Checkpoint.load(self.path)
            if (not old.config.differences(cfg) and old.cycles_done == cfg.cycles
                    and old.training_objects == tuple(sorted(tables))):
                return self._load(old)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        stamp.unlink(missing_ok=True)
        train(cfg, tables, view_voxel_m=view_voxel_m)
        stamp.write_text(fingerprint)
        return self._load(Checkpoint.load(self.path))

    @classmethod
    def load(cls, path: Path) -> PaperNetwork:
        return cls(path)._load(Checkpoint.load(path))

    def _load(self, ck: Checkpoint) -> PaperNetwork:
        self._ck = ck
        self._net = ck.build_network()
        return self

    @property
    def checkpoint(self) -> Checkpoint:
        if self._ck is None:
            raise RuntimeError("PaperNetwork.fit() first")
        return self._ck

    def scores(self, states: StateSet) -> NDArray[np.float64]:
        ck = self.checkpoint
        obs = encode_states(states, ck.config.grid, ck.config.observation, ck.normalisation)
        return self._values(obs)

    def score_observation(self, betti: NDArray[np.floating], last_action: int,
                          grid: ActionGrid) -> NDArray[np.float64]:
        """Values of every action for one state: Betti pairs (R, 2) of the cloud so far,
        the pose of the last view (its bucket centre)."""
        ck = self.checkpoint
        yaw, pitch = bucket_angles(np.array([last_action], dtype=np.int64), grid)
        obs = encode(np.asarray(betti, dtype=np.float64)[None], yaw, pitch, grid=grid,
                     cfg=ck.config.observation, norm=ck.normalisation)
        return self._values(obs)[0]

    def _values(self, obs: NDArray[np.float32]) -> NDArray[np.float64]:
        assert self._net is not None and self._ck is not None
        v = greedy_values(self._net, torch.from_numpy(obs))  # type: ignore[arg-type]
        return np.asarray(v.numpy(), dtype=np.float64) * self._ck.normalisation.reward_scale
