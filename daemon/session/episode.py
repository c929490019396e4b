"""The episodes of ``nbv-capture serve``: sessions whose poses the client chooses,
written capture by capture (:class:`LiveSession`), resumably."""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from daemon import __version__
from daemon.errors import DaemonError
from daemon.schedule import PoseSpace
from daemon.session.resume import check_compatible, has_segments, needs_repair, repair_segments
from recordings.rig import RigGeometry
from recordings.types import CameraIntrinsics, Capture, SessionMeta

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
                                   if needs_repair(seg))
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
