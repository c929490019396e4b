"""One pass over a session (or a single segment) collecting what ``info``/``verify`` show.

Only the small capture messages are decoded (clouds and depth frames are not), so a
survey is cheap in memory: a few integers per capture.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from recordings.layout import list_segments, segment_number
from recordings.mcapio import Damage, IncompleteCapture, SegmentScan
from recordings.schemas import STATUS_OK
from recordings.types import SessionMeta


@dataclass(frozen=True)
class CaptureSummary:
    index: int
    ok: bool
    goal_yaw_ticks: int
    goal_pitch_ticks: int
    yaw_ticks: int
    pitch_ticks: int
    reached_tolerance: bool
    move_duration_s: float
    stamp_ns: int
    point_count: int
    segment: Path


@dataclass(frozen=True)
class AttachmentInfo:
    name: str
    media_type: str
    size_bytes: int


@dataclass
class SegmentSurvey:
    path: Path
    size_bytes: int
    finalized: bool
    captures: int
    failed: int
    incomplete: list[IncompleteCapture]
    damage: list[Damage]
    topic_counts: dict[str, int]
    topic_schemas: dict[str, str]
    chunks: int
    compressions: list[str]
    first_stamp_ns: int | None
    last_stamp_ns: int | None
    statistics_mismatch: str | None = None  # summary statistics disagree with the data

    @property
    def ok(self) -> bool:
        return (self.finalized and not self.damage and not self.incomplete
                and self.statistics_mismatch is None)


@dataclass
class Survey:
    """Everything found in one session directory or one segment file."""

    path: Path
    is_file: bool
    meta: SessionMeta | None
    metadata: dict[str, dict[str, str]]
    attachments: list[AttachmentInfo]
    segments: list[SegmentSurvey]
    captures: list[CaptureSummary] = field(default_factory=list)
    validated_crcs: bool = False

    @property
    def size_bytes(self) -> int:
        return sum(s.size_bytes for s in self.segments)

    @property
    def n_ok(self) -> int:
        return sum(1 for c in self.captures if c.ok)

    @property
    def n_failed(self) -> int:
        return sum(1 for c in self.captures if not c.ok)

    @property
    def incomplete(self) -> list[IncompleteCapture]:
        return [i for s in self.segments for i in s.incomplete]

    @property
    def damage(self) -> list[Damage]:
        return [d for s in self.segments for d in s.damage]

    @property
    def topic_counts(self) -> dict[str, int]:
        total: Counter[str] = Counter()
        for s in self.segments:
            total.update(s.topic_counts)
        return dict(sorted(total.items()))

    @property
    def topic_schemas(self) -> dict[str, str]:
        out: dict[str, str] = {}
        for s in self.segments:
            for t, name in s.topic_schemas.items():
                out.setdefault(t, name)
        return dict(sorted(out.items()))

    def duplicates(self) -> dict[int, list[Path]]:
        """Indices recorded completely more than once -> the segments holding them."""
        where: dict[int, list[Path]] = {}
        for c in self.captures:
            where.setdefault(c.index, []).append(c.segment)
        return {i: p for i, p in sorted(where.items()) if len(p) > 1}

    def missing(self) -> list[int]:
        """Gaps among the recorded indices (from 0 for a session, from the first for a file)."""
        if not self.captures:
            return []
        present = {c.index for c in self.captures}
        lo = min(present) if self.is_file else 0
        return [i for i in range(lo, max(present) + 1) if i not in present]

    @property
    def first_stamp_ns(self) -> int | None:
        stamps = [s.first_stamp_ns for s in self.segments if s.first_stamp_ns is not None]
        return min(stamps) if stamps else None

    @property
    def last_stamp_ns(self) -> int | None:
        stamps = [s.last_stamp_ns for s in self.segments if s.last_stamp_ns is not None]
        return max(stamps) if stamps else None


def _statistics_mismatch(scan: SegmentScan) -> str | None:
    """The scan's statistics mismatch unless it is already reported as damage."""
    text = scan.statistics_mismatch
    if text is None or any(d.detail == text for d in scan.damage):
        return None
    return text


def survey_segment(path: Path, captures: list[CaptureSummary],
                   *, validate_crcs: bool = True) -> tuple[SegmentSurvey, SegmentScan]:
    scan = SegmentScan(path, validate_crcs=validate_crcs).open()
    for g in scan.groups():
        m = g.capture_msg
        captures.append(CaptureSummary(
            index=g.index,
            ok=int(m.status) == STATUS_OK,
            goal_yaw_ticks=int(m.goal_yaw_ticks),
            goal_pitch_ticks=int(m.goal_pitch_ticks),
            yaw_ticks=int(m.yaw_ticks),
            pitch_ticks=int(m.pitch_ticks),
            reached_tolerance=bool(m.reached_tolerance),
            move_duration_s=float(m.move_duration_s),
            stamp_ns=g.stamp_ns,
            point_count=int(m.point_count),
            segment=path,
        ))
    seg = SegmentSurvey(
        path=path,
        size_bytes=scan.size_bytes,
        finalized=scan.finalized,
        captures=scan.captures_complete,
        failed=scan.captures_failed,
        incomplete=list(scan.incomplete),
        damage=list(scan.damage),
        topic_counts=dict(scan.topic_counts),
        topic_schemas=dict(scan.topic_schemas),
        chunks=scan.chunk_count,
        compressions=sorted(scan.compressions),
        first_stamp_ns=scan.first_stamp_ns,
        last_stamp_ns=scan.last_stamp_ns,
        statistics_mismatch=_statistics_mismatch(scan),
    )
    return seg, scan


def survey(path: Path, *, validate_crcs: bool = True) -> Survey:
    """Survey a session directory or one segment file.

    Raises :class:`NotMcapError` / :class:`FormatError` (naming the file) like the reader.
    """
    p = Path(path)
    is_file = p.is_file()
    paths = [p] if is_file else list_segments(p)
    out = Survey(path=p, is_file=is_file, meta=None, metadata={}, attachments=[],
                 segments=[], validated_crcs=validate_crcs)
    for seg_path in paths:
        seg, scan = survey_segment(seg_path, out.captures, validate_crcs=validate_crcs)
        out.segments.append(seg)
        if out.meta is None and scan.meta is not None:
            out.meta = scan.meta
            out.metadata = dict(scan.metadata)
            out.attachments = [AttachmentInfo(a.name, a.media_type, len(a.data))
                               for a in scan.attachments]
    return out


def segment_label(path: Path) -> str:
    n = segment_number(path)
    return path.name if n is None else f"{n:05d}"
