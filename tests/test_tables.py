"""ObjectTable: values and rewards from Betti numbers."""

from __future__ import annotations

import numpy as np
import pytest

from trainer.errors import DataError
from trainer.tables import ObjectTable


def _table() -> ObjectTable:
    A, R = 3, 2
    betti = np.zeros((A, A, R, 2), dtype=np.int32)
    betti[..., 0] = 4  # beta0 per radius
    betti[..., 1] = 2  # beta1 per radius
    betti[0, 1, :, 0] = betti[1, 0, :, 0] = 1  # the union of 0 and 1 connects
    betti[2, 2] = -1  # unknown
    return ObjectTable("t", (0.002, 0.003), betti, np.array([True, True, False]))


def test_values_and_rewards() -> None:
    t = _table()
    v = t.values(0.15)
    assert v[0, 0] == pytest.approx(0.15 * 4 - 0.85 * 8)
    assert v[0, 1] == pytest.approx(0.15 * 4 - 0.85 * 2)
    assert np.isnan(v[2, 2])
    r = t.rewards(0.15)
    assert r[0, 1] == pytest.approx(0.85 * 6)
    assert r[0, 0] == 0.0
    assert np.isnan(r[0, 2]) and np.isnan(r[2, 0])


def test_shape_checked() -> None:
    with pytest.raises(DataError, match="does not match"):
        ObjectTable("t", (0.002,), np.zeros((2, 2, 2, 2), np.int32), np.ones(2, bool))


def test_grid_must_match_the_action_count() -> None:
    from trainer.actions import ActionGrid

    t = _table()
    ok = ObjectTable("t", t.radii_m, t.betti, t.valid, grid=ActionGrid(3, 1))
    assert ok.grid is not None and ok.grid.n_actions == 3
    with pytest.raises(DataError, match="grid 20 x 10 has 200"):
        ObjectTable("t", t.radii_m, t.betti, t.valid, grid=ActionGrid())
