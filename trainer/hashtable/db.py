"""The persistent Betti hash table: one SQLite database (WAL) per dataset.

Schema::

    meta(key, value)            format version, radii, voxel size, registration mode
    objects(name, content_key, n_actions, actions, voxel_size_m, registration_mode)
    betti(object, a, b, n_points, beta0, beta1, compute_s)   key (object, a, b), a <= b

``beta0`` / ``beta1`` are JSON lists, one value per radius. A table is only ever filled
with entries of one configuration: opening it with other radii, voxel size or
registration mode, or an object whose view-store content key changed, is refused with
:class:`TableMismatchError` (never mixed).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import sqlite3
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np

from recordings.rig import RigGeometry
from trainer.actions import ActionGrid
from trainer.errors import DataError
from trainer.tables import ObjectTable

FORMAT_VERSION = 2  # 2: objects.grid (bucket counts and rig geometry)

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS objects (
    name TEXT PRIMARY KEY,
    content_key TEXT NOT NULL,
    n_actions INTEGER NOT NULL,
    actions TEXT NOT NULL,
    voxel_size_m REAL,
    registration_mode TEXT NOT NULL,
    added_ns INTEGER NOT NULL,
    grid TEXT
);
CREATE TABLE IF NOT EXISTS betti (
    object TEXT NOT NULL,
    a INTEGER NOT NULL,
    b INTEGER NOT NULL,
    n_points INTEGER NOT NULL,
    beta0 TEXT NOT NULL,
    beta1 TEXT NOT NULL,
    compute_s REAL NOT NULL,
    PRIMARY KEY (object, a, b),
    CHECK (a <= b)
) WITHOUT ROWID;
"""


class TableMismatchError(DataError):
    """The hash table was computed with other settings or other views."""


@dataclass(frozen=True)
class TableSettings:
    """What every entry of a table shares."""

    radii_m: tuple[float, ...]
    voxel_size_m: float | None
    registration_mode: str


@dataclass(frozen=True)
class ObjectRecord:
    """An object's row: which views its entries were computed from."""

    name: str
    content_key: str
    n_actions: int
    actions: tuple[int, ...]  # the valid (non-empty) buckets
    voxel_size_m: float | None
    registration_mode: str
    grid: ActionGrid | None = None  # the grid the views were bucketed on


def _grid_to_json(grid: ActionGrid | None) -> str | None:
    if grid is None:
        return None
    return json.dumps(
        {"n_yaw": grid.n_yaw, "n_pitch": grid.n_pitch, "rig": json.loads(grid.rig.to_json())}
    )


def _grid_from_json(text: str | None) -> ActionGrid | None:
    if text is None:
        return None
    d = json.loads(text)
    return ActionGrid(int(d["n_yaw"]), int(d["n_pitch"]), RigGeometry.from_dict(d["rig"]))


@dataclass(frozen=True)
class Entry:
    """The Betti numbers of the union of views a and b (a == b: the single view)."""

    object_name: str
    a: int
    b: int
    n_points: int
    beta0: tuple[int, ...]
    beta1: tuple[int, ...]
    compute_s: float


class HashDB:
    """An open hash table (one writer at a time: a lock file guards it)."""

    def __init__(self, path: Path, conn: sqlite3.Connection, lock: IO[str] | None) -> None:
        self.path = path
        self._conn = conn
        self._lock = lock

    # ------------------------------------------------------------------ lifecycle
    @classmethod
    def open(cls, path: Path, *, readonly: bool = False) -> HashDB:
        path = Path(path)
        if readonly:
            if not path.is_file():
                raise DataError(f"hash table {path} does not exist (fill it with nbv-train hash)")
            conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
            _check_format(conn, path)
            return cls(path, conn, None)
        path.parent.mkdir(parents=True, exist_ok=True)
        lock = (path.parent / (path.name + ".lock")).open("w")
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            lock.close()
            raise DataError(f"hash table {path} is being written by another process") from exc
        try:
            conn = sqlite3.connect(path)
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=NORMAL")
            conn.executescript(_SCHEMA)
            conn.commit()
            _check_format(conn, path)
        except sqlite3.DatabaseError as exc:
            lock.close()
            raise DataError(f"{path} is not a readable hash table: {exc}") from exc
        return cls(path, conn, lock)

    def close(self) -> None:
        self._conn.close()
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def __enter__(self) -> HashDB:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ settings
    def settings(self) -> TableSettings | None:
        meta = dict(self._conn.execute("SELECT key, value FROM meta").fetchall())
        if "radii_m" not in meta:
            return None
        return TableSettings(
            radii_m=tuple(float(r) for r in json.loads(meta["radii_m"])),
            voxel_size_m=json.loads(meta["voxel_size_m"]),
            registration_mode=str(json.loads(meta["registration_mode"])),
        )

    def ensure_settings(self, want: TableSettings) -> None:
        """Record the settings of a new table, or refuse a table made with others."""
        have = self.settings()
        if have is None:
            rows = {
                "format_version": json.dumps(FORMAT_VERSION),
                "radii_m": json.dumps(list(want.radii_m)),
                "voxel_size_m": json.dumps(want.voxel_size_m),
                "registration_mode": json.dumps(want.registration_mode),
                "created_ns": json.dumps(time.time_ns()),
            }
            with self._conn:
                self._conn.executemany("INSERT OR REPLACE INTO meta VALUES (?, ?)", rows.items())
            return
        diffs = [
            f"{name}: table {getattr(have, name)!r}, requested {getattr(want, name)!r}"
            for name in ("radii_m", "voxel_size_m", "registration_mode")
            if getattr(have, name) != getattr(want, name)
        ]
        if diffs:
            raise TableMismatchError(
                f"hash table {self.path} was computed with other settings ({'; '.join(diffs)}); "
                "refusing to mix them: use another --db"
            )

    # ------------------------------------------------------------------ objects
    def objects(self) -> dict[str, ObjectRecord]:
        out = {}
        for row in self._conn.execute(
            "SELECT name, content_key, n_actions, actions, voxel_size_m, registration_mode, "
            "grid FROM objects"
        ):
            out[row[0]] = ObjectRecord(
                row[0], row[1], int(row[2]), tuple(json.loads(row[3])), row[4], row[5],
                _grid_from_json(row[6]),
            )
        return out

    def ensure_object(self, rec: ObjectRecord, *, replace_stale: bool = False) -> bool:
        """Register an object; refuse (or with ``replace_stale``, drop and replace) one
        whose entries came from other views. Returns True if old entries were dropped."""
        old = self.objects().get(rec.name)
        if old == rec:
            return False
        if old is not None:
            what = (
                "other views (view-store content key "
                f"{old.content_key[:12]} in the table, {rec.content_key[:12]} now)"
                if old.content_key != rec.content_key
                else "another action grid"
            )
            if not replace_stale:
                raise TableMismatchError(
                    f"hash table {self.path}: object {rec.name!r} was computed from {what}; "
                    "refusing to mix them: use another --db or --replace-stale"
                )
        with self._conn:
            if old is not None:
                self._conn.execute("DELETE FROM betti WHERE object = ?", (rec.name,))
            self._conn.execute(
                "INSERT OR REPLACE INTO objects VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    rec.name,
                    rec.content_key,
                    rec.n_actions,
                    json.dumps(list(rec.actions)),
                    rec.voxel_size_m,
                    rec.registration_mode,
                    time.time_ns(),
                    _grid_to_json(rec.grid),
                ),
            )
        return old is not None

    # ------------------------------------------------------------------ entries
    def present(self, object_name: str) -> set[tuple[int, int]]:
        return {
            (int(a), int(b))
            for a, b in self._conn.execute(
                "SELECT a, b FROM betti WHERE object = ?", (object_name,)
            )
        }

    def add(self, entries: Iterable[Entry]) -> int:
        """Insert entries in one transaction (committed when this returns)."""
        rows = [
            (
                e.object_name,
                e.a,
                e.b,
                e.n_points,
                json.dumps(list(e.beta0)),
                json.dumps(list(e.beta1)),
                e.compute_s,
            )
            for e in entries
        ]
        with self._conn:
            self._conn.executemany("INSERT OR IGNORE INTO betti VALUES (?, ?, ?, ?, ?, ?, ?)", rows)
        return len(rows)

    def entries(self, object_name: str | None = None) -> Iterator[Entry]:
        sql = "SELECT object, a, b, n_points, beta0, beta1, compute_s FROM betti"
        args: tuple[str, ...] = ()
        if object_name is not None:
            sql += " WHERE object = ?"
            args = (object_name,)
        for o, a, b, n, b0, b1, s in self._conn.execute(sql + " ORDER BY object, a, b", args):
            yield Entry(o, int(a), int(b), int(n), tuple(json.loads(b0)), tuple(json.loads(b1)), s)

    def count(self, object_name: str | None = None) -> int:
        if object_name is None:
            return int(self._conn.execute("SELECT COUNT(*) FROM betti").fetchone()[0])
        return int(
            self._conn.execute(
                "SELECT COUNT(*) FROM betti WHERE object = ?", (object_name,)
            ).fetchone()[0]
        )


def _check_format(conn: sqlite3.Connection, path: Path) -> None:
    try:
        row = conn.execute("SELECT value FROM meta WHERE key = 'format_version'").fetchone()
    except sqlite3.DatabaseError as exc:
        raise DataError(f"{path} is not a hash table: {exc}") from exc
    if row is not None and json.loads(row[0]) != FORMAT_VERSION:
        raise TableMismatchError(
            f"hash table {path} has format {row[0]}, this trainer reads {FORMAT_VERSION}"
        )


def load_tables(db_path: Path, objects: Sequence[str] | None = None) -> dict[str, ObjectTable]:
    """The hash table as :class:`~trainer.tables.ObjectTable` per object (what the policy
    trains on): ``betti[a, b, r, k]`` symmetric, -1 where not (yet) computed."""
    with contextlib.closing(HashDB.open(db_path, readonly=True)) as db:
        settings = db.settings()
        if settings is None:
            raise DataError(f"hash table {db_path} is empty (no settings recorded)")
        records = db.objects()
        names = list(records) if objects is None else list(objects)
        missing = [n for n in names if n not in records]
        if missing:
            raise DataError(
                f"hash table {db_path} has no object(s) {', '.join(map(repr, missing))} "
                f"(it has: {', '.join(sorted(records)) or 'none'})"
            )
        n_radii = len(settings.radii_m)
        out: dict[str, ObjectTable] = {}
        for name in sorted(names):
            rec = records[name]
            betti = np.full((rec.n_actions, rec.n_actions, n_radii, 2), -1, dtype=np.int32)
            for e in db.entries(name):
                vals = np.stack([np.asarray(e.beta0), np.asarray(e.beta1)], axis=-1)
                betti[e.a, e.b] = vals
                betti[e.b, e.a] = vals
            valid = np.zeros(rec.n_actions, dtype=bool)
            valid[list(rec.actions)] = True
            out[name] = ObjectTable(name, settings.radii_m, betti, valid, grid=rec.grid)
        return out
