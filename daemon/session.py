"""The sampling loop: visit the schedule's poses with a :class:`~daemon.rig.Rig` and
record every one of them, resumably.

Session directory
    ``<out>/<object>/<schedule>-seed<seed>`` (e.g. ``captures/bunny/uniform-seed1774468189``,
    the seed resolved from the object name unless given): a pure function of the command
    line, so re-running the same command (or a restart by systemd) finds the session
    again.

Resume
    The session on disk is read with the tolerant reader (a segment whose writer died is
    read up to its last complete capture) and every such unfinished segment is rebuilt
    in place from its complete captures (:func:`repair_segments`; the original is kept as
    ``segment-NNNNN.mcap.torn``), so that the finished session passes ``nbv-rec verify``.
    A segment with other damage (a chunk that fails its CRC in a segment that was closed
    normally: the bytes changed after they were written) is left as it is, as
    recordings/FORMAT.md says: only a crash's torn end is repaired in place. Its damaged
    captures are not complete, so they are captured again, in a new segment; ``nbv-rec
    verify`` keeps reporting the damaged file, which only a person should replace.
    An index is *complete* once it is recorded, whether OK or FAILED. The loop visits, in
    increasing order, every index of ``0..planned-1`` that is not complete, at the pose
    ``schedule.pose(index)``. Because the schedule is a pure function of (seed, index),
    the result is the set of poses an uninterrupted run produces; nothing is lost (a
    capture torn by a crash is not complete and is captured again) and nothing is
    duplicated (a complete index is never visited again). Resuming with other settings
    (seed, schedule, planned count, rig limits; on the simulated rig the object's source,
    mounting or mesh) is refused (:class:`SessionMismatchError`).

Writes
    With ``pipeline_writes`` (the default) capture k is written (encoded, compressed,
    fsync'ed) in a writer thread while the rig moves to and grabs pose k + 1, so the
    write costs the loop nothing on a rig whose moves take longer than a write. At most
    one write is in flight; it is waited for before the next one and before closing. A
    crash therefore loses at most the capture being written and the view being taken;
    neither is complete on disk, so a resumed run captures them again.

Failed poses
    A pose that fails after the rig's retry budget is written with status FAILED and its
    reason, counts as complete, and is not retried on resume (it stays visible in the
    recording instead of being silently replaced, and a resumed run equals an
    uninterrupted one). ``max_consecutive_failures`` failed poses in a row stop the run:
    the rig is parked and the result is FAILED (non-zero exit), so a supervisor (systemd)
    can restart it.

Stopping
    :class:`StopRequest` is set by the signal handlers (:func:`install_signal_handlers`).
    The first SIGTERM/SIGINT lets the view in flight finish and be written, then the
    segment is closed, the rig parked and torqued off (state STOPPED, exit 0). A second
    signal aborts the move in flight through the driver (``abort()``: no exception is
    thrown into the serial I/O); that view is not recorded, the segment is closed and the
    rig torqued off without parking (exit 130). A third raises :class:`AbortNow` into
    whatever runs, except while a capture is being written or the files are being closed,
    so the files always stay readable.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import functools
import itertools
import logging
import os
import signal
import sys
import time
from collections import deque
from collections.abc import Callable, Collection, Iterator, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, Protocol

from daemon import __version__
from daemon.errors import ConfigError, DaemonError
from daemon.notify import SdNotifier
from daemon.rig import Rig, describe
from daemon.schedule import (
    GENERATOR_NAME,
    MAX_SEED,
    PoseSchedule,
    PoseSpace,
    ScheduleKind,
    check_pose_count,
    remaining_indices,
)
from daemon.status import DaemonState, StatusSnapshot, status_path, write_status
from recordings.mcapio import DamageKind
from recordings.reader import SegmentReport
from recordings.rig import RigGeometry
from recordings.types import CameraIntrinsics, Capture, CaptureStatus, SessionMeta

log = logging.getLogger(__name__)

_REPAIRABLE = {DamageKind.NO_FOOTER, DamageKind.TRUNCATED}

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_ABORTED = 130


class SessionMismatchError(DaemonError):
    """The session on disk was made with other settings than the ones given now."""


class SessionConfigError(ConfigError, ValueError):
    """An option of the session is out of range (the message names the option and the
    value; the CLI exits 2). Also a ValueError, as these checks raised before."""


class AbortNow(BaseException):
    """Raised by the signal handler on a second stop signal: abandon the view in flight."""


class CaptureWriter(Protocol):
    def write_capture(self, capture: Capture) -> None: ...
    def close(self) -> None: ...


WriterFactory = Callable[[Path, SessionMeta, "SessionConfig"], CaptureWriter]


# ------------------------------------------------------------------ configuration
@dataclass(frozen=True)
class SessionConfig:
    """One capture session (the options of ``nbv-capture run``)."""

    object_name: str
    out_dir: Path
    poses: int = 5000
    seed: int = 0
    schedule: ScheduleKind = ScheduleKind.UNIFORM
    captures_per_segment: int = 500
    max_consecutive_failures: int = 10
    pipeline_writes: bool = True  # write capture k while the rig moves to k + 1
    trim_every: int = 100  # return freed heap memory to the OS every N captures (0: never)
    fsync: bool = True
    compression: str = "zstd"
    status_interval_s: float = 1.0
    progress: bool = False
    sim: bool = False
    attachments: Mapping[str, bytes] = field(default_factory=dict)
    extra: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.object_name or "/" in self.object_name or self.object_name.startswith("."):
            raise SessionConfigError(
                f"object name {self.object_name!r} is not a valid directory name")
        try:
            check_pose_count(self.poses, "--poses")
        except ConfigError as exc:
            raise SessionConfigError(str(exc)) from None
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) \
                or not 0 <= self.seed <= MAX_SEED:
            raise SessionConfigError(f"--seed must be within 0..2**64-1 (the schedule's "
                                     f"range), got {self.seed!r}")
        if self.captures_per_segment < 1:
            raise SessionConfigError(
                f"--captures-per-segment must be >= 1, got {self.captures_per_segment}"
            )
        if self.max_consecutive_failures < 1:
            raise SessionConfigError(
                f"max_consecutive_failures must be >= 1, got {self.max_consecutive_failures}"
            )

    @property
    def session_id(self) -> str:
        return session_id_for(self.seed, self.schedule)

    @property
    def session_dir(self) -> Path:
        return session_dir_for(self.out_dir, self.object_name, self.seed, self.schedule)


def session_id_for(seed: int, schedule: ScheduleKind) -> str:
    return f"{schedule.value}-seed{seed}"


def session_dir_for(out_dir: Path, object_name: str, seed: int, schedule: ScheduleKind) -> Path:
    """``<out>/<object>/<schedule>-seed<seed>``: deterministic from the command line."""
    return Path(out_dir) / object_name / session_id_for(seed, schedule)


# ------------------------------------------------------------------ resume
@dataclass(frozen=True)
class ExistingSession:
    """What is already on disk for a session."""

    meta: SessionMeta | None
    done: frozenset[int]
    ok: int
    failed: int
    bucket_counts: tuple[int, ...]
    report: str = ""  # damage the reader found, for the log
    unfinished: tuple[Path, ...] = ()  # segments whose writer died (repaired on resume)

    @property
    def completed(self) -> int:
        return len(self.done)


def has_segments(session_dir: Path) -> bool:
    return any(Path(session_dir).glob("segment-*.mcap"))


def scan_session(session_dir: Path, space: PoseSpace) -> ExistingSession:
    """Read the session with the tolerant reader: indices complete, counts, coverage."""
    empty = tuple([0] * space.n_buckets)
    if not has_segments(session_dir):
        return ExistingSession(None, frozenset(), 0, 0, empty)
    from recordings.reader import open_session

    counts = [0] * space.n_buckets
    done: set[int] = set()
    ok = failed = 0
    session = open_session(session_dir)
    for cap in session.captures(load_depth=False):
        if cap.index in done:  # a duplicate (should not happen): the first copy counts
            continue
        done.add(cap.index)
        if cap.status is CaptureStatus.OK:
            ok += 1
            b = space.bucket_of(cap.yaw_ticks, cap.pitch_ticks)
            if b is not None:
                counts[b] += 1
        else:
            failed += 1
    report = session.report
    unfinished = tuple(seg.path for seg in report.segments if _needs_repair(seg))
    notes = [f"{seg.path.name}: {d.kind.value}" for seg in report.segments for d in seg.damage]
    return ExistingSession(session.meta, frozenset(done), ok, failed, tuple(counts),
                           "; ".join(notes), unfinished)


def _needs_repair(seg: SegmentReport) -> bool:
    """A segment whose writer died: no footer or torn at the end, nothing else wrong."""
    kinds = {d.kind for d in seg.damage}
    if kinds - _REPAIRABLE:
        lost = ",".join(i.label() for i in seg.incomplete)
        log.warning("event=damaged_segment path=%s damage=%r lost_indices=%s (not a crash's "
                    "torn end: the file is left as it is and `nbv-rec verify` keeps reporting "
                    "it; its damaged captures are captured again in a new segment; "
                    "`nbv-rec recover` writes a copy without them)", seg.path,
                    "; ".join(d.describe() for d in seg.damage), lost or "-")
        return False
    return bool(kinds) or not seg.finalized


def repair_segments(paths: tuple[Path, ...], *, compression: str = "zstd") -> int:
    """Rebuild each unfinished segment in place from its complete captures
    (:func:`recordings.recover.repair_in_place`: the original is kept as
    ``segment-NNNNN.mcap.torn``) and log what was saved and lost. Returns the number of
    captures saved."""
    from recordings.recover import repair_in_place

    saved = 0
    for path in paths:
        rep = repair_in_place(path, compression=compression, fsync=True)
        res = rep.recovered
        saved += res.saved
        lost = ",".join("?" if i.index is None else str(i.index) for i in res.lost)
        log.warning("event=segment_repaired path=%s saved=%d lost=%d lost_indices=%s "
                    "original=%s", path, res.saved, res.lost_count, lost or "-",
                    rep.original.name)
    return saved


# ``extra`` keys of the object on the simulated rig that a resumed run must keep
_OBJECT_KEYS = (("object_source", "object source (catalogue or --mesh)"),
                ("object_mounting", "object mounting (--mounting)"),
                ("object_mesh_sha256", "object mesh (catalogue version or --mesh file)"))


def check_compatible(existing: SessionMeta, wanted: SessionMeta, session_dir: Path) -> None:
    """Refuse to resume a session recorded with other settings (names the difference):
    seed, schedule, planned count, rig geometry, and on the simulated rig the object's
    source, mounting and mesh."""
    pairs: list[tuple[str, Any, Any]] = [
        ("object", existing.object_name, wanted.object_name),
        ("seed", existing.seed, wanted.seed),
        ("schedule", existing.schedule, wanted.schedule),
        ("planned poses (--poses)", existing.planned_poses, wanted.planned_poses),
        ("schedule generator", existing.extra.get("schedule_generator", GENERATOR_NAME),
         wanted.extra.get("schedule_generator", GENERATOR_NAME)),
    ]
    for what, have, want in pairs:
        if have != want:
            raise SessionMismatchError(
                f"session {session_dir} was recorded with {what} = {have!r}, not {want!r}; "
                f"re-run with the original settings to resume it, or choose another "
                f"--out/--seed for a new session"
            )
    for key, what in _OBJECT_KEYS:
        have, want = existing.extra.get(key), wanted.extra.get(key)
        if have != want:
            raise SessionMismatchError(
                f"session {session_dir} was recorded with another {what}: "
                f"{have if have is not None else 'none recorded'!s} there, "
                f"{want if want is not None else 'none'!s} now; the object would not sit (or "
                f"not be) the same on the rig: re-run with the original --mounting/--mesh "
                f"settings to resume it, or choose another --out/--seed for a new session"
            )
    if existing.rig != wanted.rig:
        raise SessionMismatchError(
            f"session {session_dir} was recorded with another rig geometry (limits or axis "
            f"conventions differ from the current configuration): its poses would not be "
            f"comparable; use another --out/--seed for a new session"
        )


# ------------------------------------------------------------------ stop requests
class StopRequest:
    """Stop/abort flags set by signal handlers and polled by the loop.

    1st signal: :meth:`request_stop` (finish the view in flight). 2nd: :meth:`request_abort`
    (run the abort hooks, e.g. :meth:`Rig.abort`, which makes the driver abandon the move;
    no exception is raised into the interrupted code). 3rd: :meth:`request_hard_abort`
    raises :class:`AbortNow` at once, unless a capture is being written or the daemon is
    already closing its files.
    """

    def __init__(self) -> None:
        self.stop_requested = False
        self.abort_requested = False
        self.reason = ""
        self.signals = 0
        self._critical = 0
        self._shutting_down = False
        self._abort_hooks: list[Callable[[], None]] = []

    def on_abort(self, hook: Callable[[], None]) -> None:
        self._abort_hooks.append(hook)

    @property
    def in_critical_section(self) -> bool:
        return self._critical > 0

    def request_stop(self, reason: str) -> None:
        """Finish the view in flight, then stop."""
        if not self.stop_requested:
            self.stop_requested = True
            self.reason = reason
            log.warning("event=stop_requested reason=%r (finishing the capture in flight; "
                        "send again to abort)", reason)

    def request_abort(self, reason: str) -> None:
        """Abandon the view in flight (the move is aborted by the driver), don't park."""
        self.stop_requested = True
        if not self.abort_requested:
            self.abort_requested = True
            self.reason = reason
            log.warning("event=abort_requested reason=%r", reason)
            for hook in self._abort_hooks:
                hook()

    def request_hard_abort(self, reason: str) -> None:
        """Raise AbortNow into whatever runs (unless writing or closing files)."""
        self.request_abort(reason)
        self.reason = reason
        if not self.in_critical_section and not self._shutting_down:
            raise AbortNow(reason)

    def handle_signal(self, name: str) -> None:
        self.signals += 1
        if self.signals == 1:
            self.request_stop(name)
        elif self.signals == 2:
            self.request_abort(f"second {name}")
        else:
            self.request_hard_abort(f"repeated {name}")

    def shutting_down(self) -> None:
        """From now on (closing files, parking) signals no longer interrupt anything."""
        self._shutting_down = True

    @contextlib.contextmanager
    def critical(self) -> Iterator[None]:
        """A section an abort must not interrupt (writing a capture)."""
        self._critical += 1
        try:
            yield
        finally:
            self._critical -= 1


def install_signal_handlers(stop: StopRequest) -> Callable[[], None]:
    """SIGTERM/SIGINT -> ``stop.handle_signal``. Returns a function restoring the previous
    handlers."""

    def handler(signum: int, frame: FrameType | None) -> None:
        stop.handle_signal(signal.Signals(signum).name)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}

    def restore() -> None:
        for s, h in previous.items():
            signal.signal(s, h)

    return restore


# ------------------------------------------------------------------ results
@dataclass
class LoopTiming:
    """Where this run's wall time per pose went (seconds, summed)."""

    n: int = 0
    total_s: float = 0.0
    move_s: float = 0.0
    settle_s: float = 0.0
    grab_s: float = 0.0
    write_s: float = 0.0  # in the writer thread when writes are pipelined
    samples: deque[float] = field(default_factory=lambda: deque(maxlen=10_000))
    """Per-pose overhead (loop time not moving, settling or grabbing), last 10,000."""

    @property
    def overhead_s(self) -> float:
        """Time not spent moving, settling or grabbing/rendering."""
        return self.total_s - self.move_s - self.settle_s - self.grab_s

    def per_pose(self, seconds: float) -> float:
        return seconds / self.n if self.n else 0.0


@dataclass(frozen=True)
class SessionResult:
    state: DaemonState
    session_dir: Path
    planned: int
    completed: int
    ok: int
    failed: int
    written: int  # captures written by this run
    reason: str
    timing: LoopTiming
    aborted: bool = False  # a second signal cut the run short (files are still readable)

    @property
    def exit_code(self) -> int:
        if self.aborted:
            return EXIT_ABORTED
        if self.state in (DaemonState.DONE, DaemonState.STOPPED):
            return EXIT_OK
        if self.state is DaemonState.FAILED:
            return EXIT_FAILED
        return EXIT_ABORTED


def default_writer_factory(
    session_dir: Path, meta: SessionMeta, cfg: SessionConfig
) -> CaptureWriter:
    from recordings.writer import SessionWriter

    return SessionWriter(
        session_dir,
        meta,
        captures_per_segment=cfg.captures_per_segment,
        fsync=cfg.fsync,
        compression=cfg.compression,
        attachments=dict(cfg.attachments) or None,
    )


# ------------------------------------------------------------------ the loop
@dataclass(frozen=True)
class _PendingWrite:
    future: Future[float]
    capture: Capture
    next_index: int  # first index not complete once this one is


@dataclass
class _Progress:
    done: set[int]
    ok: int
    failed: int
    counts: list[int]
    written: int = 0
    consecutive: int = 0


class CaptureSession:
    """Runs one session: resume scan, connect, loop, park/close."""

    def __init__(
        self,
        cfg: SessionConfig,
        rig: Rig,
        geometry: RigGeometry,
        *,
        notifier: SdNotifier | None = None,
        stop: StopRequest | None = None,
        run_dir: Path | None = None,
        writer_factory: WriterFactory = default_writer_factory,
    ) -> None:
        self.cfg = cfg
        self.rig = rig
        self.geometry = geometry
        self.space = PoseSpace.from_rig(geometry)
        self.schedule = PoseSchedule(cfg.seed, cfg.schedule, self.space)
        self.notifier = notifier or SdNotifier(environ={})
        self.stop = stop or StopRequest()
        self.status_file = status_path(run_dir, cfg.object_name) if run_dir is not None else None
        self._writer_factory = writer_factory
        self._writer: CaptureWriter | None = None
        self._executor: ThreadPoolExecutor | None = None
        self._pending: _PendingWrite | None = None
        self._run_t0 = time.perf_counter()
        self._meta: SessionMeta | None = None
        self._last_status = -float("inf")
        self._last_progress_log = time.monotonic()
        self.timing = LoopTiming()
        now = time.time_ns()
        self._snap = StatusSnapshot(
            object_name=cfg.object_name,
            session_dir=str(cfg.session_dir),
            pid=os.getpid(),
            state=DaemonState.STARTING,
            planned=cfg.poses,
            n_yaw=self.space.n_yaw,
            n_pitch=self.space.n_pitch,
            bucket_counts=tuple([0] * self.space.n_buckets),
            schedule=cfg.schedule.value,
            seed=cfg.seed,
            sim=cfg.sim,
            started_ns=now,
            updated_ns=now,
        )

    # ------------------------------------------------------------ metadata
    def build_meta(self, intrinsics: CameraIntrinsics | None, started_ns: int) -> SessionMeta:
        from recordings.metadata import FORMAT_VERSION

        extra = {"schedule_generator": GENERATOR_NAME, "sim": str(self.cfg.sim).lower(),
                 "bucket_grid": f"{self.space.n_yaw}x{self.space.n_pitch}"}
        extra.update(self.cfg.extra)
        return SessionMeta(
            object_name=self.cfg.object_name,
            seed=self.cfg.seed,
            planned_poses=self.cfg.poses,
            software_version=f"topo-nbv-daemon {__version__}",
            format_version=FORMAT_VERSION,
            rig=self.geometry,
            intrinsics=intrinsics,
            schedule=self.cfg.schedule.value,
            session_id=self.cfg.session_id,
            started_ns=started_ns,
            extra=extra,
        )

    def scan(self) -> ExistingSession:
        """What is on disk; raises SessionMismatchError for incompatible settings."""
        existing = scan_session(self.cfg.session_dir, self.space)
        if existing.meta is not None:
            check_compatible(existing.meta, self.build_meta(None, 0), self.cfg.session_dir)
            if any(i >= self.cfg.poses for i in existing.done):
                raise SessionMismatchError(
                    f"session {self.cfg.session_dir} holds indices beyond --poses "
                    f"{self.cfg.poses}"
                )
        if existing.unfinished:
            repair_segments(existing.unfinished, compression=self.cfg.compression)
        return existing

    # ------------------------------------------------------------ status
    def _status(self, *, force: bool = False, **changes: Any) -> None:
        self._snap = self._snap.with_(updated_ns=time.time_ns(), **changes)
        now = time.monotonic()
        if not force and now - self._last_status < self.cfg.status_interval_s:
            return
        self._last_status = now
        self.notifier.status(self._snap.progress_line())
        if self.status_file is not None:
            try:
                write_status(self.status_file, self._snap)
            except OSError as exc:
                log.warning("event=status_write_failed path=%s error=%r", self.status_file, exc)

    @property
    def snapshot(self) -> StatusSnapshot:
        return self._snap

    # ------------------------------------------------------------ run
    def run(self) -> SessionResult:
        """Scan, connect, capture until done/stopped/failed, then park and close."""
        cfg = self.cfg
        existing = self.scan()
        pr = _Progress(set(existing.done), existing.ok, existing.failed,
                       list(existing.bucket_counts))
        started_ns = existing.meta.started_ns if existing.meta is not None else time.time_ns()
        self._status(force=True, state=DaemonState.CONNECTING, completed=len(pr.done),
                     ok=pr.ok, failed=pr.failed, bucket_counts=tuple(pr.counts),
                     next_index=first_missing(pr.done, cfg.poses))
        if existing.meta is not None:
            log.info("event=resume session=%s complete=%d/%d ok=%d failed=%d%s",
                     cfg.session_dir, len(pr.done), cfg.poses, pr.ok, pr.failed,
                     f" reader_report={existing.report!r}" if existing.report else "")
        # lazily: --poses may be up to MAX_POSES, the to-do list is never built
        todo = _with_next(remaining_indices(cfg.poses, existing.done), cfg.poses)
        first = next(todo, None)
        bar = _progress_bar(cfg, len(pr.done))
        try:
            with _redirect_logging(cfg.progress):
                if first is None:
                    log.info("event=already_complete session=%s poses=%d", cfg.session_dir,
                             cfg.poses)
                    return self._finish(DaemonState.DONE, "session already complete", pr,
                                        park=False)
                if self.stop.stop_requested:
                    return self._finish(DaemonState.STOPPED, f"stopped by {self.stop.reason}",
                                        pr, park=False)
                intrinsics = self.rig.connect()
                self._meta = self.build_meta(intrinsics, started_ns)
                self.notifier.ready(status=f"rig connected; {len(pr.done)}/{cfg.poses} poses")
                self._status(force=True, state=DaemonState.RUNNING)
                log.info("event=ready session=%s todo=%d first_index=%d", cfg.session_dir,
                         cfg.poses - len(pr.done), first[0])
                self.stop.on_abort(self.rig.abort)
                state, reason = self._loop(itertools.chain([first], todo), pr, bar)
                aborted = self.stop.abort_requested
                return self._finish(state, reason, pr, park=not aborted, aborted=aborted)
        except AbortNow as exc:
            log.warning("event=abort reason=%r (rig torqued off without parking)", str(exc))
            return self._finish(DaemonState.STOPPED, f"aborted by {exc}", pr, park=False,
                                aborted=True)
        except BaseException as exc:
            # device or disk trouble the loop cannot handle: leave closed files and a safe rig
            reason = describe(exc)
            log.error("event=fatal error=%r", reason)
            self._finish(DaemonState.FAILED, reason, pr, park=True)
            raise
        finally:
            if bar is not None:
                bar.close()

    def _loop(self, todo: Iterator[tuple[int, int]], pr: _Progress, bar: Any
              ) -> tuple[DaemonState, str]:
        """Visit ``todo``'s indices; each comes with the index after it (the next one not
        complete once it is written, ``cfg.poses`` after the last), for the status."""
        cfg = self.cfg
        self._run_t0 = time.perf_counter()
        for index, next_index in todo:
            if self.stop.stop_requested:
                return DaemonState.STOPPED, f"stopped by {self.stop.reason}"
            t0 = time.perf_counter()
            result = self.rig.view(self.schedule.pose(index))  # overlaps the previous write
            if result.aborted or self.stop.abort_requested:
                # abandoned, not a fault of the pose: the index stays incomplete and a
                # resumed run captures it again
                return DaemonState.STOPPED, f"aborted by {self.stop.reason}"
            capture = result.to_capture(index, cfg.object_name)
            self._drain(pr, bar)  # the previous capture is on disk now
            self._submit(capture, next_index)
            t1 = time.perf_counter()
            tm = self.timing
            tm.n += 1
            tm.total_s += t1 - t0
            tm.move_s += result.timing.move_s
            tm.settle_s += result.timing.settle_s
            tm.grab_s += result.timing.grab_s
            tm.samples.append(t1 - t0 - result.timing.move_s - result.timing.settle_s
                              - result.timing.grab_s)
            self.notifier.watchdog()
            pr.consecutive = 0 if capture.ok else pr.consecutive + 1
            if not capture.ok:
                log.warning("event=capture index=%d status=failed consecutive=%d reason=%r",
                            index, pr.consecutive, capture.failure_reason)
                self._snap = self._snap.with_(last_error=capture.failure_reason,
                                              last_error_ns=time.time_ns())
            if pr.consecutive >= cfg.max_consecutive_failures:
                self._drain(pr, bar)
                reason = (f"{pr.consecutive} consecutive poses failed (limit "
                          f"{cfg.max_consecutive_failures}); last error: "
                          f"{capture.failure_reason}")
                log.error("event=giving_up reason=%r", reason)
                return DaemonState.FAILED, reason
        self._drain(pr, bar)
        return DaemonState.DONE, ""

    # ------------------------------------------------------------ writing
    def _submit(self, capture: Capture, next_index: int) -> None:
        """Write ``capture``: in the writer thread (``pipeline_writes``), else now."""
        fut: Future[float]
        if self.cfg.pipeline_writes:
            if self._executor is None:
                self._executor = ThreadPoolExecutor(max_workers=1,
                                                    thread_name_prefix="nbv-writer")
            fut = self._executor.submit(self._write, capture)
        else:
            fut = Future()
            with self.stop.critical():
                try:
                    fut.set_result(self._write(capture))
                except Exception as exc:
                    fut.set_exception(exc)
        self._pending = _PendingWrite(fut, capture, next_index)

    def _drain(self, pr: _Progress, bar: Any) -> None:
        """Wait for the write in flight (if any) and book it as complete."""
        pending = self._pending
        if pending is None:
            return
        try:
            write_s = pending.future.result()
        except AbortNow:
            raise  # the write goes on in its thread; _finish waits for it
        except BaseException:
            self._pending = None
            raise
        self._pending = None
        self.timing.write_s += write_s
        capture = pending.capture
        pr.written += 1
        pr.done.add(capture.index)
        if capture.ok:
            pr.ok += 1
            b = self.space.bucket_of(capture.yaw_ticks, capture.pitch_ticks)
            if b is not None:
                pr.counts[b] += 1
            log.debug("event=capture index=%d status=ok yaw=%d pitch=%d points=%d write_s=%.4f",
                      capture.index, capture.yaw_ticks, capture.pitch_ticks,
                      len(capture.points_m), write_s)
        else:
            pr.failed += 1
        spp = (time.perf_counter() - self._run_t0) / pr.written
        self._status(completed=len(pr.done), ok=pr.ok, failed=pr.failed,
                     consecutive_failures=pr.consecutive, next_index=pending.next_index,
                     seconds_per_pose=spp, eta_s=(self.cfg.poses - len(pr.done)) * spp,
                     bucket_counts=tuple(pr.counts))
        if bar is not None:
            bar.update(1)
            if pr.failed:
                bar.set_postfix(failed=pr.failed, refresh=False)
        self._log_progress(len(pr.done), spp)
        if self.cfg.trim_every and pr.written % self.cfg.trim_every == 0:
            release_free_memory()

    def _log_progress(self, completed: int, spp: float) -> None:
        now = time.monotonic()
        if now - self._last_progress_log >= 60.0 or completed == self.cfg.poses:
            self._last_progress_log = now
            log.info("event=progress complete=%d/%d s_per_pose=%.3f", completed,
                     self.cfg.poses, spp)

    def _write(self, capture: Capture) -> float:
        t0 = time.perf_counter()
        if self._writer is None:
            assert self._meta is not None
            self._writer = self._writer_factory(self.cfg.session_dir, self._meta, self.cfg)
        self._writer.write_capture(capture)
        return time.perf_counter() - t0

    def _finish(self, state: DaemonState, reason: str, pr: _Progress, *, park: bool,
                aborted: bool = False) -> SessionResult:
        self.stop.shutting_down()
        self.notifier.stopping(status=f"{state.value}: {reason}" if reason else state.value)
        self._status(force=True, state=DaemonState.STOPPING)
        try:
            self._drain(pr, None)  # the capture being written is finished and counted
        except Exception as exc:
            log.error("event=write_failed error=%r", describe(exc))
            if state is not DaemonState.FAILED:
                state, reason = DaemonState.FAILED, f"writing a capture: {describe(exc)}"
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None
        if self._writer is not None:
            writer, self._writer = self._writer, None
            try:
                writer.close()
            except Exception as exc:  # report it, keep closing the rig
                log.error("event=writer_close_failed error=%r", describe(exc))
                state, reason = DaemonState.FAILED, f"closing the segment: {describe(exc)}"
        self.rig.close(park=park)
        completed = len(pr.done)
        if state is DaemonState.DONE and completed < self.cfg.poses:
            state = DaemonState.STOPPED
        self._status(force=True, state=state, completed=completed, ok=pr.ok, failed=pr.failed,
                     next_index=first_missing(pr.done, self.cfg.poses), message=reason,
                     eta_s=None, bucket_counts=tuple(pr.counts))
        log.info("event=finished state=%s complete=%d/%d ok=%d failed=%d written=%d reason=%r",
                 state.value, completed, self.cfg.poses, pr.ok, pr.failed, pr.written, reason)
        # a second signal while closing still counts: it cut the park short
        aborted = aborted or self.stop.abort_requested
        return SessionResult(state, self.cfg.session_dir, self.cfg.poses, completed, pr.ok,
                             pr.failed, pr.written, reason, self.timing, aborted=aborted)


@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    """glibc's ``malloc_trim`` (None elsewhere)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        trim: Callable[[int], int] = libc.malloc_trim
    except (OSError, AttributeError):
        return None
    return trim


def release_free_memory() -> None:
    """Give memory that is free inside the C heap back to the OS.

    Every capture allocates and frees a few MB of differently sized buffers (frames,
    clouds, encoded messages); glibc keeps freed memory in the heap, so the resident size
    of a long run creeps up by several MB per 1,000 captures although nothing leaks.
    ``malloc_trim(0)`` (a few milliseconds) returns it; called every ``trim_every``
    captures it keeps the daemon's memory flat over hours.
    """
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


def _with_next(indices: Iterator[int], end: int) -> Iterator[tuple[int, int]]:
    """``(index, the index after it)`` for each of ``indices``, ``end`` after the last:
    a one-element look-ahead, so nothing but the iterator is held."""
    cur = next(indices, None)
    while cur is not None:
        nxt = next(indices, None)
        yield cur, end if nxt is None else nxt
        cur = nxt


def first_missing(done: Collection[int], planned: int) -> int:
    for i in range(planned):
        if i not in done:
            return i
    return planned


def _progress_bar(cfg: SessionConfig, initial: int) -> Any:
    if not cfg.progress:
        return None
    from tqdm import tqdm

    return tqdm(total=cfg.poses, initial=initial, unit="pose", desc=cfg.object_name,
                dynamic_ncols=True, file=sys.stderr, smoothing=0.05)


@contextlib.contextmanager
def _redirect_logging(enabled: bool) -> Iterator[None]:
    if not enabled:
        yield
        return
    from tqdm.contrib.logging import logging_redirect_tqdm

    with logging_redirect_tqdm():
        yield


# ------------------------------------------------------------------ live sessions
LIVE_SCHEDULE = "live"


class EpisodeError(DaemonError):
    """An episode cannot be opened or written (bad id, mismatch, disk trouble)."""


@dataclass(frozen=True)
class LiveSessionConfig:
    """One episode of ``nbv-capture serve``: a session whose poses the client chooses.

    Directory ``<out>/<object>/<episode_id>``; the session id *is* the episode id, so every
    capture message of the episode carries it (``topo_nbv_msgs/msg/Capture.session_id``)
    and the metadata repeats it as ``extra["episode_id"]``. Indices are 0, 1, 2, ... in
    the order of the client's ``capture`` requests; ``max_captures`` is the session's
    ``planned_poses``. A segment is finished (summary, footer) as soon as it holds
    ``captures_per_segment`` captures; with the default of 1 every acknowledged capture
    is in a finished segment, so killing the server between requests leaves a recording
    that verifies as it is.
    """

    object_name: str
    out_dir: Path
    episode_id: str
    seed: int = 0
    max_captures: int = 1000
    captures_per_segment: int = 1
    fsync: bool = True
    compression: str = "zstd"
    sim: bool = False
    attachments: Mapping[str, bytes] = field(default_factory=dict)
    extra: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from recordings.layout import is_valid_name

        if not is_valid_name(self.episode_id) or self.episode_id.startswith(".") \
                or len(self.episode_id) > 128:
            raise EpisodeError(f"episode id {self.episode_id!r} is not a valid directory name "
                               "([A-Za-z0-9._-], 1 to 128 characters, not starting with '.')")
        if self.max_captures < 1:
            raise EpisodeError(f"max_captures must be >= 1, got {self.max_captures}")
        if self.captures_per_segment < 1:
            raise EpisodeError(
                f"captures_per_segment must be >= 1, got {self.captures_per_segment}")

    @property
    def session_dir(self) -> Path:
        return Path(self.out_dir) / self.object_name / self.episode_id


@dataclass(frozen=True)
class RecordedCapture:
    """A capture of an episode as the server reports it (no cloud)."""

    index: int
    ok: bool
    goal_yaw_ticks: int
    goal_pitch_ticks: int
    yaw_ticks: int
    pitch_ticks: int
    point_count: int
    failure_reason: str = ""


class LiveSession:
    """Write the captures of one episode, resumably (the writer of ``serve``).

    :meth:`open` scans what is on disk with the tolerant reader, refuses another object,
    seed or rig (:class:`SessionMismatchError`), rebuilds a segment torn by a crash (as a
    resumed ``run`` does) and returns the complete captures. :meth:`write` records one
    capture durably (fsync'ed before it returns) under the next free index; a capture
    torn by a crash was never acknowledged, so its index is taken again.
    """

    def __init__(self, cfg: LiveSessionConfig, geometry: RigGeometry,
                 intrinsics: CameraIntrinsics | None) -> None:
        self.cfg = cfg
        self.geometry = geometry
        self.space = PoseSpace.from_rig(geometry)
        self.intrinsics = intrinsics
        self.captures: dict[int, RecordedCapture] = {}
        self._writer: Any = None
        self._started_ns = time.time_ns()
        self.last_segment: Path | None = None

    def build_meta(self) -> SessionMeta:
        from recordings.metadata import FORMAT_VERSION

        extra = {"sim": str(self.cfg.sim).lower(), "episode_id": self.cfg.episode_id,
                 "bucket_grid": f"{self.space.n_yaw}x{self.space.n_pitch}"}
        extra.update(self.cfg.extra)
        return SessionMeta(
            object_name=self.cfg.object_name, seed=self.cfg.seed,
            planned_poses=self.cfg.max_captures,
            software_version=f"topo-nbv-daemon {__version__}", format_version=FORMAT_VERSION,
            rig=self.geometry, intrinsics=self.intrinsics, schedule=LIVE_SCHEDULE,
            session_id=self.cfg.episode_id, started_ns=self._started_ns, extra=extra)

    @property
    def next_index(self) -> int:
        return max(self.captures, default=-1) + 1

    def open(self) -> list[RecordedCapture]:
        """Scan (and repair) the episode on disk; the complete captures, by index."""
        from recordings.reader import open_session

        d = self.cfg.session_dir
        try:
            if has_segments(d):
                session = open_session(d)
                check_compatible(session.meta, self.build_meta(), d)
                self._started_ns = session.meta.started_ns or self._started_ns
                for cap in session.captures(load_depth=False):
                    if cap.index in self.captures:
                        continue
                    self.captures[cap.index] = RecordedCapture(
                        cap.index, cap.ok, cap.goal_yaw_ticks, cap.goal_pitch_ticks,
                        cap.yaw_ticks, cap.pitch_ticks, int(cap.points_m.shape[0]),
                        cap.failure_reason)
                unfinished = tuple(seg.path for seg in session.report.segments
                                   if _needs_repair(seg))
                if unfinished:
                    repair_segments(unfinished, compression=self.cfg.compression)
        except OSError as exc:
            raise EpisodeError(f"cannot open episode {d}: {exc}") from exc
        return [self.captures[i] for i in sorted(self.captures)]

    def write(self, capture: Capture) -> Path:
        """Record ``capture`` (its index must be :attr:`next_index`); the segment path."""
        from recordings.writer import SessionWriter

        if capture.index != self.next_index:
            raise EpisodeError(f"capture index {capture.index} is not the next one "
                               f"({self.next_index})")
        if capture.index >= self.cfg.max_captures:
            raise EpisodeError(f"episode {self.cfg.episode_id} is full "
                               f"({self.cfg.max_captures} captures)")
        if self._writer is None:
            self._writer = SessionWriter(
                self.cfg.session_dir, self.build_meta(),
                captures_per_segment=self.cfg.captures_per_segment, fsync=self.cfg.fsync,
                compression=self.cfg.compression,
                attachments=dict(self.cfg.attachments) or None)
        self._writer.write_capture(capture)
        self.last_segment = self._writer.segment_path
        if self._writer.captures_in_segment >= self.cfg.captures_per_segment:
            # finish the segment now, not at the next capture: a server killed while it
            # waits for its client leaves only finished segments (nbv-rec verify accepts)
            self.close()
        self.captures[capture.index] = RecordedCapture(
            capture.index, capture.ok, capture.goal_yaw_ticks, capture.goal_pitch_ticks,
            capture.yaw_ticks, capture.pitch_ticks, int(capture.points_m.shape[0]),
            capture.failure_reason)
        assert self.last_segment is not None
        return self.last_segment

    def read(self, index: int) -> Capture:
        """A capture of this episode back from the recording (with its cloud)."""
        from recordings.reader import open_session

        if index not in self.captures:
            raise EpisodeError(f"episode {self.cfg.episode_id} has no capture {index}")
        for cap in open_session(self.cfg.session_dir).captures(load_depth=False):
            if cap.index == index:
                return cap
        raise EpisodeError(f"capture {index} of episode {self.cfg.episode_id} is not "
                           "readable")

    def close(self) -> None:
        """Finish the segment being written (summary and footer). Idempotent."""
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.close()
