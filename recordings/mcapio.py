"""Tolerant, streaming, record-level reading of one segment file.

This is the one place that parses MCAP framing. It reads the file front to back, one
record at a time (never more than one record, i.e. one capture's chunk, in memory),
checks every record's length against the file size before reading it, and stops at the
first framing damage it cannot step over (a torn record, a file without footer). Record
bodies are parsed with the ``mcap`` library's record classes.

What is read is verified by default (``validate_crcs=True``): every chunk's CRC of its
uncompressed records (a flipped byte inside a zstd chunk usually still decompresses,
and zstd frames carry no checksum of their own), every attachment's CRC, the
``crc32`` seal of this package's metadata records, the data-section and summary CRCs.
A damaged record in the middle (CRC mismatch, undecompressable chunk, malformed
metadata) is reported and skipped: records are self-delimiting. When the framing
itself is broken (a length runs past the end, an unknown opcode) in a finalized file,
reading resumes at the next chunk listed in the (CRC-checked) summary's chunk index.

Schemas and channels are taken from any chunk that carries them (this package's
writer repeats them in every chunk) or, failing that, from the summary section, so a
damaged first chunk loses only its own capture.

Captures are assembled from the messages in file order: every message of a capture
carries the capture index as its MCAP sequence number and the capture message comes
last; a group is complete only when its capture message arrived and every topic that
message promises (see :func:`recordings.convert.required_topics`) is present.
"""

from __future__ import annotations

import enum
import io
import logging
import struct
import zlib
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
    Statistics,
)
from mcap.stream_reader import CRCValidationError, breakup_chunk

from recordings.convert import required_topics
from recordings.errors import FormatError, MetadataError, NotMcapError, RecordingError
from recordings.metadata import (
    LIBRARY_PREFIX,
    META_RECOVERED,
    META_RIG,
    META_SEGMENT,
    META_SESSION,
    SEAL_KEY,
    SegmentInfo,
    parse_segment_record,
    parse_session_meta,
    seal_mismatch,
)
from recordings.ros2 import Decoders
from recordings.schemas import CAPTURE, STATUS_OK, TOPIC_CAPTURE
from recordings.types import SessionMeta

log = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"
RECORD_HEAD = 9  # opcode (1) + length (8)
RECORD_LIMIT = 1 << 30  # a record longer than 1 GiB is corruption, not a capture
FOOTER_RECORD = RECORD_HEAD + 20  # opcode, length, summary_start, summary_offset_start, crc
_KNOWN_OPCODES = frozenset(int(o) for o in Opcode)


class DamageKind(enum.Enum):
    """What is wrong with a segment (a segment may have several)."""

    NO_FOOTER = "no_footer"  # ends cleanly after a record: the writer did not finish
    TRUNCATED = "truncated"  # ends inside a record: torn write
    CRC = "crc"  # a CRC does not match
    CORRUPT = "corrupt"  # a record is malformed


@dataclass(frozen=True)
class Damage:
    path: Path
    offset: int  # byte offset of the offending record
    kind: DamageKind
    detail: str

    def describe(self) -> str:
        return f"{self.path}: {self.kind.value} at byte {self.offset}: {self.detail}"


class DropCause(enum.Enum):
    """Why a capture was not delivered (the short name used in reports)."""

    TORN = "torn"  # its chunk runs past the end of the file (the capture in flight)
    CRC = "crc"  # its chunk's CRC does not match: the bytes are not what was written
    CORRUPT = "corrupt"  # its chunk cannot be decompressed or parsed
    PARTIAL = "partial"  # some of its messages are missing (or its capture message)
    NO_CHANNEL = "no_channel"  # its messages use a channel whose record is lost


@dataclass(frozen=True)
class IncompleteCapture:
    """A capture whose messages were only partly recorded or are damaged (skipped)."""

    path: Path
    index: int | None  # None: unknown (the chunk holding it is torn or unreadable)
    offset: int
    topics: tuple[str, ...]  # topics that were present
    reason: str
    cause: DropCause = DropCause.PARTIAL
    claimed_index: int | None = None  # the index a damaged chunk's messages claim (unsure)

    def label(self) -> str:
        if self.index is not None:
            return str(self.index)
        if self.claimed_index is not None:
            return f"{self.claimed_index}?"
        return "?"


@dataclass(frozen=True)
class RawMessage:
    topic: str
    schema: Schema | None
    channel: Channel
    message: Message


@dataclass(frozen=True)
class RawGroup:
    """The undecoded messages of one complete capture, plus its decoded capture message."""

    path: Path
    index: int
    offset: int
    messages: tuple[RawMessage, ...]
    capture_msg: Any

    def by_topic(self) -> dict[str, RawMessage]:
        return {m.topic: m for m in self.messages}

    @property
    def stamp_ns(self) -> int:
        return int(self.messages[-1].message.log_time)


@dataclass
class _Pending:
    index: int
    offset: int
    messages: list[RawMessage]
    broken: str | None = None  # a message of this capture is on a lost channel


def _opname(opcode: int) -> str:
    try:
        return Opcode(opcode).name
    except ValueError:
        return f"opcode 0x{opcode:02x}"


class SegmentScan:
    """One streaming pass over a segment. Use :meth:`open`, then iterate :meth:`groups`.

    Attributes are filled as the pass goes; they are final once :attr:`done` is True.
    ``open`` raises :class:`NotMcapError` for a file that is not MCAP and
    :class:`FormatError` for an MCAP file that is not a topo-nbv recording (or of a newer
    format version); damage never raises, it is recorded in :attr:`damage`.
    """

    def __init__(self, path: Path, *, validate_crcs: bool = True) -> None:
        self.path = Path(path)
        self.validate_crcs = validate_crcs
        self.size_bytes = 0
        self.header: Header | None = None
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: list[Attachment] = []
        self.meta: SessionMeta | None = None
        self.segment_info: SegmentInfo | None = None
        self.damage: list[Damage] = []
        self.incomplete: list[IncompleteCapture] = []
        self.finalized = False
        self.statistics: Statistics | None = None
        self.topic_counts: Counter[str] = Counter()
        self.topic_schemas: dict[str, str] = {}
        self.chunk_count = 0
        self.compressions: set[str] = set()
        self.captures_complete = 0
        self.captures_failed = 0
        self.first_stamp_ns: int | None = None
        self.last_stamp_ns: int | None = None
        self.done = False
        self._f: IO[bytes] | None = None
        self._records: Iterator[tuple[int, int, bytes, bytes]] | None = None
        self._pushback: tuple[int, int, bytes, bytes] | None = None
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._decoders = Decoders()
        self._data_crc = zlib.crc32(MAGIC)
        self._summary_crc = 0
        self._in_summary = False
        self._resync_from: int | None = None
        self._prev_off: int | None = None  # start of the record before the last yielded
        self._last_off: int | None = None  # start of the last record yielded
        self._last_resync = -1
        self.statistics_mismatch: str | None = None
        # from the summary section of a finalized file (loaded at open, CRC-checked)
        self._summary_loaded = False
        self._summary_schemas: dict[int, Schema] = {}
        self._summary_channels: dict[int, Channel] = {}
        self._summary_chunk_starts: list[int] = []
        self._resynced = False

    # ------------------------------------------------------------ lifecycle
    def __enter__(self) -> SegmentScan:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def open(self) -> SegmentScan:
        """Read the magic, the header and the metadata/attachment preamble."""
        try:
            return self._open()
        except BaseException:
            self.close()
            raise

    def _open(self) -> SegmentScan:
        try:
            self._f = self.path.open("rb")
            self.size_bytes = self.path.stat().st_size
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot read: {exc.strerror or exc}") from exc
        start = self._f.read(len(MAGIC))
        if len(start) == len(MAGIC) and start != MAGIC and _damaged_magic(start):
            # one or two flipped bytes in the magic of an otherwise framed file
            self._add_damage(0, DamageKind.CORRUPT, f"the MCAP magic is damaged ({start!r})")
            start = MAGIC
        if start == MAGIC:
            self._load_summary()
        if start != MAGIC:
            if len(start) < len(MAGIC) and MAGIC.startswith(start):
                what = "is empty" if not start else "ends inside the MCAP magic"
                self._add_damage(0, DamageKind.TRUNCATED, f"file {what}")
                self._finish()
                return self
            raise NotMcapError(
                f"{self.path}: not an MCAP file (starts with {start[:8]!r}, "
                f"expected the MCAP magic {MAGIC!r})"
            )
        self._records = self._raw_records()
        first = next(self._records, None)
        if first is None:
            self._finish()
            return self
        off, opcode, _, body = first
        rec: tuple[int, int, bytes, bytes] | None = first
        if opcode != Opcode.HEADER:
            if not self._resynced:
                self._add_damage(off, DamageKind.CORRUPT, f"first record is "
                                 f"{_opname(opcode)}, not a Header")
                self._finish()
                return self
            # the framing resumed past a damaged header: ``first`` is already the next
        else:
            header = self._parse(off, opcode, body)
            if isinstance(header, Header):
                self.header = header
            rec = next(self._records, None)
        # a malformed header is damage; the records after it are still framed. (Plain
        # next() calls: wrapping the generator in another one would close it with it.)
        while rec is not None:
            off, opcode, _, body = rec
            if opcode not in (Opcode.METADATA, Opcode.ATTACHMENT):
                self._pushback = rec
                break
            self._handle_preamble(off, opcode, body)
            rec = next(self._records, None)
        self._drop_unsealed()
        missing = META_SESSION not in self.metadata or META_RIG not in self.metadata
        if self.validate_crcs and missing and (self.damage or self._sealed):
            self._rescue_metadata()
        self._check_format()
        if self.done or (self._pushback is None and self.damage):
            self._finish()
        return self

    # ------------------------------------------------------------ checks
    def _check_format(self) -> None:
        self._drop_unsealed()
        session = self.metadata.get(META_SESSION)
        rig = self.metadata.get(META_RIG)
        if session is not None and (rig is not None or not self.damage):
            try:
                self.meta = parse_session_meta(str(self.path), session, rig)
            except MetadataError as exc:
                if not (self.damage or self._sealed):
                    raise
                # a damaged record of ours: the session's metadata comes from elsewhere
                self._add_damage(0, DamageKind.CORRUPT, f"session metadata unusable: {exc}")
                return
            seg = self.metadata.get(META_SEGMENT)
            self.segment_info = parse_segment_record(seg) if seg is not None else None
            return
        ours = self.header is None or self.header.library.startswith(LIBRARY_PREFIX)
        if self.damage and (ours or session is not None):
            return  # our file, damaged inside its metadata: damage, not a format error
        if ours and (self.metadata or self.attachments):
            # written by this package, yet its session record is gone (e.g. its name was
            # hit): damage, the session's metadata comes from another segment
            self._add_damage(0, DamageKind.CORRUPT, f"no '{META_SESSION}' metadata record "
                             f"(records present: {', '.join(sorted(self.metadata)) or 'none'})")
            return
        profile = self.header.profile if self.header is not None else "?"
        library = self.header.library if self.header is not None else "?"
        raise FormatError(
            f"{self.path}: MCAP file but not a topo-nbv recording: no '{META_SESSION}' "
            f"metadata record before the data (profile {profile!r}, written by {library!r})"
        )

    @property
    def _sealed(self) -> bool:
        return any(SEAL_KEY in rec for name, rec in self.metadata.items()
                   if name.startswith("topo_nbv.") and name != META_RECOVERED)

    def _drop_unsealed(self) -> None:
        """In a file whose records carry seals, one without is damaged (a flipped length
        inside it moved its keys): dropped like a record whose seal does not match."""
        if not (self.validate_crcs and self._sealed):
            return
        for name in [n for n, rec in self.metadata.items()
                     if n in (META_SESSION, META_RIG, META_SEGMENT) and SEAL_KEY not in rec]:
            del self.metadata[name]
            self._add_damage(0, DamageKind.CRC, f"metadata record {name!r} has lost its "
                             f"{SEAL_KEY} seal (record ignored)")

    @property
    def ours(self) -> bool:
        """Written by this package (its header's library), as far as the header says."""
        return self.header is not None and self.header.library.startswith(LIBRARY_PREFIX)

    def _handle_preamble(self, off: int, opcode: int, body: bytes) -> bool:
        rec = self._parse(off, opcode, body)
        if rec is None:
            self.request_resync(off)
            return False
        self._handle_side_record(off, body, rec)
        return True

    def _handle_side_record(self, off: int, body: bytes, rec: object) -> None:
        if isinstance(rec, Metadata):
            data = dict(rec.metadata)
            if self.validate_crcs:
                bad = seal_mismatch(rec.name, data)
                if bad is not None:
                    self._add_damage(off, DamageKind.CRC, f"metadata record {rec.name!r}: {bad} "
                                     "(record ignored)")
                    return
            old = self.metadata.get(rec.name)
            if old is None:
                self.metadata[rec.name] = data
            elif SEAL_KEY in data and SEAL_KEY not in old and self.validate_crcs:
                # the earlier record lost its seal key (a flip in it): the sealed copy wins
                self.metadata[rec.name] = data
                self._add_damage(off, DamageKind.CRC, f"metadata record {rec.name!r}: an "
                                 f"earlier copy has lost its {SEAL_KEY} seal (this copy used)")
        elif isinstance(rec, Attachment):
            if self.validate_crcs:
                (stored,) = struct.unpack("<I", body[-4:])
                actual = zlib.crc32(body[:-4])
                if stored not in (0, actual):
                    self._add_damage(off, DamageKind.CRC, f"attachment {rec.name!r}: CRC "
                                     f"{actual:08x} != stored {stored:08x}")
                    return
            self.attachments.append(rec)

    def _add_damage(self, offset: int, kind: DamageKind, detail: str) -> None:
        d = Damage(self.path, offset, kind, detail)
        log.info("%s", d.describe())
        self.damage.append(d)

    def _finish(self) -> None:
        self.done = True
        self.close()

    # ------------------------------------------------------------ framing
    def _load_summary(self) -> None:
        """Schemas, channels and chunk offsets from the summary of a finalized file.

        Only a summary whose footer is intact and whose CRC matches is used (it is a
        second copy of what the data section holds, used where that is damaged).
        """
        f = self._f
        assert f is not None
        size = self.size_bytes
        if size < 2 * len(MAGIC) + FOOTER_RECORD:
            return
        try:
            footer_off = size - len(MAGIC) - FOOTER_RECORD
            f.seek(footer_off)
            tail = f.read(FOOTER_RECORD + len(MAGIC))
            if len(tail) != FOOTER_RECORD + len(MAGIC) or tail[-len(MAGIC):] != MAGIC:
                return
            opcode, length = struct.unpack("<BQ", tail[:RECORD_HEAD])
            if opcode != Opcode.FOOTER or length != 20:
                return
            summary_start, _, summary_crc = struct.unpack("<QQI", tail[RECORD_HEAD:FOOTER_RECORD])
            if not len(MAGIC) < summary_start < footer_off:
                return
            f.seek(summary_start)
            data = f.read(footer_off - summary_start)
            if summary_crc == 0 or zlib.crc32(tail[:RECORD_HEAD + 16], zlib.crc32(data)) \
                    != summary_crc:
                return  # no CRC to trust it by, or damaged: not used
            schemas: dict[int, Schema] = {}
            channels: dict[int, Channel] = {}
            starts: list[int] = []
            pos = 0
            while pos + RECORD_HEAD <= len(data):
                op, n = struct.unpack("<BQ", data[pos:pos + RECORD_HEAD])
                body = data[pos + RECORD_HEAD:pos + RECORD_HEAD + n]
                if len(body) != n:
                    return
                stream = ReadDataStream(io.BytesIO(body))
                if op == Opcode.SCHEMA:
                    sch = Schema.read(stream)
                    schemas[sch.id] = sch
                elif op == Opcode.CHANNEL:
                    ch = Channel.read(stream)
                    channels[ch.id] = ch
                elif op == Opcode.CHUNK_INDEX:
                    starts.append(int(ChunkIndex.read(stream).chunk_start_offset))
                elif op in (Opcode.METADATA_INDEX, Opcode.ATTACHMENT_INDEX):
                    (offset,) = struct.unpack_from("<Q", body, 0)  # both start with it
                    starts.append(int(offset))
                pos += RECORD_HEAD + n
        except Exception:  # untrusted bytes: a summary that does not parse is not used
            log.debug("%s: summary not usable", self.path, exc_info=True)
            return
        finally:
            f.seek(len(MAGIC))
        self._summary_schemas, self._summary_channels = schemas, channels
        self._summary_chunk_starts = sorted(starts)
        self._summary_loaded = True

    def _next_chunk_after(self, off: int) -> int | None:
        for start in self._summary_chunk_starts:
            if start > off:
                return start
        return None

    def _resume_point(self, off: int, prev: int | None) -> int | None:
        """The chunk to resume at after damage found at record ``off`` (whose predecessor
        started at ``prev``). At a chunk's own start the chunk is the damaged record: the
        next one. Elsewhere the framing may have gone wrong one record earlier (a length
        that grew swallows what follows): the first chunk after that record, even if it
        lies before ``off``. Never a chunk at or before an earlier resume point."""
        starts = self._summary_chunk_starts
        if not self._summary_loaded:
            begin = off + 1 if prev is None else prev + 1
            found = self._scan_for_chunk(max(begin, self._last_resync + 1), exclude=off)
            if found is not None:
                self._last_resync = found
            return found
        lo = off if (off in starts or prev is None) else prev
        for start in starts:
            if start > lo and start != off and start > self._last_resync:
                self._last_resync = start
                return start
        return None

    def _rescue_metadata(self) -> None:
        """The preamble's framing broke before a session or rig record was read: look
        for this package's metadata records (their copies) by their framing in the first
        MiB and read the ones whose seal matches. The file position is restored."""
        f = self._f
        assert f is not None
        here = f.tell()
        limit = min(self.size_bytes, 1 << 20)
        try:
            f.seek(0)
            data = f.read(limit)
        finally:
            f.seek(here)
        i = data.find(b"\x0c", len(MAGIC))
        while i >= 0:
            if _looks_like_metadata(data[i:i + 64], i, self.size_bytes):
                (length,) = struct.unpack_from("<Q", data, i + 1)
                body = data[i + RECORD_HEAD:i + RECORD_HEAD + length]
                if len(body) == length:
                    try:
                        stream = ReadDataStream(io.BytesIO(body))
                        found = Metadata.read(stream)
                        whole = stream.count == len(body)
                    except Exception:  # untrusted bytes
                        whole = False
                    data_ok = whole and SEAL_KEY in found.metadata and \
                        seal_mismatch(found.name, dict(found.metadata)) is None
                    if data_ok and found.name not in self.metadata:
                        self.metadata[found.name] = dict(found.metadata)
                        self._add_damage(i, DamageKind.CORRUPT, f"metadata record "
                                         f"{found.name!r} found past damaged framing (used)")
            i = data.find(b"\x0c", i + 1)

    def _zeros_to_end(self, off: int) -> bool:
        """Whether every byte from ``off`` to the end of the file is zero."""
        f = self._f
        assert f is not None
        f.seek(off)
        while block := f.read(1 << 20):
            if block.count(0) != len(block):
                f.seek(off + RECORD_HEAD)
                return False
        return True

    def _scan_for_chunk(self, start: int, *, exclude: int = -1) -> int | None:
        """Without a summary: the offset of the next record from ``start`` on that is
        framed exactly like a chunk (opcode, a length within the file, a known
        compression and a records length that adds up; random bytes match that with a
        probability of about 2**-90, and the chunk's CRC is checked when it is read) or
        like one of this package's metadata records (``topo_nbv.`` name; its seal is
        checked when it is read)."""
        f = self._f
        assert f is not None
        block = 1 << 20
        head = 64
        pos = start
        try:
            while pos < self.size_bytes - RECORD_HEAD:
                f.seek(pos)
                data = f.read(block + head)
                if not data:
                    return None
                cands: list[int] = []
                for byte in (b"\x06", b"\x0c"):
                    i = data.find(byte)
                    while 0 <= i < block:
                        cands.append(i)
                        i = data.find(byte, i + 1)
                for i in sorted(cands):
                    at = pos + i
                    if at == exclude:
                        continue
                    cand = data[i:i + head]
                    if len(cand) < head:
                        f.seek(at)
                        cand = f.read(head)
                    if (_looks_like_chunk(cand, at, self.size_bytes)
                            or _looks_like_metadata(cand, at, self.size_bytes)):
                        return at
                pos += block
            return None
        except OSError:
            return None

    def _framing_damage(self, off: int, kind: DamageKind, detail: str) -> int | None:
        """Record framing damage at ``off``; the offset to resume at, or None to stop."""
        nxt = self._resume_point(off, self._last_off)
        if nxt is None:
            self._add_damage(off, kind, detail)
            return None
        how = "listed in the summary" if self._summary_loaded else "found by scanning"
        self._add_damage(off, DamageKind.CORRUPT, f"{detail}; reading resumes at the next "
                         f"chunk or metadata record, at byte {nxt} ({how})")
        self._resynced = True
        return nxt

    def request_resync(self, off: int) -> None:
        """After a record at ``off`` that did not parse: continue at the next chunk the
        summary lists (when there is one); else with the next record as framed."""
        self._resync_from = off

    def _raw_records(self) -> Iterator[tuple[int, int, bytes, bytes]]:
        """(offset, opcode, head, body) of each record; records damage and stops (or, in a
        finalized file, resumes at the next chunk of the summary's index)."""
        f = self._f
        assert f is not None
        off = len(MAGIC)
        while True:
            if self._resync_from is not None:
                prev = self._prev_off if self._resync_from == self._last_off else None
                nxt = self._resume_point(self._resync_from, prev)
                self._resync_from = None
                if nxt is not None and nxt != off:
                    self._resynced = True
                    off = nxt
                f.seek(off)  # a scan for the next chunk moved the file position
            head = f.read(RECORD_HEAD)
            if not head:
                self._add_damage(off, DamageKind.NO_FOOTER,
                                 "file ends without a footer (the writer did not finish)")
                return
            if len(head) < RECORD_HEAD:
                self._add_damage(off, DamageKind.TRUNCATED,
                                 f"file ends inside a record header ({len(head)} of 9 bytes)")
                return
            opcode, length = struct.unpack("<BQ", head)
            problem: tuple[DamageKind, str] | None = None
            end = off + RECORD_HEAD + length
            if head == bytes(RECORD_HEAD) and self._zeros_to_end(off):
                # a power cut after the file grew but before the data reached the disk
                self._add_damage(off, DamageKind.TRUNCATED, f"file ends in "
                                 f"{self.size_bytes - off} zero bytes (a write cut short)")
                return
            if opcode not in _KNOWN_OPCODES:
                problem = (DamageKind.CORRUPT, f"unknown record {_opname(opcode)} "
                           f"({length} bytes): the framing is damaged")
            elif length > RECORD_LIMIT:
                problem = (DamageKind.CORRUPT, f"{_opname(opcode)} record claims {length} bytes")
            elif end > self.size_bytes:
                torn = not self._summary_loaded  # a finalized file is not torn: corrupt
                problem = (
                    DamageKind.TRUNCATED if torn else DamageKind.CORRUPT,
                    f"{_opname(opcode)} record of {length} bytes runs past the end of the "
                    f"file ({self.size_bytes} bytes)",
                )
                if opcode == Opcode.CHUNK:
                    self.incomplete.append(IncompleteCapture(
                        self.path, None, off, (),
                        "its chunk is torn (the capture in flight)" if torn
                        else "its chunk's length is damaged",
                        DropCause.TORN if torn else DropCause.CORRUPT))
            if problem is not None:
                resume = self._framing_damage(off, *problem)
                if resume is None:
                    return
                off = resume
                f.seek(off)
                continue
            body = f.read(length)
            if len(body) < length:
                self._add_damage(off, DamageKind.TRUNCATED, "file shrank while reading")
                return
            if self.validate_crcs:
                if opcode == Opcode.DATA_END:
                    self._in_summary = True
                elif opcode == Opcode.FOOTER:
                    self._summary_crc = zlib.crc32(head + body[:16], self._summary_crc)
                elif self._in_summary:
                    self._summary_crc = zlib.crc32(body, zlib.crc32(head, self._summary_crc))
                else:
                    self._data_crc = zlib.crc32(body, zlib.crc32(head, self._data_crc))
            self._prev_off, self._last_off = self._last_off, off
            yield off, opcode, head, body
            off = end

    def _parse(self, off: int, opcode: int, body: bytes) -> object | None:
        """Parse one record body with the mcap record classes; None (and damage) on error."""
        stream = ReadDataStream(io.BytesIO(body))
        readers: dict[int, Any] = {
            Opcode.HEADER: Header.read,
            Opcode.FOOTER: Footer.read,
            Opcode.SCHEMA: Schema.read,
            Opcode.CHANNEL: Channel.read,
            Opcode.CHUNK: Chunk.read,
            Opcode.ATTACHMENT: Attachment.read,
            Opcode.METADATA: Metadata.read,
            Opcode.STATISTICS: Statistics.read,
            Opcode.DATA_END: DataEnd.read,
        }
        try:
            if opcode == Opcode.MESSAGE:
                return Message.read(stream, len(body))
            reader = readers.get(opcode)
            if reader is None:
                return _SKIPPED
            rec = reader(stream)
            if self.ours and stream.count != len(body):
                # this writer's records hold exactly their fields: a longer record is one
                # whose length field grew (it swallowed what follows)
                raise ValueError(f"{len(body) - stream.count} bytes past its fields")
            return rec
        except Exception as exc:  # untrusted bytes: any parse failure is damage
            self._add_damage(off, DamageKind.CORRUPT,
                             f"malformed {_opname(opcode)} record: {exc!r}")
            return None

    # ------------------------------------------------------------ groups
    def groups(self) -> Iterator[RawGroup]:
        """Complete captures in file order; damage and incomplete captures are recorded."""
        if self.done:
            return
        if self._records is None:
            raise RuntimeError("SegmentScan.open() was not called")
        pending: list[_Pending | None] = [None]
        try:
            records = self._records
            if self._pushback is not None:
                first, self._pushback = self._pushback, None
                records = _chain_one(first, records)
            for off, opcode, _, body in records:
                if opcode in (Opcode.MESSAGE_INDEX, Opcode.CHUNK_INDEX,
                              Opcode.ATTACHMENT_INDEX, Opcode.METADATA_INDEX,
                              Opcode.SUMMARY_OFFSET):
                    continue
                if self._in_summary and opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                    continue
                if (opcode == Opcode.MESSAGE and self.ours) or opcode == Opcode.HEADER:
                    # this writer puts every message in a chunk: misframed bytes
                    self._add_damage(off, DamageKind.CORRUPT, f"unexpected {_opname(opcode)} "
                                     "record in the data section: the framing is damaged")
                    if self._next_chunk_after(off) is None:
                        break
                    self.request_resync(off)
                    continue
                rec = self._parse(off, opcode, body)
                if rec is None:
                    if opcode == Opcode.CHUNK:
                        self._lost_chunk(off, DropCause.CORRUPT, "chunk record is malformed",
                                         pending)
                    self.request_resync(off)
                    continue
                if isinstance(rec, Chunk):
                    yield from self._handle_chunk(off, rec, pending)
                elif isinstance(rec, (Schema, Channel, Message)):
                    yield from self._handle_inner(off, rec, pending)
                elif isinstance(rec, (Metadata, Attachment)):
                    self._handle_side_record(off, body, rec)
                elif isinstance(rec, DataEnd):
                    self._flush_pending(pending, "data section ends before its capture message")
                    self._check_data_crc(off, rec)
                elif isinstance(rec, Statistics):
                    self.statistics = rec
                elif isinstance(rec, Footer):
                    self._handle_footer(off, rec)
                    self._check_statistics()
                    break
            self._flush_pending(pending, "file ends before its capture message")
        finally:
            self._finish()

    def _check_data_crc(self, off: int, rec: DataEnd) -> None:
        self._in_summary = True
        if self.validate_crcs and rec.data_section_crc not in (0, self._data_crc):
            self._add_damage(off, DamageKind.CRC, f"data section CRC {self._data_crc:08x} != "
                             f"stored {rec.data_section_crc:08x}")

    def _check_statistics(self) -> None:
        """A finalized file's statistics against what the data section held: a record
        skipped unnoticed (e.g. a chunk whose opcode byte flipped) shows up here."""
        stats = self.statistics
        if stats is None or not self.finalized:
            return
        scanned = sum(self.topic_counts.values())
        lost = any(i.cause is not DropCause.PARTIAL for i in self.incomplete)
        if stats.chunk_count != self.chunk_count:
            self.statistics_mismatch = (f"summary statistics count {stats.chunk_count} chunks, "
                                        f"the data section holds {self.chunk_count}")
        elif stats.message_count != scanned and not lost:
            self.statistics_mismatch = (f"summary statistics count {stats.message_count} "
                                        f"messages, the data section holds {scanned}")
        if self.statistics_mismatch is not None and not self.damage:
            self._add_damage(0, DamageKind.CORRUPT, self.statistics_mismatch)

    def _handle_footer(self, off: int, footer: Footer) -> None:
        assert self._f is not None
        if self.validate_crcs and footer.summary_crc not in (0, self._summary_crc):
            self._add_damage(off, DamageKind.CRC, f"summary CRC {self._summary_crc:08x} != "
                             f"stored {footer.summary_crc:08x}")
        tail = self._f.read(len(MAGIC))
        if tail == MAGIC:
            self.finalized = True
        elif len(tail) < len(MAGIC):
            self._add_damage(off, DamageKind.TRUNCATED, "file ends inside the closing magic")
        else:
            self._add_damage(off, DamageKind.CORRUPT, "footer is not followed by the magic")

    def _handle_chunk(
        self, off: int, chunk: Chunk, pending: list[_Pending | None]
    ) -> Iterator[RawGroup]:
        self.chunk_count += 1
        self.compressions.add(chunk.compression or "none")
        try:
            inner = breakup_chunk(chunk, validate_crc=self.validate_crcs)
        except CRCValidationError as exc:
            self._add_damage(off, DamageKind.CRC, f"chunk: {exc}")
            self._lost_chunk(off, DropCause.CRC, "its chunk's CRC does not match (the bytes "
                             "are not what was written)", pending, claimed=_claimed_index(chunk))
            return
        except Exception as exc:  # untrusted bytes: undecompressable/malformed chunk
            self._add_damage(off, DamageKind.CORRUPT, f"chunk cannot be read: {exc!r}")
            self._lost_chunk(off, DropCause.CORRUPT, "its chunk cannot be read", pending)
            return
        for rec in inner:
            if isinstance(rec, (Schema, Channel, Message)):
                yield from self._handle_inner(off, rec, pending)

    def _lost_chunk(
        self, off: int, cause: DropCause, reason: str, pending: list[_Pending | None],
        *, claimed: int | None = None,
    ) -> None:
        """The capture in ``chunk`` at ``off`` is lost (the caller recorded the damage)."""
        self._flush_pending(pending, "the next chunk is unreadable")
        self.incomplete.append(IncompleteCapture(self.path, None, off, (), reason, cause,
                                                 claimed))

    def _handle_inner(
        self, off: int, rec: Schema | Channel | Message, pending: list[_Pending | None]
    ) -> Iterator[RawGroup]:
        if isinstance(rec, Schema):
            self._schemas[rec.id] = rec
            return
        if isinstance(rec, Channel):
            self._channels[rec.id] = rec
            schema = self._schemas.get(rec.schema_id)
            if schema is not None:
                self.topic_schemas[rec.topic] = schema.name
            return
        channel = self._channel(rec.channel_id)
        cur = pending[0]
        if cur is not None and cur.index != rec.sequence:
            self._flush_pending(pending, f"capture {rec.sequence} began before its capture "
                                "message")
            cur = None
        if cur is None:
            cur = pending[0] = _Pending(rec.sequence, off, [])
        if channel is None:
            if cur.broken is None:
                self._add_damage(off, DamageKind.CORRUPT, f"message of capture {rec.sequence} "
                                 f"on channel {rec.channel_id}, whose Channel record is lost")
            cur.broken = f"a message is on channel {rec.channel_id}, whose Channel record is lost"
            return
        self.topic_counts[channel.topic] += 1
        raw = RawMessage(channel.topic, self._schema(channel.schema_id), channel, rec)
        cur.messages.append(raw)
        if channel.topic == TOPIC_CAPTURE.name:
            group = self._complete(cur)
            pending[0] = None
            if group is not None:
                yield group

    def _channel(self, channel_id: int) -> Channel | None:
        channel = self._channels.get(channel_id)
        if channel is None:
            channel = self._summary_channels.get(channel_id)
            if channel is not None:
                self._channels[channel_id] = channel
                schema = self._schema(channel.schema_id)
                if schema is not None:
                    self.topic_schemas.setdefault(channel.topic, schema.name)
        return channel

    def _schema(self, schema_id: int) -> Schema | None:
        schema = self._schemas.get(schema_id)
        if schema is None:
            schema = self._summary_schemas.get(schema_id)
            if schema is not None:
                self._schemas[schema_id] = schema
        return schema

    def _complete(self, cur: _Pending) -> RawGroup | None:
        if cur.broken is not None:
            self._incomplete(cur, cur.broken, DropCause.NO_CHANNEL)
            return None
        raw = cur.messages[-1]
        topics = tuple(m.topic for m in cur.messages)
        try:
            if raw.schema is None or raw.schema.name != CAPTURE.name:
                raise ValueError(f"capture topic has schema "
                                 f"{raw.schema.name if raw.schema else None!r}")
            msg = self.decode(raw)
            if int(msg.index) != cur.index:
                raise ValueError(f"capture message index {msg.index} != sequence {cur.index}")
            missing = required_topics(msg) - set(topics)
        except Exception as exc:  # untrusted bytes: an undecodable capture message
            self._incomplete(cur, f"capture message cannot be decoded: {exc}")
            return None
        if missing:
            self._incomplete(cur, f"missing {', '.join(sorted(missing))}")
            return None
        self.captures_complete += 1
        if int(msg.status) != STATUS_OK:
            self.captures_failed += 1
        stamp = int(raw.message.log_time)
        self.first_stamp_ns = stamp if self.first_stamp_ns is None else self.first_stamp_ns
        self.last_stamp_ns = stamp
        return RawGroup(self.path, cur.index, cur.offset, tuple(cur.messages), msg)

    def _incomplete(self, cur: _Pending, reason: str,
                    cause: DropCause = DropCause.PARTIAL) -> None:
        topics = tuple(m.topic for m in cur.messages)
        self.incomplete.append(IncompleteCapture(self.path, cur.index, cur.offset, topics,
                                                 reason, cause))

    def _flush_pending(self, pending: list[_Pending | None], reason: str) -> None:
        cur = pending[0]
        if cur is not None:
            if cur.broken is not None:
                self._incomplete(cur, cur.broken, DropCause.NO_CHANNEL)
            else:
                self._incomplete(cur, reason)
            pending[0] = None

    # ------------------------------------------------------------ decoding
    def decode(self, raw: RawMessage) -> Any:
        """Decode a message of this file with the mcap ROS 2 decoder."""
        fn = self._decoders.decoder(raw.channel.message_encoding, raw.schema)
        if fn is None:
            raise FormatError(f"{self.path}: topic {raw.topic} has no ros2msg/cdr schema")
        return fn(raw.message.data)

    # ------------------------------------------------------------ summary
    @property
    def ok(self) -> bool:
        """Finalized, undamaged, no incomplete capture (valid once :attr:`done`)."""
        return self.finalized and not self.damage and not self.incomplete


_SKIPPED = object()


def _looks_like_chunk(head: bytes, at: int, size: int) -> bool:
    """Whether the bytes at ``at`` frame a Chunk record (see ``_scan_for_chunk``)."""
    if len(head) < 41 or head[0] != Opcode.CHUNK:
        return False
    (length,) = struct.unpack_from("<Q", head, 1)
    if at + RECORD_HEAD + length > size:
        return False
    (clen,) = struct.unpack_from("<I", head, 37)
    if clen not in (0, 3, 4) or len(head) < 41 + clen + 8:
        return False
    if head[41:41 + clen] not in (b"", b"lz4", b"zstd"):
        return False
    (records_len,) = struct.unpack_from("<Q", head, 41 + clen)
    return bool(records_len == length - (8 + 8 + 8 + 4 + 4 + clen + 8))


def _looks_like_metadata(head: bytes, at: int, size: int) -> bool:
    """Whether the bytes at ``at`` frame one of this package's Metadata records (opcode,
    a length within the file, a ``topo_nbv.`` name)."""
    if len(head) < 22 or head[0] != Opcode.METADATA:
        return False
    (length,) = struct.unpack_from("<Q", head, 1)
    (name_len,) = struct.unpack_from("<I", head, RECORD_HEAD)
    if at + RECORD_HEAD + length > size or not 9 <= name_len <= 40 or name_len + 8 > length:
        return False
    name = head[RECORD_HEAD + 4:RECORD_HEAD + 4 + name_len]
    return name.startswith(b"topo_nbv.") and (len(name) < name_len or name.isascii())


def _damaged_magic(start: bytes) -> bool:
    """At most two of the magic's eight bytes differ: damage, not another file type."""
    return sum(a != b for a, b in zip(start, MAGIC, strict=True)) <= 2


def _claimed_index(chunk: Chunk) -> int | None:
    """The capture index the messages of a chunk whose CRC failed claim (for the report
    only: the bytes are damaged); None if they do not agree on one."""
    try:
        seqs = {int(r.sequence) for r in breakup_chunk(chunk, validate_crc=False)
                if isinstance(r, Message)}
    except Exception:  # untrusted bytes
        return None
    return seqs.pop() if len(seqs) == 1 else None


def _chain_one(
    first: tuple[int, int, bytes, bytes], rest: Iterator[tuple[int, int, bytes, bytes]]
) -> Iterator[tuple[int, int, bytes, bytes]]:
    yield first
    yield from rest
