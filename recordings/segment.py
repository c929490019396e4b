"""Low-level writing of one segment file: an MCAP file, one chunk per committed group.

Used by :class:`recordings.writer.SessionWriter` (which encodes captures) and by
:mod:`recordings.recover` (which copies already-encoded messages).
"""

from __future__ import annotations

import errno
import mimetypes
import os
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import BinaryIO

from mcap.records import Channel, Schema
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, IndexType
from mcap.writer import Writer as McapWriter

from recordings.errors import WriterError
from recordings.metadata import LIBRARY_PREFIX, PROFILE
from recordings.ros2 import MESSAGE_ENCODING, SCHEMA_ENCODING
from recordings.schemas import RosSchema

# A chunk is closed explicitly after each capture; this limit only splits a single
# capture that is larger than it.
CHUNK_SIZE_LIMIT = 256 * 1024 * 1024

COMPRESSIONS: dict[str, CompressionType] = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}

_MEDIA_TYPES = {".toml": "application/toml", ".json": "application/json",
                ".yaml": "application/yaml", ".yml": "application/yaml",
                ".rules": "text/plain", ".txt": "text/plain", ".ply": "application/x-ply"}


# The QoS rosbag2 (Humble and later) records for a topic, as the YAML it stores in the
# ``offered_qos_profiles`` channel metadata the MCAP ``ros2`` profile requires: one
# publisher, keep-last history of the default depth, reliable, volatile, no deadline,
# lifespan or lease (the "infinite" durations as rclcpp reports them).
_INFINITE = "\n    sec: 9223372036\n    nsec: 854775807"
OFFERED_QOS_PROFILES = (
    "- history: 1\n"
    "  depth: 10\n"
    "  reliability: 1\n"
    "  durability: 2\n"
    f"  deadline:{_INFINITE}\n"
    f"  lifespan:{_INFINITE}\n"
    "  liveliness: 1\n"
    f"  liveliness_lease_duration:{_INFINITE}\n"
    "  avoid_ros_namespace_conventions: false"
)
QOS_KEY = "offered_qos_profiles"


def channel_metadata(source: Mapping[str, str] | None = None) -> dict[str, str]:
    """Channel metadata: ``source``'s (when copying a channel) with ``offered_qos_profiles``
    added where it is missing (files written before it was recorded)."""
    out = dict(source or {})
    out.setdefault(QOS_KEY, OFFERED_QOS_PROFILES)
    return out


def software_version() -> str:
    try:
        return version("topo-nbv")
    except PackageNotFoundError:
        return "0+unknown"


def library_identifier() -> str:
    return f"{LIBRARY_PREFIX}/{software_version()} {LIBRARY_IDENTIFIER}"


def media_type(name: str) -> str:
    suffix = Path(name).suffix.lower()
    return _MEDIA_TYPES.get(suffix) or mimetypes.guess_type(name)[0] or "application/octet-stream"


def open_exclusive(path: Path) -> BinaryIO:
    """Create ``path`` for writing; fails if it exists. (Tests replace this hook.)"""
    return path.open("xb")


def fsync_dir(path: Path) -> None:
    """fsync a directory so a newly created entry survives a power cut."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def describe_os_error(exc: OSError) -> str:
    if exc.errno == errno.ENOSPC:
        return "no space left on device"
    if exc.errno == errno.EFBIG:
        return "file too large (size limit reached)"
    if exc.errno in (errno.EACCES, errno.EPERM):
        return "permission denied"
    if exc.errno == errno.EROFS:
        return "read-only file system"
    return exc.strerror or str(exc)


class SegmentFile:
    """An MCAP file being written: preamble at open, then groups, then a footer."""

    def __init__(
        self,
        path: Path,
        *,
        compression: str = "zstd",
        fsync: bool = True,
        metadata: Mapping[str, Mapping[str, str]] | None = None,
        attachments: Mapping[str, bytes] | None = None,
        library: str | None = None,
        metadata_copies: int = 1,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise WriterError(
                f"unknown compression {compression!r}; choose one of {sorted(COMPRESSIONS)}"
            )
        self.path = Path(path)
        self.fsync = fsync
        self.groups_written = 0
        self.broken: str | None = None
        self._closed = False
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        # channel id -> its Schema and Channel records, repeated in every chunk that uses
        # the channel, so that a damaged chunk does not take the channel with it
        self._records: dict[int, tuple[Schema, Channel]] = {}
        self._new_in_group: set[int] = set()
        try:
            self._f = open_exclusive(self.path)
        except FileExistsError as exc:
            raise WriterError(f"{self.path} already exists; refusing to overwrite it") from exc
        except OSError as exc:
            raise WriterError(f"cannot create {self.path}: {describe_os_error(exc)}") from exc
        self._w = McapWriter(
            self._f,
            chunk_size=CHUNK_SIZE_LIMIT,
            compression=COMPRESSIONS[compression],
            index_types=IndexType.ALL,
            enable_crcs=True,
            enable_data_crcs=True,
        )
        with self._io("write the file preamble"):
            self._w.start(profile=PROFILE, library=library or library_identifier())
            now = time.time_ns()
            for name, data in (metadata or {}).items():
                self._w.add_metadata(name, dict(data))
            for name, blob in (attachments or {}).items():
                self._w.add_attachment(now, now, name, media_type(name), bytes(blob))
            # further copies after the attachments: a damaged record (or one whose
            # length grew over its neighbours) leaves a copy elsewhere in the preamble
            for _ in range(metadata_copies - 1):
                for name, data in (metadata or {}).items():
                    self._w.add_metadata(name, dict(data))
            self._f.flush()
            if self.fsync:
                os.fsync(self._f.fileno())
                fsync_dir(self.path.parent)

    @contextmanager
    def _io(self, what: str) -> Iterator[None]:
        if self.broken is not None:
            raise WriterError(f"{self.path}: writer stopped after an earlier error "
                              f"({self.broken})")
        if self._closed:
            raise WriterError(f"{self.path}: segment already closed")
        try:
            yield
        except OSError as exc:
            self.broken = describe_os_error(exc)
            self._abandon()
            kept = (f"; the {self.groups_written} capture(s) written to this file before "
                    "are kept (readable without its footer)")
            raise WriterError(f"{self.path}: cannot {what}: {self.broken}{kept}") from exc

    def _abandon(self) -> None:
        try:
            self._f.close()
        except OSError:
            pass

    # -------------------------------------------------------------- channels
    def channel(self, topic: str, schema: RosSchema) -> int:
        """Channel id for ``topic`` with a ROS 2 schema (registered on first use)."""
        return self.raw_channel(topic, schema.name, SCHEMA_ENCODING, schema.text.encode(),
                                MESSAGE_ENCODING)

    def raw_channel(
        self, topic: str, schema_name: str, schema_encoding: str, schema_data: bytes,
        message_encoding: str, *, metadata: Mapping[str, str] | None = None,
    ) -> int:
        cid = self._channels.get(topic)
        if cid is not None:
            return cid
        key = f"{schema_encoding}:{schema_name}"
        sid = self._schemas.get(key)
        if sid is None:
            sid = self._w.register_schema(schema_name, schema_encoding, schema_data)
            self._schemas[key] = sid
        meta = channel_metadata(metadata)
        cid = self._w.register_channel(topic, message_encoding, sid, metadata=meta)
        self._channels[topic] = cid
        self._records[cid] = (
            Schema(id=sid, name=schema_name, encoding=schema_encoding, data=schema_data),
            Channel(id=cid, topic=topic, message_encoding=message_encoding, schema_id=sid,
                    metadata=meta),
        )
        self._new_in_group.add(cid)
        return cid

    def _repeat_channels(self, channel_ids: set[int]) -> None:
        """Write the Schema and Channel records of ``channel_ids`` into the open chunk
        (MCAP allows identical repeats; the first chunk that used them already has them)."""
        builder = getattr(self._w, "_Writer__chunk_builder", None)
        if builder is None:
            return  # another mcap version: the summary still holds them
        for cid in sorted(channel_ids - self._new_in_group):
            schema, channel = self._records[cid]
            builder.add_schema(schema)
            builder.add_channel(channel)

    # -------------------------------------------------------------- groups
    def write_group(self, messages: list[tuple[int, int, bytes]], sequence: int) -> None:
        """Write (channel id, log time, data) messages as one chunk and make it durable."""
        with self._io("write capture"):
            self._repeat_channels({cid for cid, _, _ in messages})
            self._new_in_group.clear()
            for channel_id, log_time, data in messages:
                self._w.add_message(channel_id, log_time, data, log_time, sequence)
            self._w.flush()  # closes the chunk and flushes Python's buffer to the OS
            if self.fsync:
                os.fsync(self._f.fileno())
        self.groups_written += 1

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record after the preamble (e.g. recovery notes)."""
        with self._io("write metadata"):
            self._w.add_metadata(name, dict(data))

    def finish(self) -> None:
        """Write the summary and footer and close the file."""
        if self._closed or self.broken is not None:
            self._closed = True
            return
        with self._io("finish the file"):
            self._w.finish()
            self._f.flush()
            if self.fsync:
                os.fsync(self._f.fileno())
            self._f.close()
        self._closed = True

    def abort(self) -> None:
        """Close without a footer (the file stays readable by the tolerant reader)."""
        if not self._closed:
            self._abandon()
            self._closed = True
