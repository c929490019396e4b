"""The sampling loop: visit the schedule's poses with a :class:`~daemon.rig.Rig` and
record every one of them, resumably (what is on disk and the resume repair:
:mod:`daemon.session.resume`; stopping: :mod:`daemon.session.stop`).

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
"""

from __future__ import annotations

import itertools
import logging
import os
import time
from collections.abc import Collection, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from daemon import __version__
from daemon.notify import SdNotifier
from daemon.rig import Rig, describe
from daemon.schedule import GENERATOR_NAME, PoseSchedule, PoseSpace, remaining_indices
from daemon.session.config import SessionConfig
from daemon.session.memory import release_free_memory
from daemon.session.progress import progress_bar, redirect_logging
from daemon.session.result import LoopTiming, SessionResult
from daemon.session.resume import (
    ExistingSession,
    SessionMismatchError,
    check_compatible,
    repair_segments,
    scan_session,
)
from daemon.session.stop import AbortNow, StopRequest
from daemon.session.writer import CaptureWriter, WriterFactory, default_writer_factory
from daemon.status import DaemonState, StatusSnapshot, status_path, write_status
from recordings.rig import RigGeometry
from recordings.types import CameraIntrinsics, Capture, SessionMeta

log = logging.getLogger("daemon.session")  # one logger for the session modules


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
        bar = progress_bar(cfg, len(pr.done))
        try:
            with redirect_logging(cfg.progress):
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
