"""The registered view store: each object's bucket views, registered into one object
frame, cached on disk and keyed by the recording's content.

Layout of a store directory::

    index.json                      format version and one entry per object
    <object>.<key12>.npz            the object's views (NumPy; not compressed: float32
                                    coordinates only shrink to ~92% with zlib, for 2-4 s)

Each object's views are the bucket representatives (``views_per_bucket = K``: the K
captures nearest to the bucket centre) after TUR: kinematic transform, registration
(``global`` mode by default, so that the union of any two views is a concatenation) and
the per-view filter (voxel, optional outliers). The entry's ``content_key`` hashes the
recorded content (every capture's ticks, status and cloud bytes, the rig) and the
settings; a build compares it with the recordings and rebuilds what changed.

A cheap file fingerprint (session ids, segment names, sizes, mtimes) is kept too: when
it is unchanged the recordings are not re-read (``verify_content=True`` re-reads them
anyway); when it changed, the content key decides.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hashlib
import json
import logging
import os
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from recordings.reader import find_sessions
from recordings.rig import RigGeometry
from trainer.actions import ActionGrid
from trainer.buckets import Coverage
from trainer.errors import ConfigError, DataError, StoreError
from trainer.ingest import IngestConfig, ViewIndex, ingest
from trainer.tur.config import TurConfig
from trainer.tur.multiview import (
    MultiviewReport,
    RejectedRegistration,
    ViewInput,
    ViewRegistration,
    register_to_anchor,
    register_views,
)
from trainer.tur.transform import apply
from trainer.tur.union import filter_cloud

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

    n_yaw: int = 20
    n_pitch: int = 10
    views_per_bucket: int = 1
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
class ViewStoreConfig:
    """Build (or refresh) the view store of some objects from recordings."""

    recordings: tuple[Path, ...]
    store_dir: Path | None = None  # None: default_store_dir(recordings)
    objects: tuple[str, ...] | None = None  # None: every object in the recordings
    settings: StoreSettings = field(default_factory=StoreSettings)
    rebuild: bool = False  # rebuild even when the stored key is current
    verify_content: bool = False  # re-read the recordings even if their files look unchanged
    progress: bool = False

    def __post_init__(self) -> None:
        if not self.recordings:
            raise ConfigError("no recordings directory given")

    @property
    def resolved_store_dir(self) -> Path:
        return self.store_dir if self.store_dir is not None else default_store_dir(self.recordings)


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
def _load_object(path: Path, e: StoreEntry) -> ObjectViews:
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            points = z["points"]
            offsets = z["offsets"]
            arrays = {
                k: z[k]
                for k in (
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
            }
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


def _atomic_write(path: Path, write: Any) -> None:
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


def _open_lock(store: Path) -> IO[str]:
    try:
        store.mkdir(parents=True, exist_ok=True)
        return (store / ".lock").open("a")
    except OSError as exc:
        raise StoreError(store, f"cannot write the view store {store}: "
                         f"{exc.strerror or exc} (give --store a writable directory)") from exc


@contextlib.contextmanager
def _locked(store: Path) -> Iterator[None]:
    with _open_lock(store) as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _read_index(store: Path) -> dict[str, Any]:
    index = store / INDEX_NAME
    if not index.is_file():
        return {"format_version": STORE_FORMAT_VERSION, "objects": {}}
    data: dict[str, Any] = json.loads(index.read_text())
    if int(data.get("format_version", -1)) != STORE_FORMAT_VERSION:
        log.warning("%s: other store format, starting afresh", index)
        return {"format_version": STORE_FORMAT_VERSION, "objects": {}}
    return data


def _write_index(store: Path, data: dict[str, Any]) -> None:
    _atomic_write(
        store / INDEX_NAME, lambda p: p.write_text(json.dumps(data, indent=1, sort_keys=True))
    )


# ----------------------------------------------------------------------------- build
@dataclass(frozen=True)
class ObjectBuild:
    """What a build did for one object."""

    object_name: str
    status: str  # "built" (new), "rebuilt" (content or settings changed), "current"
    content_key: str
    n_views: int
    coverage: Coverage
    registration: MultiviewReport
    n_skipped_captures: int = 0  # torn/duplicate captures the reader skipped
    duration_s: float = 0.0

    def summary(self) -> str:
        text = (
            f"{self.object_name}: {self.status}, {self.n_views} views, "
            f"{self.coverage.summary()}; {self.registration.summary()}"
        )
        if self.n_skipped_captures:
            text += f"; {self.n_skipped_captures} captures skipped by the reader"
        return text


@dataclass(frozen=True)
class BuildReport:
    store: ViewStore
    objects: tuple[ObjectBuild, ...]


def recording_fingerprint(session_dirs: Sequence[Path]) -> str:
    """sha256 of (session dir name, segment name, size, mtime) of every segment."""
    h = hashlib.sha256()
    for d in sorted(session_dirs, key=lambda p: p.name):
        for seg in sorted(d.glob("segment-*.mcap")):
            st = seg.stat()
            h.update(f"{d.name}/{seg.name}|{st.st_size}|{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def _sessions(recordings: Sequence[Path]) -> dict[str, list[Path]]:
    out: dict[str, list[Path]] = {}
    for root in recordings:
        if not Path(root).exists():
            raise DataError(f"recordings directory {root} does not exist")
        for ref in find_sessions(Path(root)):
            dirs = out.setdefault(ref.object_name, [])
            if ref.session_dir.resolve() not in dirs:
                dirs.append(ref.session_dir.resolve())
    return out


def _register_object(
    index: ViewIndex, settings: StoreSettings, progress: bool
) -> tuple[list[tuple[int, int, ViewInput, ViewRegistration]], MultiviewReport]:
    """(action, rank, view, registration) of every kept view, and the report."""
    sel = index.selection(settings.views_per_bucket)
    clouds = index.kept_clouds

    def view(pos: int) -> ViewInput:
        r = index.records[pos]
        return ViewInput(pos, clouds[pos], r.yaw_ticks, r.pitch_ticks, index.rig(r))

    reps = [view(sel.members[a][0]) for a in sel.actions]
    tur = settings.tur
    result = register_views(reps, tur.registration, tur.multiview, progress=progress)
    regs = result.by_key()
    out = [(a, 0, v, regs[v.key]) for a, v in zip(sel.actions, reps, strict=True)]
    n_extra = 0
    rejected: list[RejectedRegistration] = []
    for a, rep in zip(sel.actions, reps, strict=True):
        for rank, pos in enumerate(sel.members[a][1:], 1):
            extra = view(pos)
            reg = register_to_anchor(extra, rep, regs[rep.key], tur.registration)
            n_extra += 1
            if reg.fallback:
                rejected.append(RejectedRegistration(extra.key, rep.key, reg.reason))
            out.append((a, rank, extra, reg))
    report = result.report
    if n_extra:  # extra views: one registration each, onto their bucket's representative
        report = dataclasses.replace(
            report,
            n_views=report.n_views + n_extra,
            n_registrations=report.n_registrations + n_extra,
            n_rejected=report.n_rejected + len(rejected),
            fallback_keys=report.fallback_keys + tuple(r.source_key for r in rejected),
            rejected=report.rejected + tuple(rejected),
        )
    return out, report


def _save_object(
    store: Path,
    *,
    name: str,
    key: str,
    index: ViewIndex,
    settings: StoreSettings,
    views: list[tuple[int, int, ViewInput, ViewRegistration]],
    report: MultiviewReport,
) -> tuple[str, int]:
    filtered = [
        filter_cloud(apply(reg.transform, v.points_camera_m), settings.tur.union)
        for _, _, v, reg in views
    ]
    offsets = np.zeros(len(views) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(c) for c in filtered])
    recs = [index.records[v.key] for _, _, v, _ in views]
    meta = {
        "format_version": STORE_FORMAT_VERSION,
        "object_name": name,
        "content_key": key,
        "rig": index.grid.rig.to_json(),
        "settings": settings.to_dict(),
        "registration": report.to_dict(),
    }
    arrays: dict[str, NDArray[Any]] = {
        "meta": np.array(json.dumps(meta)),
        "points": (np.concatenate(filtered) if filtered else np.zeros((0, 3))).astype(np.float32),
        "offsets": offsets,
        "actions": np.array([a for a, _, _, _ in views], dtype=np.int32),
        "ranks": np.array([k for _, k, _, _ in views], dtype=np.int32),
        "session_ids": np.array([r.session_id for r in recs], dtype=str),
        "capture_indices": np.array([r.capture_index for r in recs], dtype=np.int64),
        "yaw_ticks": np.array([r.yaw_ticks for r in recs], dtype=np.int32),
        "pitch_ticks": np.array([r.pitch_ticks for r in recs], dtype=np.int32),
        "kinematic": np.array([g.kinematic for *_, g in views]).reshape(-1, 4, 4),
        "corrections": np.array([g.correction for *_, g in views]).reshape(-1, 4, 4),
        "fallback": np.array([g.fallback for *_, g in views], dtype=bool),
        "fitness": np.array([g.fitness for *_, g in views], dtype=np.float64),
        "rmse_m": np.array([g.rmse_m for *_, g in views], dtype=np.float64),
    }
    file = f"{name}.{key[:12]}.npz"

    def write(tmp: Path) -> None:
        with tmp.open("wb") as f:
            np.savez(f, allow_pickle=False, **arrays)

    _atomic_write(store / file, write)
    return file, len(views)


def build_views(cfg: ViewStoreConfig) -> BuildReport:
    """Bring the store up to date for the configured objects; report what was done."""
    store = cfg.resolved_store_dir
    sessions = _sessions(cfg.recordings)
    if not sessions:
        dirs = ", ".join(map(str, cfg.recordings)) or "(none given)"
        raise DataError(
            f"no recordings under {dirs} (expected DIR/<object>/<session>/segment-*.mcap)"
        )
    names = list(cfg.objects) if cfg.objects is not None else sorted(sessions)
    missing = [n for n in names if n not in sessions]
    if missing:
        raise DataError(
            f"no recordings of object(s) {', '.join(map(repr, missing))} under "
            f"{', '.join(map(str, cfg.recordings))} "
            f"(objects found: {', '.join(sorted(sessions)) or 'none'})"
        )
    s = cfg.settings
    builds: list[ObjectBuild] = []
    with _locked(store):
        data = _read_index(store)
        for name in names:
            t0 = time.perf_counter()
            old = data["objects"].get(name)
            old_entry = StoreEntry.from_dict(name, old) if old else None
            fp = recording_fingerprint(sessions[name])
            if (
                old_entry is not None
                and not cfg.rebuild
                and not cfg.verify_content
                and old_entry.fingerprint == fp
                and old_entry.settings == s
                and (store / old_entry.file).is_file()
            ):
                builds.append(
                    ObjectBuild(
                        name,
                        "current",
                        old_entry.content_key,
                        old_entry.n_views,
                        old_entry.coverage,
                        old_entry.registration,
                    )
                )
                continue
            index = ingest(
                cfg.recordings,
                [name],
                IngestConfig(
                    n_yaw=s.n_yaw,
                    n_pitch=s.n_pitch,
                    keep_per_bucket=s.views_per_bucket,
                    min_points=s.min_points,
                    progress=cfg.progress,
                ),
            )[name]
            key = content_key(index.content_hash, s)
            if (
                old_entry is not None
                and not cfg.rebuild
                and old_entry.content_key == key
                and (store / old_entry.file).is_file()
            ):
                data["objects"][name] = {**old, "fingerprint": fp}
                _write_index(store, data)
                builds.append(
                    ObjectBuild(
                        name,
                        "current",
                        key,
                        old_entry.n_views,
                        old_entry.coverage,
                        old_entry.registration,
                        index.n_skipped,
                    )
                )
                continue
            views, report = _register_object(index, s, cfg.progress)
            file, n_views = _save_object(
                store, name=name, key=key, index=index, settings=s, views=views, report=report
            )
            entry = StoreEntry(
                name, file, key, fp, n_views, index.coverage, s, report, time.time_ns()
            )
            data["objects"][name] = entry.to_dict()
            _write_index(store, data)
            if old_entry is not None and old_entry.file != file:
                with contextlib.suppress(FileNotFoundError):
                    (store / old_entry.file).unlink()
            status = "built" if old_entry is None else "rebuilt"
            b = ObjectBuild(
                name,
                status,
                key,
                n_views,
                index.coverage,
                report,
                index.n_skipped,
                time.perf_counter() - t0,
            )
            log.info("view store: %s", b.summary())
            builds.append(b)
    return BuildReport(ViewStore.open(store), tuple(builds))


def build_view_store(cfg: ViewStoreConfig) -> ViewStore:
    """Build or refresh the view store (see :func:`build_views`) and open it."""
    return build_views(cfg).store


def check_current(cfg: ViewStoreConfig) -> dict[str, bool]:
    """Per object: does the store hold views of the recordings' current content and
    the configured settings? (Re-reads the recordings.)"""
    store = ViewStore.open(cfg.resolved_store_dir)
    names = list(cfg.objects) if cfg.objects is not None else store.objects
    s = cfg.settings
    out: dict[str, bool] = {}
    for name, index in ingest(
        cfg.recordings,
        names,
        IngestConfig(n_yaw=s.n_yaw, n_pitch=s.n_pitch, min_points=s.min_points),
    ).items():
        out[name] = store.is_current(name, content_key(index.content_hash, s))
    return out


__all__ = [
    "BuildReport",
    "ObjectBuild",
    "ObjectViews",
    "StaleViewStoreError",
    "StoreEntry",
    "StoreSettings",
    "ViewInfo",
    "ViewStore",
    "ViewStoreConfig",
    "build_view_store",
    "build_views",
    "check_current",
    "content_key",
    "default_store_dir",
    "recording_fingerprint",
]
