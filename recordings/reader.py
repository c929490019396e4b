"""The reader used by the trainer and the CLI: typed captures, streamed, damage-tolerant.

``open_session(dir).captures()`` yields every complete capture of every segment in order
and skips (and reports in :attr:`SessionReader.report`) incomplete captures and damaged
parts. Memory stays bounded by one capture: files are read record by record.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from recordings.convert import capture_from_messages
from recordings.errors import FormatError, NotASessionError, RecordingError
from recordings.layout import SessionRef, find_session_dirs, list_segments
from recordings.mcapio import Damage, DamageKind, IncompleteCapture, RawGroup, SegmentScan
from recordings.schemas import TOPIC_CAMERA_INFO, TOPIC_CLOUD, TOPIC_DEPTH
from recordings.types import Capture, SessionMeta

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DuplicateCapture:
    """A capture index recorded completely more than once."""

    index: int
    path: Path  # the segment holding this (later) copy
    first_path: Path  # the segment holding the first complete copy
    skipped: bool  # True when the reader dropped it (``dedupe=True``)


@dataclass(frozen=True)
class UndecodableCapture:
    path: Path
    index: int
    reason: str


@dataclass
class SegmentReport:
    """What one pass found in one segment."""

    path: Path
    size_bytes: int
    finalized: bool
    captures: int  # complete captures (OK and FAILED)
    failed: int  # of which status FAILED
    incomplete: list[IncompleteCapture] = field(default_factory=list)
    damage: list[Damage] = field(default_factory=list)
    undecodable: list[UndecodableCapture] = field(default_factory=list)
    first_stamp_ns: int | None = None
    last_stamp_ns: int | None = None

    @property
    def ok(self) -> bool:
        return self.finalized and not self.damage and not self.incomplete and not self.undecodable


@dataclass
class ReadReport:
    """What a full pass over a session skipped or found suspicious."""

    segments: list[SegmentReport] = field(default_factory=list)
    duplicates: list[DuplicateCapture] = field(default_factory=list)
    complete: bool = False  # the pass reached the end of the last segment

    @property
    def captures(self) -> int:
        return sum(s.captures for s in self.segments)

    @property
    def incomplete_captures(self) -> list[IncompleteCapture]:
        return [i for s in self.segments for i in s.incomplete]

    @property
    def damaged_segments(self) -> list[Path]:
        return [s.path for s in self.segments if s.damage]

    @property
    def damage(self) -> list[Damage]:
        return [d for s in self.segments for d in s.damage]

    @property
    def ok(self) -> bool:
        return self.complete and all(s.ok for s in self.segments) and not self.duplicates


def _decode_group(scan: SegmentScan, group: RawGroup, load_depth: bool) -> Capture:
    topics = group.by_topic()

    def dec(name: str) -> object | None:
        raw = topics.get(name)
        return None if raw is None else scan.decode(raw)

    return capture_from_messages(
        group.capture_msg,
        dec(TOPIC_CLOUD.name),
        dec(TOPIC_DEPTH.name) if load_depth else None,
        dec(TOPIC_CAMERA_INFO.name),
    )


def _iter_segment(
    scan: SegmentScan, load_depth: bool, undecodable: list[UndecodableCapture]
) -> Iterator[Capture]:
    for group in scan.groups():
        try:
            capture = _decode_group(scan, group, load_depth)
        except Exception as exc:  # untrusted bytes that passed framing: skip, report
            log.warning("%s: capture %d cannot be decoded: %s", scan.path, group.index, exc)
            undecodable.append(UndecodableCapture(scan.path, group.index, repr(exc)))
            continue
        yield capture


def _segment_report(scan: SegmentScan, undecodable: list[UndecodableCapture]) -> SegmentReport:
    return SegmentReport(
        path=scan.path,
        size_bytes=scan.size_bytes,
        finalized=scan.finalized,
        captures=scan.captures_complete - len(undecodable),
        failed=scan.captures_failed,
        incomplete=list(scan.incomplete),
        damage=list(scan.damage),
        undecodable=list(undecodable),
        first_stamp_ns=scan.first_stamp_ns,
        last_stamp_ns=scan.last_stamp_ns,
    )


def read_file(path: Path, *, load_depth: bool = False,
              validate_crcs: bool = True) -> Iterator[Capture]:
    """Complete captures of one segment file, in file order.

    Raises :class:`NotMcapError` / :class:`FormatError` (naming the file) at call time
    for a file that is not MCAP / not a topo-nbv recording; damage never raises.
    """
    scan = SegmentScan(Path(path), validate_crcs=validate_crcs).open()
    return _iter_segment(scan, load_depth, [])


class SessionReader:
    """A session on disk: its metadata, segments and captures.

    Construct with :func:`open_session`.
    """

    def __init__(self, session_dir: Path, segments: list[Path], meta: SessionMeta,
                 *, validate_crcs: bool = True) -> None:
        self.session_dir = session_dir
        self.segments = segments
        self.meta = meta
        self.validate_crcs = validate_crcs
        self._report: ReadReport | None = None

    def captures(self, load_depth: bool = False, dedupe: bool = False) -> Iterator[Capture]:
        """Every complete capture, segment by segment, in recording order.

        ``load_depth`` also decodes the raw depth frames (``Capture.depth``; otherwise
        None). ``dedupe`` drops later complete copies of an index already yielded. The
        :attr:`report` of this pass is final once the iterator is exhausted.
        """
        report = ReadReport()
        seen: dict[int, Path] = {}
        for path in self.segments:
            scan = SegmentScan(path, validate_crcs=self.validate_crcs).open()
            undecodable: list[UndecodableCapture] = []
            try:
                if scan.meta is not None:
                    self._check_same_session(path, scan.meta)
                for capture in _iter_segment(scan, load_depth, undecodable):
                    first = seen.get(capture.index)
                    if first is not None:
                        report.duplicates.append(
                            DuplicateCapture(capture.index, path, first, skipped=dedupe)
                        )
                        if dedupe:
                            continue
                    else:
                        seen[capture.index] = path
                    yield capture
            finally:
                scan.close()
                report.segments.append(_segment_report(scan, undecodable))
                self._report = report
        report.complete = True
        self._report = report

    def _check_same_session(self, path: Path, meta: SessionMeta) -> None:
        if (meta.object_name, meta.session_id) != (self.meta.object_name, self.meta.session_id):
            raise FormatError(
                f"{path} belongs to session {meta.session_id!r} of object "
                f"{meta.object_name!r}, not to {self.meta.session_id!r} of "
                f"{self.meta.object_name!r}"
            )

    @property
    def report(self) -> ReadReport:
        """Report of the last pass of :meth:`captures`; runs a pass if none finished."""
        if self._report is None or not self._report.complete:
            for _ in self.captures():
                pass
        assert self._report is not None
        return self._report

    def completed_indices(self) -> set[int]:
        """Indices of every complete capture (for resuming a session)."""
        return {c.index for c in self.captures()}

    def attachments(self) -> dict[str, bytes]:
        """The attachments (firmware config files, ground truth mesh), each from the first
        segment where its CRC holds (every segment carries them; one whose copy is
        damaged does not lose it)."""
        out: dict[str, bytes] = {}
        names: set[str] | None = None  # what an undamaged segment holds
        for path in self.segments:
            try:
                with SegmentScan(path) as scan:
                    for a in scan.attachments:
                        out.setdefault(a.name, bytes(a.data))
                    damaged = any(d.kind is DamageKind.CRC for d in scan.damage)
                    if not damaged and (scan.attachments or scan.meta is not None):
                        names = {a.name for a in scan.attachments}
            except RecordingError:
                continue
            if names is not None and names <= set(out):
                break
        return out


def _read_meta(path: Path) -> SessionMeta | None:
    with SegmentScan(path) as scan:
        return scan.meta


def open_session(session_dir: Path, *, validate_crcs: bool = True) -> SessionReader:
    """Open a session directory (or a single segment file, read as a one-file session).

    Raises :class:`NotASessionError` if there are no segment files,
    :class:`NotMcapError` / :class:`FormatError` naming the file at fault, and
    :class:`FormatError` if no segment has readable session metadata.
    """
    p = Path(session_dir)
    if p.is_file():
        segments = [p]
    else:
        if not p.exists():
            raise NotASessionError(f"{p}: no such file or directory")
        segments = list_segments(p)
        if not segments:
            raise NotASessionError(f"{p}: no segment-NNNNN.mcap files (not a session directory)")
    for seg in segments:
        meta = _read_meta(seg)
        if meta is not None:
            return SessionReader(p, segments, meta, validate_crcs=validate_crcs)
    raise FormatError(
        f"{p}: no segment has readable session metadata "
        f"({len(segments)} segment(s), all damaged before their metadata)"
    )


def find_sessions(root: Path) -> list[SessionRef]:
    """Every session under ``root`` (``root`` may itself be a session directory).

    Object name and session id come from the first segment's metadata (directory names
    if it is unreadable).
    """
    refs: list[SessionRef] = []
    for d in find_session_dirs(Path(root)):
        segments = list_segments(d)
        object_name, session_id = d.parent.name, d.name
        for seg in segments:
            try:
                meta = _read_meta(seg)
            except RecordingError:
                continue
            if meta is not None:
                object_name, session_id = meta.object_name, meta.session_id
                break
        refs.append(SessionRef(object_name, session_id, d, tuple(segments)))
    return sorted(refs, key=lambda r: (r.object_name, r.session_id, str(r.session_dir)))
