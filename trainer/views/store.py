"""The registered view store's format: read it, and write one object's entry.

Each object's bucket views, registered into one object frame, cached on disk and keyed
by the recording's content. The layout, the arrays of an object file and the rules of
the content key are specified in ``trainer/views/FORMAT.md``; :mod:`trainer.views.build`
makes the entries (ingest, TUR, filter) and is the only writer.

Layout of a store directory::

    index.json                      format version and one entry per object
    <object>.<key12>.npz            the object's views
    .lock                           flock of writers (one build at a time)
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from recordings.locking import FileLock, LockError
from recordings.rig import RigGeometry
from trainer.actions import ActionGrid
from trainer.errors import ConfigError, DataError, StoreError
from trainer.tur.config import TurConfig
from trainer.tur.multiview import MultiviewReport
from trainer.views import defaults
from trainer.views.buckets import Coverage

log = logging.getLogger(__name__)

STORE_FORMAT_VERSION = 1
INDEX_NAME = "index.json"
DEFAULT_STORE_NAME = ".viewstore"


class StaleViewStoreError(DataError):
    """The stored views were built from other recordings or settings."""


def default_store_dir(recordings: Sequence[Path]) -> Path:
    """``<first recordings dir>/.viewstore``."""
    if not recordings:
        raise ConfigError("no recordings directory given")
    return Path(recordings[0]) / DEFAULT_STORE_NAME


@dataclass(frozen=True)
class StoreSettings:
    """The settings a store entry was built with (part of its content key)."""

    n_yaw: int = defaults.N_YAW
    n_pitch: int = defaults.N_PITCH
    views_per_bucket: int = defaults.VIEWS_PER_BUCKET
    min_points: int = 1
    tur: TurConfig = field(default_factory=TurConfig)

    def __post_init__(self) -> None:
        if self.views_per_bucket < 1:
            raise ConfigError(f"views_per_bucket must be >= 1, got {self.views_per_bucket}")

    @property
    def voxel_size_m(self) -> float | None:
        return self.tur.union.voxel_size_m

    @property
    def registration_mode(self) -> str:
        return self.tur.multiview.mode

    def to_dict(self) -> dict[str, Any]:
        return {
            "n_yaw": self.n_yaw,
            "n_pitch": self.n_pitch,
            "views_per_bucket": self.views_per_bucket,
            "min_points": self.min_points,
            "tur": self.tur.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> StoreSettings:
        return cls(
            n_yaw=int(d["n_yaw"]),
            n_pitch=int(d["n_pitch"]),
            views_per_bucket=int(d["views_per_bucket"]),
            min_points=int(d.get("min_points", 1)),
            tur=TurConfig.from_dict(d["tur"]),
        )


def content_key(recording_hash: str, settings: StoreSettings) -> str:
    """The key of an object's stored views: recorded content + settings + format."""
    text = json.dumps(
        {
            "format": STORE_FORMAT_VERSION,
            "recording": recording_hash,
            "settings": settings.to_dict(),
        },
        sort_keys=True,
        separators=(",", ":"),
    )
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class ViewInfo:
    """One stored view: where it came from and how it was placed."""

    action: int
    rank: int  # 0: the bucket's representative; k: its k-th extra view
    session_id: str
    capture_index: int
    yaw_ticks: int
    pitch_ticks: int
    kinematic: NDArray[np.float64]  # camera -> object, from the rig and the ticks
    correction: NDArray[np.float64]  # registration correction (object frame)
    fallback: bool  # the registration failed its check: kinematic transform used
    fitness: float
    rmse_m: float
    n_points: int  # after the per-view filter

    @property
    def transform(self) -> NDArray[np.float64]:
        return np.asarray(self.correction @ self.kinematic)


@dataclass(frozen=True)
class ObjectViews:
    """The registered views of one object, one (or K) per non-empty bucket.

    ``clouds[a]`` is the representative view of action ``a`` in the object frame
    (float32, metres, filtered per ``config``); the union of views a and b is
    ``np.concatenate([clouds[a], clouds[b]])``. Empty buckets have no entry and
    ``valid[a]`` is False (masked actions).
    """

    object_name: str
    content_key: str
    grid: ActionGrid
    clouds: dict[int, NDArray[np.float32]]
    capture_indices: dict[int, list[int]]  # capture index of each kept view, rank order
    config: StoreSettings
    coverage: Coverage
    extra_clouds: dict[int, list[NDArray[np.float32]]]  # ranks 1..K-1 (K > 1 only)
    info: dict[int, list[ViewInfo]]  # per action, rank order
    registration: MultiviewReport

    @property
    def valid(self) -> NDArray[np.bool_]:
        mask = np.zeros(self.grid.n_actions, dtype=bool)
        mask[list(self.clouds)] = True
        return mask

    @property
    def actions(self) -> tuple[int, ...]:
        return tuple(sorted(self.clouds))

    def views_of(self, action: int) -> list[NDArray[np.float32]]:
        """Every kept view of a bucket, the representative first."""
        if action not in self.clouds:
            raise DataError(f"{self.object_name}: bucket {action} has no view (empty bucket)")
        return [self.clouds[action], *self.extra_clouds.get(action, [])]

    def union(self, actions: Sequence[int]) -> NDArray[np.float32]:
        """Concatenation of the representatives of ``actions`` (raises on empty buckets)."""
        parts = [self.views_of(a)[0] for a in actions]
        return np.concatenate(parts) if parts else np.zeros((0, 3), np.float32)

    @property
    def n_fallback(self) -> int:
        return sum(1 for views in self.info.values() for v in views if v.fallback)


@dataclass(frozen=True)
class StoreEntry:
    """An object's entry in ``index.json`` (no clouds loaded)."""

    object_name: str
    file: str
    content_key: str
    fingerprint: str
    n_views: int
    coverage: Coverage
    settings: StoreSettings
    registration: MultiviewReport
    built_ns: int

    def to_dict(self) -> dict[str, Any]:
        return {
            "file": self.file,
            "content_key": self.content_key,
            "fingerprint": self.fingerprint,
            "n_views": self.n_views,
            "coverage": self.coverage.to_dict(),
            "settings": self.settings.to_dict(),
            "registration": self.registration.to_dict(),
            "built_ns": self.built_ns,
        }

    @classmethod
    def from_dict(cls, name: str, d: dict[str, Any]) -> StoreEntry:
        return cls(
            object_name=name,
            file=str(d["file"]),
            content_key=str(d["content_key"]),
            fingerprint=str(d.get("fingerprint", "")),
            n_views=int(d["n_views"]),
            coverage=Coverage.from_dict(d["coverage"]),
            settings=StoreSettings.from_dict(d["settings"]),
            registration=MultiviewReport.from_dict(d["registration"]),
            built_ns=int(d.get("built_ns", 0)),
        )


class ViewStore:
    """A view store directory (read side). Open with :meth:`open`."""

    def __init__(self, path: Path, entries: dict[str, StoreEntry]) -> None:
        self.path = path
        self.entries = entries

    @classmethod
    def open(cls, path: Path) -> ViewStore:
        path = Path(path)
        index = path / INDEX_NAME
        if not index.is_file():
            raise DataError(
                f"{path} is not a view store (no {INDEX_NAME}); build it with "
                f"`nbv-train views build`"
            )
        try:
            data = json.loads(index.read_text())
            if int(data.get("format_version", -1)) != STORE_FORMAT_VERSION:
                raise StaleViewStoreError(
                    f"{index}: store format {data.get('format_version')!r}, this trainer "
                    f"reads {STORE_FORMAT_VERSION}: rebuild the store"
                )
            entries = {
                name: StoreEntry.from_dict(name, e) for name, e in data.get("objects", {}).items()
            }
        except (ValueError, KeyError, TypeError) as exc:
            raise DataError(f"{index} is damaged: {exc!r}") from exc
        return cls(path, entries)

    @property
    def objects(self) -> list[str]:
        return sorted(self.entries)

    def entry(self, object_name: str) -> StoreEntry:
        try:
            return self.entries[object_name]
        except KeyError:
            raise DataError(
                f"view store {self.path} has no object {object_name!r} "
                f"(it has: {', '.join(self.objects) or 'none'})"
            ) from None

    def content_key(self, object_name: str) -> str:
        return self.entry(object_name).content_key

    def is_current(self, object_name: str, key: str) -> bool:
        return object_name in self.entries and self.entries[object_name].content_key == key

    def views(self, object_name: str, expect_content_key: str | None = None) -> ObjectViews:
        """Load an object's registered views; with ``expect_content_key``, raise
        :class:`StaleViewStoreError` if the store holds views of other content."""
        e = self.entry(object_name)
        if expect_content_key is not None and e.content_key != expect_content_key:
            raise StaleViewStoreError(
                f"view store {self.path}: {object_name!r} was built from other recordings "
                f"or settings (key {e.content_key[:12]}, expected {expect_content_key[:12]}); "
                f"rebuild it"
            )
        return _load_object(self.path / e.file, e)


# ----------------------------------------------------------------------------- files
_VIEW_ARRAYS = (
    "actions",
    "ranks",
    "session_ids",
    "capture_indices",
    "yaw_ticks",
    "pitch_ticks",
    "kinematic",
    "corrections",
    "fallback",
    "fitness",
    "rmse_m",
)


def _load_object(path: Path, e: StoreEntry) -> ObjectViews:
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            points = z["points"]
            offsets = z["offsets"]
            arrays = {k: z[k] for k in _VIEW_ARRAYS}
    except (OSError, ValueError, KeyError) as exc:
        raise DataError(f"view store file {path} is missing or damaged: {exc!r}") from exc
    if meta.get("content_key") != e.content_key:
        raise StaleViewStoreError(f"{path} does not match its index entry: rebuild the store")
    grid = ActionGrid(
        n_yaw=e.settings.n_yaw, n_pitch=e.settings.n_pitch, rig=RigGeometry.from_json(meta["rig"])
    )
    clouds: dict[int, NDArray[np.float32]] = {}
    extra: dict[int, list[NDArray[np.float32]]] = {}
    captures: dict[int, list[int]] = {}
    info: dict[int, list[ViewInfo]] = {}
    order = np.lexsort((arrays["ranks"], arrays["actions"]))
    for i in order:
        a, rank = int(arrays["actions"][i]), int(arrays["ranks"][i])
        pts = points[offsets[i] : offsets[i + 1]]
        if rank == 0:
            clouds[a] = pts
        else:
            extra.setdefault(a, []).append(pts)
        captures.setdefault(a, []).append(int(arrays["capture_indices"][i]))
        info.setdefault(a, []).append(
            ViewInfo(
                action=a,
                rank=rank,
                session_id=str(arrays["session_ids"][i]),
                capture_index=int(arrays["capture_indices"][i]),
                yaw_ticks=int(arrays["yaw_ticks"][i]),
                pitch_ticks=int(arrays["pitch_ticks"][i]),
                kinematic=arrays["kinematic"][i],
                correction=arrays["corrections"][i],
                fallback=bool(arrays["fallback"][i]),
                fitness=float(arrays["fitness"][i]),
                rmse_m=float(arrays["rmse_m"][i]),
                n_points=len(pts),
            )
        )
    return ObjectViews(
        object_name=e.object_name,
        content_key=e.content_key,
        grid=grid,
        clouds=clouds,
        capture_indices=captures,
        config=e.settings,
        coverage=e.coverage,
        extra_clouds=extra,
        info=info,
        registration=e.registration,
    )


def atomic_write(path: Path, write: Any) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        tmp.replace(path)
    except OSError as exc:
        raise StoreError(path, f"cannot write {path} in the view store: "
                         f"{exc.strerror or exc}") from exc
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


@contextlib.contextmanager
def locked(store: Path) -> Iterator[None]:
    """Hold the store's writer lock (``.lock``; blocking: one build at a time).
    :class:`StoreError` naming the store when it cannot be created or locked."""
    lock = FileLock(store / ".lock", f"the view store {store}", blocking=True)
    try:
        lock.acquire()
    except LockError as exc:
        why = exc.__cause__.strerror if isinstance(exc.__cause__, OSError) else None
        raise StoreError(store, f"cannot write the view store {store}: {why or exc} "
                                "(give --store a writable directory)") from exc
    try:
        yield
    finally:
        lock.release()


def read_index(store: Path) -> dict[str, Any]:
    index = store / INDEX_NAME
    if not index.is_file():
        return {"format_version": STORE_FORMAT_VERSION, "objects": {}}
    data: dict[str, Any] = json.loads(index.read_text())
    if int(data.get("format_version", -1)) != STORE_FORMAT_VERSION:
        log.warning("%s: other store format, starting afresh", index)
        return {"format_version": STORE_FORMAT_VERSION, "objects": {}}
    return data


def write_index(store: Path, data: dict[str, Any]) -> None:
    atomic_write(
        store / INDEX_NAME, lambda p: p.write_text(json.dumps(data, indent=1, sort_keys=True))
    )




def object_file_name(object_name: str, key: str) -> str:
    return f"{object_name}.{key[:12]}.npz"


def write_object(
    store: Path,
    *,
    object_name: str,
    key: str,
    rig: RigGeometry,
    settings: StoreSettings,
    registration: MultiviewReport,
    views: Sequence[tuple[ViewInfo, NDArray[np.floating]]],
) -> str:
    """Write one object's views (each its info and its filtered object-frame cloud) to
    ``store`` atomically; returns the file name (the index entry is the caller's)."""
    offsets = np.zeros(len(views) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(c) for _, c in views])
    infos = [v for v, _ in views]
    meta = {
        "format_version": STORE_FORMAT_VERSION,
        "object_name": object_name,
        "content_key": key,
        "rig": rig.to_json(),
        "settings": settings.to_dict(),
        "registration": registration.to_dict(),
    }
    clouds = [c for _, c in views]
    arrays: dict[str, NDArray[Any]] = {
        "meta": np.array(json.dumps(meta)),
        "points": (np.concatenate(clouds) if clouds else np.zeros((0, 3))).astype(np.float32),
        "offsets": offsets,
        "actions": np.array([v.action for v in infos], dtype=np.int32),
        "ranks": np.array([v.rank for v in infos], dtype=np.int32),
        "session_ids": np.array([v.session_id for v in infos], dtype=str),
        "capture_indices": np.array([v.capture_index for v in infos], dtype=np.int64),
        "yaw_ticks": np.array([v.yaw_ticks for v in infos], dtype=np.int32),
        "pitch_ticks": np.array([v.pitch_ticks for v in infos], dtype=np.int32),
        "kinematic": np.array([v.kinematic for v in infos]).reshape(-1, 4, 4),
        "corrections": np.array([v.correction for v in infos]).reshape(-1, 4, 4),
        "fallback": np.array([v.fallback for v in infos], dtype=bool),
        "fitness": np.array([v.fitness for v in infos], dtype=np.float64),
        "rmse_m": np.array([v.rmse_m for v in infos], dtype=np.float64),
    }
    file = object_file_name(object_name, key)

    def write(tmp: Path) -> None:
        with tmp.open("wb") as f:
            np.savez(f, allow_pickle=False, **arrays)

    atomic_write(store / file, write)
    return file


__all__ = [
    "DEFAULT_STORE_NAME",
    "INDEX_NAME",
    "STORE_FORMAT_VERSION",
    "ObjectViews",
    "StaleViewStoreError",
    "StoreEntry",
    "StoreSettings",
    "ViewInfo",
    "ViewStore",
    "atomic_write",
    "content_key",
    "default_store_dir",
    "locked",
    "read_index",
    "write_index",
    "write_object",
]
