"""The session writer used by the capture daemon.

A session is a directory of numbered segment files (``segment-00000.mcap``, ...). Each
capture is one group of messages closed by its capture message and written as its own
MCAP chunk, flushed to the OS and (by default) fsync'ed before :meth:`write_capture`
returns: a crash or power cut loses at most the capture in flight. A new segment is
started every ``captures_per_segment`` captures. Existing files are never overwritten:
opening a writer on a directory that already holds segments (a resumed session)
continues with the next segment number.
"""

from __future__ import annotations

import dataclasses
import logging
import struct
import time
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType

from recordings.convert import capture_to_messages
from recordings.errors import InvalidCaptureError, RecordingError, WriterError
from recordings.layout import list_segments, segment_name, segment_number
from recordings.mcapio import SegmentScan
from recordings.metadata import (
    FORMAT_VERSION,
    META_SEGMENT,
    SegmentInfo,
    segment_record,
    session_records,
)
from recordings.ros2 import encoder_for
from recordings.segment import COMPRESSIONS, SegmentFile, describe_os_error
from recordings.types import Capture, SessionMeta

log = logging.getLogger(__name__)


class SessionWriter:
    """Write one session's captures into ``session_dir`` (context manager).

    ``meta.format_version`` must be :data:`recordings.metadata.FORMAT_VERSION`; an empty
    ``meta.session_id`` becomes the directory name and ``meta.started_ns == 0`` the
    current time (see :attr:`meta`). Errors are :class:`WriterError` (disk full,
    permission denied, existing file, ...) or its child :class:`InvalidCaptureError`
    (malformed capture: nothing written, the writer stays usable).
    """

    def __init__(
        self,
        session_dir: Path,
        meta: SessionMeta,
        *,
        captures_per_segment: int = 500,
        fsync: bool = True,
        compression: str = "zstd",
        attachments: Mapping[str, bytes] | None = None,
    ) -> None:
        if captures_per_segment < 1:
            raise WriterError(f"captures_per_segment must be >= 1, got {captures_per_segment}")
        if compression not in COMPRESSIONS:
            raise WriterError(
                f"unknown compression {compression!r}; choose one of {sorted(COMPRESSIONS)}"
            )
        if meta.format_version != FORMAT_VERSION:
            raise WriterError(
                f"this writer writes format version {FORMAT_VERSION}, but "
                f"meta.format_version is {meta.format_version}"
            )
        self.session_dir = Path(session_dir)
        self.captures_per_segment = captures_per_segment
        self.fsync = fsync
        self.compression = compression
        self.attachments: dict[str, bytes] = dict(attachments or {})
        self.captures_written = 0
        self._segment: SegmentFile | None = None
        self._closed = False
        try:
            self.session_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise WriterError(
                f"cannot create session directory {self.session_dir}: {describe_os_error(exc)}"
            ) from exc
        if not meta.session_id:
            meta = dataclasses.replace(meta, session_id=self.session_dir.name)
        if not meta.started_ns:
            meta = dataclasses.replace(meta, started_ns=time.time_ns())
        self._check_resume(meta)
        self.meta = meta
        self._records = session_records(meta)
        existing = list_segments(self.session_dir)
        last = segment_number(existing[-1]) if existing else None
        self._next_number = 0 if last is None else last + 1
        self.resumed = bool(existing)
        self._open_segment()

    # ------------------------------------------------------------------ resume
    def _check_resume(self, meta: SessionMeta) -> None:
        for path in list_segments(self.session_dir):
            scan = SegmentScan(path)
            try:
                scan.open()
            except RecordingError as exc:
                log.warning("not checking %s against the new session: %s", path, exc)
                continue
            finally:
                scan.close()
            old = scan.meta
            if old is None:
                continue
            if (old.object_name, old.session_id) != (meta.object_name, meta.session_id):
                raise WriterError(
                    f"{self.session_dir} holds session {old.session_id!r} of object "
                    f"{old.object_name!r}; refusing to add session {meta.session_id!r} of "
                    f"object {meta.object_name!r} to it"
                )
            return

    # ------------------------------------------------------------------ segments
    def _open_segment(self) -> None:
        number = self._next_number
        path = self.session_dir / segment_name(number)
        records: dict[str, dict[str, str]] = dict(self._records)
        records[META_SEGMENT] = segment_record(SegmentInfo(number, time.time_ns()))
        self._segment = SegmentFile(
            path,
            compression=self.compression,
            fsync=self.fsync,
            metadata=records,
            metadata_copies=2,
            attachments=self.attachments,
        )
        self._next_number = number + 1
        log.info("recording to %s", path)

    @property
    def segment_path(self) -> Path | None:
        """The segment file being written (None once closed)."""
        return None if self._segment is None else self._segment.path

    @property
    def captures_in_segment(self) -> int:
        return 0 if self._segment is None else self._segment.groups_written

    # ------------------------------------------------------------------ writing
    def write_capture(self, capture: Capture) -> None:
        """Record one capture durably (returns after its chunk is flushed/fsync'ed)."""
        if self._closed or self._segment is None:
            raise WriterError(f"{self.session_dir}: writer is closed")
        if self._segment.broken is not None:
            raise WriterError(f"{self._segment.path}: writer stopped after an earlier error "
                              f"({self._segment.broken})")
        encoded = capture_to_messages(capture, self.meta.rig, self.meta.session_id,
                                      self.meta.intrinsics)
        try:
            payload = [(m.topic, encoder_for(m.topic.schema)(m.message)) for m in encoded]
        except (ValueError, TypeError, OverflowError, struct.error) as exc:
            raise InvalidCaptureError(
                f"capture {capture.index} cannot be encoded: {exc}"
            ) from exc
        if self._segment.groups_written >= self.captures_per_segment:
            self._segment.finish()
            self._segment = None
            self._open_segment()
        seg = self._segment
        assert seg is not None
        messages = [
            (seg.channel(topic.name, topic.schema), capture.stamp_ns, data)
            for topic, data in payload
        ]
        seg.write_group(messages, sequence=capture.index)
        self.captures_written += 1

    def close(self) -> None:
        """Finish the current segment (summary and footer). Idempotent."""
        if self._closed:
            return
        self._closed = True
        seg, self._segment = self._segment, None
        if seg is not None:
            seg.finish()

    def abort(self) -> None:
        """Stop without writing a footer (what a crash leaves; used by tests)."""
        self._closed = True
        seg, self._segment = self._segment, None
        if seg is not None:
            seg.abort()

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
