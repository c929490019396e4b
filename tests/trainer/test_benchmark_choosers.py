"""The benchmark's trained choosers and the paper network's reuse rule."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from trainer.actions import ActionGrid
from trainer.benchmark.choosers import FarthestChooser, TableChooser
from trainer.benchmark.episodes import EpisodeState
from trainer.benchmark.paper import PaperNetwork, PaperSettings, tables_fingerprint
from trainer.policy.geometry import angle_matrix_deg
from trainer.tables import ObjectTable

GRID = ActionGrid(4, 2)


def _state(taken: tuple[int, ...]) -> EpisodeState:
    allowed = np.ones(GRID.n_actions, dtype=bool)
    allowed[list(taken)] = False
    return EpisodeState("o", taken, np.zeros((0, 3), np.float32), allowed)


def test_farthest_chooser_maximises_the_smallest_angle_to_the_views_taken() -> None:
    angles = angle_matrix_deg(GRID)
    ch = FarthestChooser("farthest", GRID)
    for taken in ((0,), (0, 5), (1, 2, 7)):
        s = ch.scores(_state(taken))
        np.testing.assert_allclose(s, angles[list(taken)].min(axis=0))
        best = int(np.argmax(np.where(_state(taken).allowed, s, -np.inf)))
        assert best not in taken
        assert s[best] == pytest.approx(max(angles[list(taken)].min(axis=0)))


def test_table_chooser_reads_the_row_of_the_last_view() -> None:
    table = np.arange(GRID.n_actions ** 2, dtype=np.float64).reshape(GRID.n_actions, -1)
    ch = TableChooser("t", table)
    np.testing.assert_array_equal(ch.scores(_state((3, 6))), table[6])
    flat = TableChooser("f", table[0])
    np.testing.assert_array_equal(flat.scores(_state((3,))), table[0])


def _tables(seed: int) -> dict[str, ObjectTable]:
    rng = np.random.default_rng(seed)
    out = {}
    A = GRID.n_actions
    for name in ("a", "b"):
        b = rng.integers(0, 20, size=(A, A, 3, 2)).astype(np.int32)
        b = np.maximum(b, b.transpose(1, 0, 2, 3))
        out[name] = ObjectTable(name, (0.002, 0.003, 0.004), b, np.ones(A, bool), GRID)
    return out


def test_paper_network_is_reused_only_for_the_same_tables(tmp_path: Path) -> None:
    settings = PaperSettings(cycles=1, train_batches=2, test_batches=1, batch_size=8)
    path = tmp_path / "paper.pt"
    tables = _tables(0)
    PaperNetwork(path).fit(tables, settings, 0.15, db=tmp_path / "db")
    stamp = path.with_name(path.name + ".tables")
    assert stamp.read_text() == tables_fingerprint(tables)
    first = path.stat().st_mtime_ns
    PaperNetwork(path).fit(tables, settings, 0.15, db=tmp_path / "db")
    assert path.stat().st_mtime_ns == first, "identical run retrained"
    other = _tables(1)
    assert tables_fingerprint(other) != tables_fingerprint(tables)
    PaperNetwork(path).fit(other, settings, 0.15, db=tmp_path / "db")
    assert path.stat().st_mtime_ns != first, "other tables reused a stale network"
    assert stamp.read_text() == tables_fingerprint(other)
