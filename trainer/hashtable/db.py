"""The persistent Betti hash table: one SQLite database (WAL) per dataset.

Schema::

    meta(key, value)            format version, radii, voxel size, registration mode
    objects(name, content_key, n_actions, actions, voxel_size_m, registration_mode)
    betti(object, a, b, n_points, beta0, beta1, compute_s)   key (object, a, b), a <= b

``beta0`` / ``beta1`` are JSON lists, one value per radius. A table is only ever filled
with entries of one configuration: opening it with other radii, voxel size or
registration mode, or an object whose view-store content key changed, is refused with
:class:`TableMismatchError` (never mixed). A SQLite file holding other tables (another
application's database) is refused before anything is written to it, and a damaged
file is a :class:`~trainer.errors.HashDbError` naming it wherever it is read.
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
from trainer.errors import DataError, HashDbError
from trainer.tables import ObjectTable

FORMAT_VERSION = 2  # 2: objects.grid (bucket counts and rig geometry)
TABLES = frozenset({"meta", "objects", "betti"})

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


@contextlib.contextmanager
def _reading(path: Path, what: str) -> Iterator[None]:
    """A damaged table (SQLite errors, malformed JSON in a row) -> :class:`HashDbError`."""
    try:
        yield
    except sqlite3.Error as exc:
        raise HashDbError(path, f"hash table {path} is damaged or not a hash table "
                          f"(reading {what}: {exc})") from exc
    except (ValueError, KeyError, TypeError, IndexError) as exc:
        raise HashDbError(path, f"hash table {path} holds a malformed {what} row "
                          f"({type(exc).__name__}: {exc})") from exc


def _foreign_tables(conn: sqlite3.Connection) -> set[str]:
    rows = conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'").fetchall()
    return {str(r[0]) for r in rows} - TABLES - {"sqlite_sequence", "sqlite_stat1"}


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
            try:
                ro = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
            except sqlite3.Error as exc:
                raise HashDbError(path, f"cannot open hash table {path}: {exc}") from exc
            try:
                _check_format(ro, path)
            except BaseException:
                ro.close()
                raise
            return cls(path, ro, None)
        path.parent.mkdir(parents=True, exist_ok=True)
        lock = (path.parent / (path.name + ".lock")).open("w")
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            lock.close()
            raise DataError(f"hash table {path} is being written by another process") from exc
        conn: sqlite3.Connection | None = None
        try:
            conn = sqlite3.connect(path)
            foreign = _foreign_tables(conn)  # reads the file before anything is written
            if foreign:
                raise HashDbError(
                    path, f"{path} is another application's SQLite database (it has tables "
                    f"{', '.join(sorted(foreign))}), not a hash table; refusing to add "
                    "tables to it: give --db a new file")
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=NORMAL")
            conn.executescript(_SCHEMA)
            conn.commit()
            _check_format(conn, path)
        except sqlite3.Error as exc:
            if conn is not None:
                conn.close()
            lock.close()
            raise HashDbError(path, f"{path} is not a readable hash table: {exc}") from exc
        except BaseException:
            if conn is not None:
                conn.close()
            lock.close()
            raise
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
        with _reading(self.path, "settings (meta)"):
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
        with _reading(self.path, "objects"):
            for row in self._conn.execute(
                "SELECT name, content_key, n_actions, actions, voxel_size_m, "
                "registration_mode, grid FROM objects"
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
        with _reading(self.path, "betti"):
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
        with _reading(self.path, "betti"):
            for o, a, b, n, b0, b1, s in self._conn.execute(sql + " ORDER BY object, a, b",
                                                             args):
                yield Entry(o, int(a), int(b), int(n), tuple(json.loads(b0)),
                            tuple(json.loads(b1)), s)

    def count(self, object_name: str | None = None) -> int:
        with _reading(self.path, "betti"):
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
        version = None if row is None else json.loads(row[0])
    except sqlite3.Error as exc:
        raise HashDbError(path, f"{path} is not a hash table: {exc}") from exc
    except ValueError as exc:
        raise HashDbError(path, f"{path}: malformed format_version in its meta table") from exc
    if row is not None and version != FORMAT_VERSION:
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
            with _reading(db_path, f"betti (object {name!r})"):
                betti = np.full((rec.n_actions, rec.n_actions, n_radii, 2), -1,
                                dtype=np.int32)
                for e in db.entries(name):
                    vals = np.stack([np.asarray(e.beta0), np.asarray(e.beta1)], axis=-1)
                    betti[e.a, e.b] = vals
                    betti[e.b, e.a] = vals
                valid = np.zeros(rec.n_actions, dtype=bool)
                valid[list(rec.actions)] = True
            out[name] = ObjectTable(name, settings.radii_m, betti, valid, grid=rec.grid)
        return out
