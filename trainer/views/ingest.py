"""Ingest: from recording directories to a view index per object.

One streaming pass over every session (``recordings.reader``): for each complete OK
capture, its read-back encoder ticks, angles, bucket of the action grid, point count
and cloud location (session, segment, capture index) go into a :class:`ViewIndex`.
Clouds are not kept (5,000 captures of 20k points would be 1.2 GB), except, with
``keep_per_bucket = K``, those of the K captures nearest to each bucket's centre seen so
far (a streaming top-K: at most K x 200 clouds in memory, and the result is exactly
:func:`trainer.views.buckets.select_representatives` on the whole index). Other clouds are
loaded later by :func:`load_clouds`.

What the reader skipped (torn or incomplete captures, captures whose CRC failed,
damaged segments, duplicates) is reported per session, never silently dropped. The
reader verifies every chunk's CRC (``validate_crcs``, on by default), and every OK capture
passes sanity limits before it is indexed (:func:`check_capture`: finite coordinates,
every point within the rig's recorded crop box, the point count its capture message
states); one that fails is skipped with a named reason and counted, so it never reaches
a bucket's representative or open3d. The index carries a content hash of
everything read (ticks, status and cloud bytes of every capture, the recorded rig), so
caches built from it (the view store) notice when a recording changes.

The grid is built from the rig recorded in the first session of each object
(``ActionGrid(n_yaw, n_pitch, rig)``); sessions whose axis conventions differ are refused
(their ticks would not bucket alike).
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from recordings.errors import RecordingError
from recordings.reader import SessionReader, find_sessions, open_session, read_file
from recordings.rig import RigGeometry
from recordings.types import Capture
from trainer.actions import ActionGrid
from trainer.errors import ConfigError, DataError
from trainer.views.buckets import (
    BucketSelection,
    Coverage,
    distance_to_centre_rad,
    select_representatives,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class IngestConfig:
    """How recordings are indexed."""

    n_yaw: int = 20
    n_pitch: int = 10
    keep_per_bucket: int = 0  # > 0: keep the clouds of the K nearest captures per bucket
    min_points: int = 1  # OK captures with fewer points are counted, not indexed
    validate_crcs: bool = True
    crop_margin_m: float = 1e-3  # tolerance of the crop-box check (float32 rounding)
    progress: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.crop_margin_m) and self.crop_margin_m >= 0):
            raise ConfigError(f"crop_margin_m must be a finite number >= 0, got "
                              f"{self.crop_margin_m}")
        if self.keep_per_bucket < 0:
            raise ConfigError(f"keep_per_bucket must be >= 0, got {self.keep_per_bucket}")
        if self.min_points < 0:
            raise ConfigError(f"min_points must be >= 0, got {self.min_points}")


@dataclass(frozen=True)
class CloudLocation:
    """Where a capture's cloud is stored."""

    session_dir: Path
    segment: Path | None  # None: unknown (the session's pass did not finish cleanly)
    capture_index: int


@dataclass(frozen=True)
class ViewRecord:
    """One indexed capture (complete, status OK, enough points)."""

    position: int  # index into ViewIndex.records
    session: int  # index into ViewIndex.sessions
    session_id: str
    capture_index: int
    yaw_ticks: int  # read back after the move
    pitch_ticks: int
    yaw_rad: float  # axis angles (recorded convention)
    pitch_rad: float
    action: int | None  # bucket; None when the pitch is outside the grid's limits
    distance_rad: float  # angular distance to the bucket centre (nan when action is None)
    n_points: int
    location: CloudLocation


@dataclass(frozen=True)
class DamagedCapture:
    """An OK capture that failed the sanity limits (skipped, never indexed)."""

    session_dir: Path
    capture_index: int
    reason: str  # "non_finite", "outside_crop" or "point_count"
    detail: str

    def describe(self) -> str:
        return f"capture {self.capture_index} damaged ({self.reason}): {self.detail}"


DAMAGE_NON_FINITE = "non_finite"
DAMAGE_OUTSIDE_CROP = "outside_crop"


def check_capture(points_m: NDArray[np.floating], rig: RigGeometry,
                  margin_m: float = 1e-3) -> tuple[str, str] | None:
    """(reason, detail) if a cloud cannot be what the rig recorded, else None.

    The daemon keeps only points with every coordinate within ``crop_half_extent_m`` of
    the object centre (camera frame); a finite cloud outside that box (plus
    ``margin_m``) is damage, as is any NaN or infinity.
    """
    pts = np.asarray(points_m)
    if pts.size == 0:
        return None
    finite = np.isfinite(pts).all(axis=1)
    if not finite.all():
        n = int((~finite).sum())
        return DAMAGE_NON_FINITE, f"{n} of {len(pts)} points have non-finite coordinates"
    centre = rig.object_centre_camera_m()
    reach = float(np.abs(pts.astype(np.float64) - centre).max())
    limit = float(rig.crop_half_extent_m) + margin_m
    if reach > limit:
        return DAMAGE_OUTSIDE_CROP, (f"a point lies {reach:.4g} m from the object centre, "
                                     "outside the rig's crop box of "
                                     f"+-{rig.crop_half_extent_m:g} m")
    return None


@dataclass(frozen=True)
class SessionSummary:
    """What one session contributed, and what was skipped."""

    session_id: str
    session_dir: Path
    rig: RigGeometry
    n_captures: int  # complete captures read (OK and FAILED)
    n_ok: int  # complete OK captures that passed the sanity limits
    n_failed: int
    n_too_small: int  # OK captures with fewer than min_points points
    n_incomplete: int  # partial captures skipped by the reader (torn writes)
    n_duplicates: int  # later complete copies of an index, skipped
    damaged_segments: tuple[Path, ...] = ()
    skipped: tuple[str, ...] = ()  # human-readable details
    damaged: tuple[DamagedCapture, ...] = ()  # OK captures that failed the sanity limits

    @property
    def n_damaged(self) -> int:
        return len(self.damaged)

    @property
    def n_skipped(self) -> int:
        return self.n_incomplete + self.n_duplicates + self.n_damaged


@dataclass(frozen=True)
class ViewIndex:
    """Every indexed capture of one object, across its sessions."""

    object_name: str
    grid: ActionGrid
    records: tuple[ViewRecord, ...]
    sessions: tuple[SessionSummary, ...]
    content_hash: str
    # camera-frame clouds kept during the pass (keep_per_bucket), by record position
    kept_clouds: Mapping[int, NDArray[np.float32]] = field(default_factory=dict, compare=False)

    def rig(self, record: ViewRecord) -> RigGeometry:
        """The rig recorded in the session of ``record``."""
        return self.sessions[record.session].rig

    def selection(self, views_per_bucket: int = 1) -> BucketSelection:
        """Bucket representatives over the records (positions index ``records``)."""
        return select_representatives(
            self.grid,
            [r.yaw_ticks for r in self.records],
            [r.pitch_ticks for r in self.records],
            views_per_bucket,
        )

    @property
    def coverage(self) -> Coverage:
        counts = [0] * self.grid.n_actions
        out = 0
        for r in self.records:
            if r.action is None:
                out += 1
            else:
                counts[r.action] += 1
        return Coverage(self.grid.n_actions, tuple(counts), out)

    @property
    def n_skipped(self) -> int:
        return sum(s.n_skipped for s in self.sessions)

    def summary(self) -> str:
        failed = sum(s.n_failed for s in self.sessions)
        text = (
            f"{self.object_name}: {len(self.records)} views from {len(self.sessions)} "
            f"session(s); {self.coverage.summary()}"
        )
        if failed:
            text += f"; {failed} failed poses"
        if self.n_skipped:
            text += f"; {self.n_skipped} captures skipped (torn, damaged or duplicate)"
        return text


# ----------------------------------------------------------------------------- helpers
def _hash_capture(h: hashlib._Hash, c: Capture) -> None:
    h.update(f"{c.index}|{c.status.value}|{c.yaw_ticks}|{c.pitch_ticks}|".encode())
    pts = np.ascontiguousarray(c.points_m, dtype=np.float32)
    h.update(f"{pts.shape[0]}|".encode())
    h.update(pts.tobytes())


def _segment_of_each_yield(reader: SessionReader, n_yielded: int) -> list[Path] | None:
    """Segment of each capture yielded by a finished ``captures(dedupe=True)`` pass,
    from the pass's per-segment report; None if the counts do not add up."""
    report = reader.report
    if not report.complete:
        return None
    out: list[Path] = []
    for seg in report.segments:
        dropped = sum(1 for d in report.duplicates if d.skipped and d.path == seg.path)
        out.extend([seg.path] * (seg.captures - dropped))
    return out if len(out) == n_yielded else None


class _TopK:
    """The K best (distance, position) per bucket and their clouds."""

    def __init__(self, k: int) -> None:
        self.k = k
        self.best: dict[int, list[tuple[float, int]]] = {}
        self.clouds: dict[int, NDArray[np.float32]] = {}

    def offer(
        self, action: int, distance: float, position: int, points: NDArray[np.float32]
    ) -> None:
        entries = self.best.setdefault(action, [])
        key = (distance, position)
        if len(entries) >= self.k and key >= entries[-1]:
            return
        entries.append(key)
        entries.sort()
        self.clouds[position] = np.array(points, dtype=np.float32, copy=True)
        while len(entries) > self.k:
            _, evicted = entries.pop()
            self.clouds.pop(evicted, None)


@dataclass
class _ObjectState:
    name: str
    grid: ActionGrid
    hasher: hashlib._Hash
    topk: _TopK | None
    records: list[ViewRecord] = field(default_factory=list)
    sessions: list[SessionSummary] = field(default_factory=list)


def _same_axes(a: RigGeometry, b: RigGeometry) -> bool:
    return a.yaw == b.yaw and a.pitch == b.pitch


def _ingest_session(state: _ObjectState, session_dir: Path, cfg: IngestConfig, bar: object) -> None:
    reader = open_session(session_dir, validate_crcs=cfg.validate_crcs)
    meta = reader.meta
    rig = meta.rig
    if not _same_axes(rig, state.grid.rig):
        raise DataError(
            f"{session_dir}: the recorded axis conventions ({rig.yaw}, {rig.pitch}) differ "
            f"from the first session of {state.name!r} ({state.grid.rig.yaw}, "
            f"{state.grid.rig.pitch}); bucket them separately"
        )
    session_no = len(state.sessions)
    state.hasher.update(f"session|{meta.session_id}|{rig.to_json()}|".encode())
    first = len(state.records)
    n_captures = n_failed = n_small = 0
    # Yield number of each indexed capture (only the number: keeping the Capture would keep
    # its cloud alive for the whole session).
    pending: list[int] = []
    errors: list[str] = []
    damaged: list[DamagedCapture] = []
    try:
        for n_captures, c in enumerate(reader.captures(load_depth=False, dedupe=True), 1):
            _hash_capture(state.hasher, c)
            update = getattr(bar, "update", None)
            if update is not None:
                update(1)
            if not c.ok:
                n_failed += 1
                continue
            bad = check_capture(c.points_m, rig, cfg.crop_margin_m)
            if bad is not None:
                damaged.append(DamagedCapture(session_dir, c.index, *bad))
                log.warning("%s: %s", session_dir, damaged[-1].describe())
                continue
            if len(c.points_m) < max(cfg.min_points, 1):
                n_small += 1
                continue
            position = len(state.records)
            action = state.grid.bucket_of(c.yaw_ticks, c.pitch_ticks)
            dist = (
                distance_to_centre_rad(state.grid, action, c.yaw_ticks, c.pitch_ticks)
                if action is not None
                else math.nan
            )
            record = ViewRecord(
                position=position,
                session=session_no,
                session_id=meta.session_id,
                capture_index=c.index,
                yaw_ticks=int(c.yaw_ticks),
                pitch_ticks=int(c.pitch_ticks),
                yaw_rad=state.grid.yaw_axis.angle_rad(c.yaw_ticks),
                pitch_rad=state.grid.pitch_axis.angle_rad(c.pitch_ticks),
                action=action,
                distance_rad=dist,
                n_points=len(c.points_m),
                location=CloudLocation(session_dir, None, c.index),
            )
            state.records.append(record)
            pending.append(n_captures - 1)
            if state.topk is not None and action is not None:
                state.topk.offer(action, dist, position, c.points_m)
    except RecordingError as exc:
        errors.append(f"reading stopped early: {exc}")
        log.warning("%s: reading stopped early: %s", session_dir, exc)

    segments = _segment_of_each_yield(reader, n_captures) if not errors else None
    if segments is not None:
        for k, pos in zip(pending, range(first, len(state.records)), strict=True):
            r = state.records[pos]
            state.records[pos] = dataclasses.replace(
                r, location=CloudLocation(session_dir, segments[k], r.capture_index)
            )
    report = reader.report if not errors else None  # final: the pass ran to the end
    skipped = list(errors) + [d.describe() for d in damaged]
    n_incomplete = n_dup = 0
    damaged_segs: tuple[Path, ...] = ()
    if report is not None:
        for inc in report.incomplete_captures:
            n_incomplete += 1
            skipped.append(
                f"{inc.path.name}: incomplete capture "
                f"{inc.index if inc.index is not None else '?'} ({inc.reason})"
            )
        for d in report.duplicates:
            if d.skipped:
                n_dup += 1
                skipped.append(
                    f"{d.path.name}: duplicate of capture {d.index} (first in {d.first_path.name})"
                )
        for seg in report.segments:
            for u in seg.undecodable:
                skipped.append(f"{u.path.name}: capture {u.index} undecodable ({u.reason})")
                n_incomplete += 1
        damaged_segs = tuple(report.damaged_segments)
        skipped.extend(d.describe() for d in report.damage)
    summary = SessionSummary(
        session_id=meta.session_id,
        session_dir=session_dir,
        rig=rig,
        n_captures=n_captures,
        n_ok=n_captures - n_failed - len(damaged),
        n_failed=n_failed,
        n_too_small=n_small,
        n_incomplete=n_incomplete,
        n_duplicates=n_dup,
        damaged_segments=damaged_segs,
        skipped=tuple(skipped),
        damaged=tuple(damaged),
    )
    if summary.n_skipped or errors:
        log.warning(
            "%s: skipped %d captures: %s", session_dir, summary.n_skipped, "; ".join(skipped[:5])
        )
    state.sessions.append(summary)


def _sessions_by_object(roots: Sequence[Path]) -> dict[str, list[tuple[str, Path]]]:
    found: dict[str, dict[str, Path]] = {}
    for root in map(Path, roots):
        if not root.exists():
            raise DataError(f"recordings directory {root} does not exist")
        for ref in find_sessions(root):
            sessions = found.setdefault(ref.object_name, {})
            here = ref.session_dir.resolve()
            other = sessions.get(ref.session_id)
            if other is not None and other != here:
                raise DataError(
                    f"session {ref.session_id!r} of {ref.object_name!r} is in two places: "
                    f"{other} and {here}; pass only one of them"
                )
            sessions[ref.session_id] = here
    return {obj: sorted(s.items()) for obj, s in sorted(found.items())}


# ----------------------------------------------------------------------------- API
def ingest(
    roots: Sequence[Path], objects: Sequence[str] | None = None, cfg: IngestConfig | None = None
) -> dict[str, ViewIndex]:
    """Index every session of the given objects (all objects when None) under ``roots``.

    Raises :class:`DataError` naming a requested object that has no session.
    """
    from tqdm import tqdm

    cfg = cfg or IngestConfig()
    by_object = _sessions_by_object([Path(r) for r in roots])
    if objects is not None:
        missing = [o for o in objects if o not in by_object]
        if missing:
            have = ", ".join(by_object) or "none"
            raise DataError(
                f"no recordings of object(s) {', '.join(map(repr, missing))} under "
                f"{', '.join(map(str, roots))} (objects found: {have})"
            )
        by_object = {o: by_object[o] for o in dict.fromkeys(objects)}
    out: dict[str, ViewIndex] = {}
    # disable=None: the bar is drawn on a terminal only (logs stay free of redraws)
    bar_off = None if cfg.progress else True
    with tqdm(desc="ingest", unit="capture", disable=bar_off, leave=False) as bar:
        for name, sessions in by_object.items():
            first = open_session(sessions[0][1]).meta.rig
            grid = ActionGrid(n_yaw=cfg.n_yaw, n_pitch=cfg.n_pitch, rig=first)
            hasher = hashlib.sha256(f"object|{name}|".encode())
            topk = _TopK(cfg.keep_per_bucket) if cfg.keep_per_bucket else None
            state = _ObjectState(name, grid, hasher, topk)
            for _sid, sdir in sessions:
                _ingest_session(state, sdir, cfg, bar)
            index = ViewIndex(
                object_name=name,
                grid=grid,
                records=tuple(state.records),
                sessions=tuple(state.sessions),
                content_hash=hasher.hexdigest(),
                kept_clouds=dict(topk.clouds) if topk is not None else {},
            )
            log.info("%s", index.summary())
            out[name] = index
    return out


def _check(record: ViewRecord, c: Capture) -> None:
    if (c.yaw_ticks, c.pitch_ticks, len(c.points_m)) != (
        record.yaw_ticks,
        record.pitch_ticks,
        record.n_points,
    ):
        raise DataError(
            f"{record.location.session_dir}: capture {record.capture_index} changed since it "
            f"was indexed (re-run the ingest)"
        )


def _iter_session(
    records: list[ViewRecord], session_dir: Path
) -> Iterator[tuple[ViewRecord, NDArray[np.float32]]]:
    wanted = {r.capture_index: r for r in records}
    segments = [r.location.segment for r in records]
    if all(s is not None for s in segments):
        for seg in dict.fromkeys(s for s in segments if s is not None):
            here = {r.capture_index: r for r in records if r.location.segment == seg}
            for c in read_file(seg):
                r = here.pop(c.index, None)
                if r is not None:
                    _check(r, c)
                    yield r, c.points_m
                if not here:
                    break
            if here:
                raise DataError(f"{seg}: captures {sorted(here)} are gone since the ingest")
        return
    for c in open_session(session_dir).captures(dedupe=True):
        r = wanted.pop(c.index, None)
        if r is not None:
            _check(r, c)
            yield r, c.points_m
        if not wanted:
            return
    if wanted:
        raise DataError(f"{session_dir}: captures {sorted(wanted)} are gone since the ingest")


def load_clouds(index: ViewIndex, positions: Sequence[int]) -> dict[int, NDArray[np.float32]]:
    """Camera-frame clouds of the given record positions (from ``kept_clouds`` when there,
    else read from their segments, one session at a time)."""
    out: dict[int, NDArray[np.float32]] = {}
    todo: dict[Path, list[ViewRecord]] = {}
    for p in positions:
        if p in index.kept_clouds:
            out[p] = index.kept_clouds[p]
        else:
            r = index.records[p]
            todo.setdefault(r.location.session_dir, []).append(r)
    for session_dir, records in todo.items():
        for r, pts in _iter_session(records, session_dir):
            out[r.position] = pts
    return out
