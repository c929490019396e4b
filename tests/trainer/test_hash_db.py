"""The SQLite hash table: settings and views recorded, mismatches refused, loading."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest

from trainer.errors import DataError
from trainer.hashtable import (
    Entry,
    HashDB,
    ObjectRecord,
    TableMismatchError,
    TableSettings,
    load_tables,
)

SETTINGS = TableSettings((0.002, 0.003, 0.004), 0.0005, "global")
REC = ObjectRecord("mug", "k" * 64, 6, (0, 1, 3, 5), 0.0005, "global")


def _entry(a: int, b: int, base: int = 0) -> Entry:
    return Entry("mug", a, b, 100 + a + b, (base + a, 1, 1), (b, 2, 0), 0.01)


def _fill(path: Path) -> None:
    with HashDB.open(path) as db:
        db.ensure_settings(SETTINGS)
        db.ensure_object(REC)
        db.add([_entry(0, 0), _entry(0, 3), _entry(3, 5), _entry(5, 5)])


def test_round_trip_to_object_tables(tmp_path: Path) -> None:
    path = tmp_path / "t.sqlite"
    _fill(path)
    assert sqlite3.connect(path).execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    (table,) = load_tables(path).values()
    assert table.object_name == "mug" and table.radii_m == SETTINGS.radii_m
    assert table.betti.shape == (6, 6, 3, 2)
    np.testing.assert_array_equal(table.valid, [True, True, False, True, False, True])
    np.testing.assert_array_equal(table.betti[0, 3], [[0, 3], [1, 2], [1, 0]])
    np.testing.assert_array_equal(table.betti[3, 0], table.betti[0, 3])  # symmetric
    assert (table.betti[1, 1] == -1).all() and (table.betti[0, 1] == -1).all()  # unknown
    v = table.values(0.15)
    assert np.isnan(v[1, 1]) and v[0, 0] == pytest.approx(0.15 * 2 - 0.85 * 2)


def test_other_settings_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "t.sqlite"
    _fill(path)
    with HashDB.open(path) as db:
        with pytest.raises(TableMismatchError, match="radii_m"):
            db.ensure_settings(TableSettings((0.002, 0.003), 0.0005, "global"))
        with pytest.raises(TableMismatchError, match="voxel_size_m"):
            db.ensure_settings(TableSettings(SETTINGS.radii_m, 0.001, "global"))
        with pytest.raises(TableMismatchError, match="registration_mode"):
            db.ensure_settings(TableSettings(SETTINGS.radii_m, 0.0005, "pairwise"))
        db.ensure_settings(SETTINGS)  # the same: fine


def test_views_with_another_content_key_are_refused_not_mixed(tmp_path: Path) -> None:
    path = tmp_path / "t.sqlite"
    _fill(path)
    stale = ObjectRecord("mug", "x" * 64, 6, (0, 1, 3, 5), 0.0005, "global")
    with HashDB.open(path) as db:
        with pytest.raises(TableMismatchError, match="content key"):
            db.ensure_object(stale)
        assert db.count("mug") == 4
        assert db.ensure_object(stale, replace_stale=True) is True
        assert db.count("mug") == 0 and db.objects()["mug"].content_key == "x" * 64


def test_one_writer_at_a_time_and_missing_tables(tmp_path: Path) -> None:
    path = tmp_path / "t.sqlite"
    with HashDB.open(path), pytest.raises(DataError, match="another process"):
        HashDB.open(path)
    with pytest.raises(DataError, match="does not exist"):
        load_tables(tmp_path / "none.sqlite")
    with pytest.raises(DataError, match="empty"):
        load_tables(path)
    _fill(path)
    with pytest.raises(DataError, match="no object"):
        load_tables(path, ["cup"])
    (tmp_path / "junk.sqlite").write_bytes(b"not a database at all" * 100)
    with pytest.raises(DataError):
        HashDB.open(tmp_path / "junk.sqlite")


def test_the_grid_round_trips_into_the_tables(tmp_path: Path) -> None:
    from recordings.rig import RigGeometry
    from trainer.actions import ActionGrid
    from trainer.hashtable.db import Entry, HashDB, TableSettings, load_tables

    grid = ActionGrid(3, 2, RigGeometry(crop_half_extent_m=0.09))
    rec = ObjectRecord("mug", "k" * 64, 6, (0, 1, 3, 5), 0.0005, "global", grid)
    db = HashDB.open(tmp_path / "t.sqlite")
    try:
        db.ensure_settings(TableSettings((0.002, 0.003), 0.0005, "global"))
        db.ensure_object(rec)
        db.add([Entry("mug", 0, 1, 10, (2, 1), (0, 0), 0.01)])
        assert db.objects()["mug"].grid == grid
    finally:
        db.close()
    table = load_tables(tmp_path / "t.sqlite")["mug"]
    assert table.grid == grid
    assert table.betti[1, 0, 0, 0] == 2
