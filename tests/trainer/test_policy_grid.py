"""Training adopts the action grid the tables were bucketed on."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from recordings.rig import RigGeometry
from trainer.actions import ActionGrid
from trainer.errors import ConfigError
from trainer.policy.config import TrainConfig
from trainer.policy.train import adopt_table_grid, train
from trainer.tables import ObjectTable
from trainer.testing.tables import synthetic_tables


def _with_grid(grid: ActionGrid, seed: int = 0) -> dict[str, ObjectTable]:
    return {
        n: dataclasses.replace(t, grid=grid)
        for n, t in synthetic_tables(grid, 2, seed=seed).items()
    }


def test_grid_of_the_tables_is_adopted(tmp_path: Path) -> None:
    rig = RigGeometry(crop_half_extent_m=0.12)
    grid = ActionGrid(4, 2, rig)
    cfg = TrainConfig(db=tmp_path / "t.npz", out=tmp_path / "m.pt", cycles=1,
                      train_batches=2, test_batches=1, batch_size=8, show_progress=False)
    assert cfg.grid.n_actions == 200
    adopted = adopt_table_grid(cfg, _with_grid(grid))
    assert (adopted.n_yaw, adopted.n_pitch, adopted.rig) == (4, 2, rig)
    res = train(adopted, _with_grid(grid))
    assert res.cycles_done == 1


def test_tables_without_a_grid_keep_the_config(tmp_path: Path) -> None:
    cfg = TrainConfig(db=tmp_path / "t.npz", out=tmp_path / "m.pt")
    assert adopt_table_grid(cfg, synthetic_tables(ActionGrid(4, 2), 1)) is cfg


def test_tables_on_different_grids_are_refused(tmp_path: Path) -> None:
    cfg = TrainConfig(db=tmp_path / "t.npz", out=tmp_path / "m.pt")
    a = _with_grid(ActionGrid(4, 2))
    b = {f"{n}b": t for n, t in _with_grid(ActionGrid(2, 4)).items()}
    with pytest.raises(ConfigError, match="different grids"):
        adopt_table_grid(cfg, {**a, **b})
