"""Build (or refresh) the registered view store from recordings.

For each object: ingest its recordings (:mod:`trainer.views.ingest`), choose the bucket
representatives (``views_per_bucket = K``: the K captures nearest to the bucket centre,
:mod:`trainer.views.buckets`), register them into one object frame with TUR
(:mod:`trainer.tur`: kinematic transform, then ``global`` registration by default, so
that the union of any two views is a concatenation; extra views onto their bucket's
representative), filter each view (voxel, optional outliers) and write the object's
entry (:mod:`trainer.views.store`, format in ``FORMAT.md``).

A build compares each object's content key (the recorded content: every capture's
ticks, status and cloud bytes, the rig; plus the settings) with the stored one and
rebuilds what changed. A cheap file fingerprint (session ids, segment names, sizes,
mtimes) is kept too: when it is unchanged the recordings are not re-read
(``verify_content=True`` re-reads them anyway); when it changed, the content key decides.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from recordings.reader import find_sessions
from trainer.errors import ConfigError, DataError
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
from trainer.views.buckets import Coverage
from trainer.views.ingest import IngestConfig, ViewIndex, ingest
from trainer.views.store import (
    StoreEntry,
    StoreSettings,
    ViewInfo,
    ViewStore,
    content_key,
    default_store_dir,
    locked,
    read_index,
    write_index,
    write_object,
)

log = logging.getLogger(__name__)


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
    rows = []
    for a, rank, v, reg in views:
        cloud = filter_cloud(apply(reg.transform, v.points_camera_m), settings.tur.union)
        r = index.records[v.key]
        info = ViewInfo(
            action=a, rank=rank, session_id=r.session_id, capture_index=r.capture_index,
            yaw_ticks=r.yaw_ticks, pitch_ticks=r.pitch_ticks, kinematic=reg.kinematic,
            correction=reg.correction, fallback=reg.fallback, fitness=reg.fitness,
            rmse_m=reg.rmse_m, n_points=len(cloud))
        rows.append((info, cloud))
    file = write_object(store, object_name=name, key=key, rig=index.grid.rig,
                        settings=settings, registration=report, views=rows)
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
    with locked(store):
        data = read_index(store)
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
                write_index(store, data)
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
            write_index(store, data)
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
    "ViewStoreConfig",
    "build_view_store",
    "build_views",
    "check_current",
    "recording_fingerprint",
]
