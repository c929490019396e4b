"""``import``: the original release's PCD files become standard recordings.

The paper's public release (Collander, Beksi, Huber, ICRA 2021) stores one directory per
object of ASCII PCD files named ``{yaw}_{pitch}.pcd``: the two motor positions in
encoder ticks, read back after the move, and the cropped cloud of that view in the
release's **rig frame** (the camera cloud turned by pi about Y and shifted by
(0.011, 0, 0.58) m, then cropped to a cube of +-0.1 m around the object centre). This
module writes each such directory as one session ``<out>/<object>/release`` of the
recording format (``recordings/FORMAT.md``): one OK capture per file, its pose in the
Capture and JointState messages, its cloud moved back into the camera frame (what
``/topo_nbv/cloud`` holds) as PointCloud2; the default :class:`RigGeometry` (the same
XL430 conventions as our own rig, so the trainer buckets both alike) and the release's
own conventions as ``extra`` metadata keys (:func:`release_extra`).

* **Bad files are reported and skipped**: a ``.pcd`` file whose name is not
  ``{yaw}_{pitch}.pcd`` or whose ticks are outside the rig's limits, a malformed PCD file
  (:mod:`recordings.pcd`), or a cloud outside the crop box (not in the release's frame)
  is listed in :attr:`ObjectImport.bad` with the reason; everything else is imported.
  A file holding no points is recorded as a FAILED capture (nothing silently dropped).
* **Resumable**: a rerun reads the session back, skips every pose already recorded
  completely (a file's pose is its identity) and appends only the missing ones with the
  next indices; a rerun with nothing missing writes nothing. A segment left without a
  footer by an interrupted import is rebuilt in place first (the original is kept as
  ``segment-NNNNN.mcap.torn``, as the capture daemon does).

Capture indices follow the files' modification times (the release wrote one file per
view as it captured), ties broken by pose; stamps are the modification times. The
release recorded no goal positions, move durations, depth frames or intrinsics: goals
equal the read-back ticks, durations are 0, and there is no depth topic.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from recordings.errors import InvalidCaptureError, RecordingError
from recordings.layout import is_valid_name, list_segments, session_dir, session_lock_path
from recordings.locking import FileLock, LockHeldError
from recordings.metadata import FORMAT_VERSION
from recordings.pcd import PcdError, read_pcd
from recordings.reader import open_session
from recordings.recover import torn_end
from recordings.rig import RigGeometry, transform_points
from recordings.segment import software_version
from recordings.types import Capture, CaptureStatus, SessionMeta
from recordings.writer import SessionWriter

log = logging.getLogger(__name__)

SESSION_ID = "release"
"""Session id of every imported session (a fixed name, so that a rerun finds it)."""

IMPORT_SOURCE = "original-release-pcd"
"""Value of the ``import_source`` extra key that marks an imported session."""

FRAMES = ("rig", "camera")
"""Frames the PCD files can be in: ``rig`` (the release's) or ``camera``."""

TICK_SLACK = 20
"""Read-back ticks may lie this far outside the motor limits (the release's move
tolerance) before a file name is refused."""

CROP_MARGIN_M = 1e-3
"""Tolerance of the crop-box check (the trainer's, for float32 rounding)."""

_NAME_RE = re.compile(r"^(-?\d+)_(-?\d+)\.pcd$", re.IGNORECASE)

# file outcomes passed to the ``on_file`` callback
IMPORTED = "imported"
EMPTY = "empty"  # recorded as FAILED
BAD = "bad"


class ReleaseImportError(RecordingError):
    """The import cannot start: no PCD files, an unusable object name, or a session
    directory that holds something else (the message names the path)."""


@dataclass(frozen=True)
class BadFile:
    """A file reported and skipped."""

    path: Path
    reason: str

    def describe(self) -> str:
        return f"{self.path}: {self.reason}"


@dataclass(frozen=True)
class PoseFile:
    """A release file whose name parses as ``{yaw}_{pitch}.pcd``."""

    path: Path
    yaw_ticks: int
    pitch_ticks: int
    mtime_ns: int


@dataclass(frozen=True)
class ObjectImport:
    """What importing one object directory did."""

    object_name: str
    source_dir: Path
    session_dir: Path
    imported: int  # captures written this run (OK and FAILED)
    empty: int  # of which FAILED because the file holds no points
    already: int  # pose files already recorded in the session (skipped)
    total_captures: int  # complete captures in the session after this run
    bad: tuple[BadFile, ...] = ()
    ignored: tuple[Path, ...] = ()  # files that are not .pcd (not looked at)
    repaired: tuple[Path, ...] = ()  # unfinished segments rebuilt before resuming

    @property
    def ok(self) -> bool:
        return not self.bad


@dataclass(frozen=True)
class ImportResult:
    """Every object of one import run."""

    source: Path
    out_root: Path
    objects: tuple[ObjectImport, ...] = field(default_factory=tuple)

    @property
    def bad(self) -> list[BadFile]:
        return [b for o in self.objects for b in o.bad]

    @property
    def imported(self) -> int:
        return sum(o.imported for o in self.objects)

    @property
    def ok(self) -> bool:
        return not self.bad


# --------------------------------------------------------------------------- metadata
def release_extra(frame: str, source_dir: Path) -> dict[str, str]:
    """The ``extra`` metadata of an imported session: provenance and the release's
    conventions (documented in ``recordings/FORMAT.md``)."""
    return {
        "rig": "hardware",
        "sim": "false",
        "import_source": IMPORT_SOURCE,
        "import_tool": f"nbv-rec import (topo-nbv {software_version()})",
        "import_source_dir": source_dir.name,
        "import_cloud_frame": frame,
        "schedule_generator": "mt19937-uniform (original release; seed not recorded)",
        "bucket_grid": "20x10",
        "release_pose_source": "file name {yaw}_{pitch}.pcd: motor positions in ticks read "
                               "back after the move",
        "release_tick_to_angle": "angle = tick * 2*pi / 4095 - pi (both axes)",
        "release_rotation": "pitch about X by +angle(pitch) first, then yaw about Y by "
                            "-angle(yaw)",
        "release_camera_to_rig": "rotation pi about Y, translation (0.011, 0.0, 0.58) m",
        "release_crop_half_extent_m": "0.1",
        "release_tur_centring": "each cloud translated by minus its centroid in x and y "
                                "(not z) before rotating",
        "release_goal_ticks": "not recorded: goal_*_ticks = the read-back ticks",
        "release_stamps": "file modification times",
    }


def object_name_for(directory: Path) -> str:
    """The object name of a release directory: its name, with characters outside
    ``[A-Za-z0-9._-]`` replaced by ``_``."""
    name = re.sub(r"[^A-Za-z0-9._-]", "_", directory.name).lstrip("._-")
    if not is_valid_name(name):
        raise ReleaseImportError(f"{directory}: no usable object name can be made from the "
                                 "directory name; give one with --object")
    return name


# --------------------------------------------------------------------------- discovery
def _is_pcd(p: Path) -> bool:
    return p.suffix.lower() == ".pcd" and p.is_file()


def find_object_dirs(source: Path) -> list[Path]:
    """The object directories of ``source``: itself if it holds ``.pcd`` files, else
    each subdirectory that does (sorted by name)."""
    source = Path(source)
    if not source.is_dir():
        raise ReleaseImportError(f"{source}: not a directory")
    if any(_is_pcd(p) for p in source.iterdir()):
        return [source]
    found = sorted(d for d in source.iterdir()
                   if d.is_dir() and any(_is_pcd(p) for p in d.iterdir()))
    if not found:
        raise ReleaseImportError(f"{source}: no .pcd files in it or in its subdirectories "
                                 "(expected one directory of {yaw}_{pitch}.pcd files per "
                                 "object)")
    return found


def scan_pose_files(directory: Path, rig: RigGeometry) -> tuple[list[PoseFile],
                                                               list[BadFile], list[Path]]:
    """(pose files, bad names, ignored non-PCD files) of one object directory."""
    poses: list[PoseFile] = []
    bad: list[BadFile] = []
    ignored: list[Path] = []
    by_pose: dict[tuple[int, int], Path] = {}
    for p in sorted(Path(directory).iterdir()):
        if not _is_pcd(p):
            if p.is_file():
                ignored.append(p)
            continue
        m = _NAME_RE.match(p.name)
        if m is None:
            bad.append(BadFile(p, "name is not {yaw}_{pitch}.pcd (encoder ticks)"))
            continue
        yaw, pitch = int(m.group(1)), int(m.group(2))
        out = [f"{axis.name} {v} outside {axis.min_ticks}..{axis.max_ticks}"
               for axis, v in ((rig.yaw, yaw), (rig.pitch, pitch))
               if not axis.min_ticks - TICK_SLACK <= v <= axis.max_ticks + TICK_SLACK]
        if out:
            bad.append(BadFile(p, "pose ticks " + ", ".join(out) + " (the rig's limits, "
                               f"+-{TICK_SLACK} ticks)"))
            continue
        twin = by_pose.get((yaw, pitch))
        if twin is not None:
            bad.append(BadFile(p, f"same pose as {twin.name}"))
            continue
        by_pose[(yaw, pitch)] = p
        poses.append(PoseFile(p, yaw, pitch, p.stat().st_mtime_ns))
    poses.sort(key=lambda f: (f.mtime_ns, f.yaw_ticks, f.pitch_ticks, f.path.name))
    return poses, bad, ignored


# --------------------------------------------------------------------------- one file
def load_release_cloud(path: Path, rig: RigGeometry, frame: str) -> NDArray[np.float32]:
    """The camera-frame cloud of a release file; :class:`PcdError` when it is malformed
    or lies outside the rig's crop box."""
    cloud = read_pcd(path)
    pts = cloud.points_m.astype(np.float64)
    if frame == "rig" and len(pts):
        pts = transform_points(np.asarray(np.linalg.inv(rig.rig_from_camera()), np.float64),
                               pts)
    pts32 = pts.astype(np.float32)
    if len(pts32):
        reach = np.abs(pts32.astype(np.float64) - rig.object_centre_camera_m()).max(axis=1)
        limit = rig.crop_half_extent_m + CROP_MARGIN_M
        outside = int((reach > limit).sum())
        if outside:
            raise PcdError(f"{path}: {outside} of {len(pts32)} point(s) lie outside the rig's "
                           f"crop box (+-{rig.crop_half_extent_m:g} m around the object "
                           f"centre; farthest {float(reach.max()):.3f} m): not a cloud in "
                           f"the {frame} frame (see --frame)")
    return pts32


def _capture(index: int, object_name: str, pose: PoseFile,
             points_m: NDArray[np.float32]) -> Capture:
    ok = len(points_m) > 0
    return Capture(
        index=index,
        object_name=object_name,
        status=CaptureStatus.OK if ok else CaptureStatus.FAILED,
        goal_yaw_ticks=pose.yaw_ticks,
        goal_pitch_ticks=pose.pitch_ticks,
        yaw_ticks=pose.yaw_ticks,
        pitch_ticks=pose.pitch_ticks,
        reached_tolerance=True,
        move_duration_s=0.0,
        stamp_ns=max(pose.mtime_ns, 0),
        points_m=points_m if ok else np.zeros((0, 3), np.float32),
        failure_reason="" if ok else f"release file {pose.path.name} holds no points",
        move_started_ns=max(pose.mtime_ns, 0),
    )


# --------------------------------------------------------------------------- resume
def _repair(paths: list[Path]) -> None:
    """Rebuild segments an interrupted import left without a footer from their complete
    captures (the original is kept as ``.torn``), so the finished session verifies."""
    from recordings.recover import repair_segments

    for path, rep in zip(paths, repair_segments(paths), strict=True):
        log.warning("rebuilt unfinished segment %s (%d captures saved, %s); the original "
                    "is %s", path, rep.recovered.saved, rep.recovered.describe_dropped(),
                    rep.original.name)


@dataclass(frozen=True)
class _Existing:
    meta: SessionMeta | None
    poses: set[tuple[int, int]]  # recorded completely
    next_index: int
    captures: int
    unfinished: list[Path]  # segments whose writer died (no footer or a torn end only)


def _existing(session: Path, frame: str) -> _Existing:
    """What a session on disk holds (one pass of the reader)."""
    if not list_segments(session):
        return _Existing(None, set(), 0, 0, [])
    reader = open_session(session)
    meta = reader.meta
    if meta.extra.get("import_source") != IMPORT_SOURCE:
        raise ReleaseImportError(f"{session}: holds a session that was not imported from the "
                                 "release; choose another --out")
    have = meta.extra.get("import_cloud_frame", "rig")
    if have != frame:
        raise ReleaseImportError(f"{session}: was imported with --frame {have}, not {frame}; "
                                 f"rerun with --frame {have} or choose another --out")
    poses: set[tuple[int, int]] = set()
    last = -1
    n = 0
    for c in reader.captures(dedupe=True):
        poses.add((c.yaw_ticks, c.pitch_ticks))
        last = max(last, c.index)
        n += 1
    unfinished = [seg.path for seg in reader.report.segments if torn_end(seg)]
    return _Existing(meta, poses, last + 1, n, unfinished)


@contextlib.contextmanager
def _session_lock(session: Path) -> Iterator[None]:
    """The session's writer lock (:func:`recordings.layout.session_lock_path`, the capture
    daemon's too), so two imports (or an import and a capture) never write one session."""
    lock = FileLock(session_lock_path(session), f"session {session}")
    try:
        lock.acquire()
    except LockHeldError as exc:
        who = f"PID {exc.holder_pid}" if exc.holder_pid is not None else "its lock"
        raise ReleaseImportError(f"{session}: another process is writing this session "
                                 f"({who} holds its lock {exc.path})") from None
    try:
        yield
    finally:
        lock.release()


# --------------------------------------------------------------------------- import
def import_object(
    source_dir: Path,
    out_root: Path,
    *,
    object_name: str | None = None,
    frame: str = "rig",
    fsync: bool = True,
    on_start: Callable[[str, int], None] | None = None,
    on_file: Callable[[Path, str], None] | None = None,
) -> ObjectImport:
    """Import one directory of ``{yaw}_{pitch}.pcd`` files as the session
    ``out_root/<object>/release`` (see the module docstring).

    ``on_start(object, files to read)`` and ``on_file(path, outcome)`` (once per file
    read) report progress; outcomes are ``imported``, ``empty`` (recorded FAILED) and
    ``bad``.
    """
    if frame not in FRAMES:
        raise ReleaseImportError(f"unknown frame {frame!r}; choose one of {', '.join(FRAMES)}")
    source_dir = Path(source_dir)
    name = object_name if object_name is not None else object_name_for(source_dir)
    target = session_dir(Path(out_root), name, SESSION_ID)
    rig = RigGeometry()
    poses, bad, ignored = scan_pose_files(source_dir, rig)
    with _session_lock(target):
        old = _existing(target, frame)
        _repair(old.unfinished)
        pending = [p for p in poses if (p.yaw_ticks, p.pitch_ticks) not in old.poses]
        if on_start is not None:
            on_start(name, len(pending))
        if old.meta is None:
            meta = SessionMeta(
                object_name=name, seed=0, planned_poses=len(poses),
                software_version=software_version(), format_version=FORMAT_VERSION, rig=rig,
                intrinsics=None, schedule="uniform", session_id=SESSION_ID,
                extra=release_extra(frame, source_dir))
        else:
            meta = dataclasses.replace(old.meta,
                                       planned_poses=max(old.meta.planned_poses, len(poses)),
                                       software_version=software_version())
        imported, empty = _write(target, meta, pending, first_index=old.next_index,
                                 frame=frame, fsync=fsync, bad=bad, on_file=on_file)
    bad.sort(key=lambda b: b.path.name)
    return ObjectImport(object_name=name, source_dir=source_dir, session_dir=target,
                        imported=imported, empty=empty, already=len(poses) - len(pending),
                        total_captures=old.captures + imported, bad=tuple(bad),
                        ignored=tuple(ignored), repaired=tuple(old.unfinished))


def _write(target: Path, meta: SessionMeta, pending: list[PoseFile], *, first_index: int,
           frame: str, fsync: bool, bad: list[BadFile],
           on_file: Callable[[Path, str], None] | None) -> tuple[int, int]:
    """Read and record the pending files (bad ones appended to ``bad``); (captures
    written, of which empty)."""
    index = first_index
    imported = empty = 0
    writer: SessionWriter | None = None
    try:
        for pose in pending:
            try:
                pts = load_release_cloud(pose.path, meta.rig, frame)
            except PcdError as exc:
                bad.append(BadFile(pose.path, str(exc).removeprefix(f"{pose.path}: ")))
                if on_file is not None:
                    on_file(pose.path, BAD)
                continue
            except OSError as exc:
                bad.append(BadFile(pose.path, f"cannot read: {exc.strerror or exc}"))
                if on_file is not None:
                    on_file(pose.path, BAD)
                continue
            if writer is None:  # only a run with something to add writes a segment
                writer = SessionWriter(target, meta, fsync=fsync)
            capture = _capture(index, meta.object_name, pose, pts)
            try:
                writer.write_capture(capture)
            except InvalidCaptureError as exc:  # nothing written, the writer stays usable
                bad.append(BadFile(pose.path, f"cannot be recorded: {exc}"))
                if on_file is not None:
                    on_file(pose.path, BAD)
                continue
            index += 1
            imported += 1
            empty += int(not capture.ok)
            if on_file is not None:
                on_file(pose.path, IMPORTED if capture.ok else EMPTY)
    finally:
        if writer is not None:
            writer.close()
    return imported, empty


def import_release(
    source: Path,
    out_root: Path,
    *,
    object_name: str | None = None,
    frame: str = "rig",
    fsync: bool = True,
    on_start: Callable[[str, int], None] | None = None,
    on_file: Callable[[Path, str], None] | None = None,
) -> ImportResult:
    """Import ``source``: one object directory of PCD files, or a directory of them
    (one session per object). ``object_name`` renames a single object."""
    dirs = find_object_dirs(Path(source))
    if object_name is not None and len(dirs) > 1:
        raise ReleaseImportError(f"{source}: holds {len(dirs)} object directories; --object "
                                 "names a single one (give that directory instead)")
    if object_name is not None and not is_valid_name(object_name):
        raise ReleaseImportError(f"object name {object_name!r} is not usable as a directory "
                                 "name (use [A-Za-z0-9._-])")
    names = [object_name if object_name is not None else object_name_for(d) for d in dirs]
    clash = {n for n in names if names.count(n) > 1}
    if clash:
        raise ReleaseImportError(f"{source}: several directories map to object name(s) "
                                 f"{', '.join(sorted(clash))}; import them one by one with "
                                 "--object")
    results = [
        import_object(d, out_root, object_name=n, frame=frame, fsync=fsync,
                      on_start=on_start, on_file=on_file)
        for d, n in zip(dirs, names, strict=True)
    ]
    return ImportResult(Path(source), Path(out_root), tuple(results))
