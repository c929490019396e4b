"""``ls``: objects / sessions / segments / captures / size / time span.

Finalized segments are counted from their MCAP summary (a seek to the end of the file);
segments without a footer are scanned (see :mod:`recordings.mcapio`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import SeekingReader

from recordings.errors import RecordingError
from recordings.leftovers import Leftover, find_leftovers
from recordings.mcapio import SegmentScan
from recordings.reader import find_sessions
from recordings.schemas import TOPIC_CAPTURE


@dataclass(frozen=True)
class SegmentListing:
    path: Path
    size_bytes: int
    captures: int
    finalized: bool
    start_ns: int | None
    end_ns: int | None
    error: str = ""  # why the segment could not be read at all


@dataclass
class SessionListing:
    object_name: str
    session_id: str
    session_dir: Path
    planned_poses: int | None
    segments: list[SegmentListing] = field(default_factory=list)
    leftovers: list[Leftover] = field(default_factory=list)  # .torn copies and the like

    @property
    def captures(self) -> int:
        return sum(s.captures for s in self.segments)

    @property
    def leftover_bytes(self) -> int:
        return sum(x.size_bytes for x in self.leftovers)

    @property
    def size_bytes(self) -> int:
        return sum(s.size_bytes for s in self.segments)

    @property
    def start_ns(self) -> int | None:
        v = [s.start_ns for s in self.segments if s.start_ns is not None]
        return min(v) if v else None

    @property
    def end_ns(self) -> int | None:
        v = [s.end_ns for s in self.segments if s.end_ns is not None]
        return max(v) if v else None

    @property
    def finalized(self) -> bool:
        return all(s.finalized for s in self.segments)


@dataclass
class Listing:
    root: Path
    sessions: list[SessionListing]

    def captures_per_object(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for s in self.sessions:
            out[s.object_name] = out.get(s.object_name, 0) + s.captures
        return dict(sorted(out.items()))


def _from_summary(path: Path) -> SegmentListing | None:
    """Counts from the summary of a finalized file; None if there is none to trust."""
    try:
        with path.open("rb") as f:
            summary = SeekingReader(f).get_summary()
    except Exception:  # no/bad footer or summary: the caller scans the file instead
        return None
    if summary is None or summary.statistics is None:
        return None
    stats = summary.statistics
    ids = [c.id for c in summary.channels.values() if c.topic == TOPIC_CAPTURE.name]
    n = sum(stats.channel_message_counts.get(i, 0) for i in ids)
    return SegmentListing(path, path.stat().st_size, n, True,
                          stats.message_start_time if n else None,
                          stats.message_end_time if n else None)


def list_segment(path: Path) -> SegmentListing:
    quick = _from_summary(path)
    if quick is not None:
        return quick
    try:
        with SegmentScan(path) as scan:
            for _ in scan.groups():
                pass
    except RecordingError as exc:
        size = path.stat().st_size if path.exists() else 0
        return SegmentListing(path, size, 0, False, None, None, error=str(exc))
    return SegmentListing(path, scan.size_bytes, scan.captures_complete, scan.finalized,
                          scan.first_stamp_ns, scan.last_stamp_ns)


def _planned(segments: tuple[Path, ...]) -> int | None:
    for p in segments:
        try:
            with SegmentScan(p) as scan:
                if scan.meta is not None:
                    return scan.meta.planned_poses
        except RecordingError:
            continue
    return None


def list_recordings(root: Path) -> Listing:
    sessions = []
    for ref in find_sessions(Path(root)):
        s = SessionListing(ref.object_name, ref.session_id, ref.session_dir,
                           _planned(ref.segments))
        s.segments = [list_segment(p) for p in ref.segments]
        s.leftovers = find_leftovers(ref.session_dir)
        sessions.append(s)
    return Listing(Path(root), sessions)
