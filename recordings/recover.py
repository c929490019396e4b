"""``recover``: rebuild a complete, indexed segment from a damaged one.

Every complete capture group whose chunk passed its CRC is copied byte for byte (same
schemas, topics, log times and sequence numbers) into a new file with a summary and
footer; metadata records and attachments that passed their checks are copied too, plus a
``topo_nbv.recovered`` record saying what was dropped and why. A capture whose CRC
failed is never written: fresh CRCs on the copy would launder the damage.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from recordings.errors import FormatError, WriterError
from recordings.mcapio import Damage, DamageKind, DropCause, IncompleteCapture, SegmentScan
from recordings.metadata import META_RECOVERED, seal
from recordings.segment import SegmentFile, fsync_dir

if TYPE_CHECKING:
    from recordings.reader import SegmentReport


@dataclass(frozen=True)
class RecoverResult:
    source: Path
    output: Path
    saved: int  # complete captures copied
    lost: tuple[IncompleteCapture, ...]  # incomplete captures left behind
    damage: tuple[Damage, ...]  # what was wrong with the source

    @property
    def lost_count(self) -> int:
        return len(self.lost)

    def dropped_by_cause(self) -> dict[DropCause, int]:
        """How many captures were dropped, per cause (CRC mismatch, torn, ...)."""
        return dict(Counter(i.cause for i in self.lost))

    def describe_dropped(self) -> str:
        """e.g. ``lost 2 (1 crc: CRC mismatch, 1 torn: the capture in flight)``."""
        if not self.lost:
            return "lost 0"
        parts = [f"{n} {cause.value}: {CAUSE_TEXT[cause]}"
                 for cause, n in sorted(self.dropped_by_cause().items(),
                                        key=lambda kv: kv[0].value)]
        indices = ", ".join(i.label() for i in self.lost)
        return f"lost {self.lost_count} ({'; '.join(parts)}; indices: {indices})"


CAUSE_TEXT = {
    DropCause.TORN: "torn chunk (the capture in flight when the writer died)",
    DropCause.CRC: "CRC mismatch (the bytes are not what was written)",
    DropCause.CORRUPT: "chunk cannot be read",
    DropCause.PARTIAL: "incomplete capture (messages missing)",
    DropCause.NO_CHANNEL: "its channel record is lost",
}


def recover_file(source: Path, output: Path, *, compression: str = "zstd",
                 fsync: bool = True) -> RecoverResult:
    """Copy the complete captures of ``source`` into a new file ``output``.

    Never overwrites ``output``. Raises :class:`NotMcapError` / :class:`FormatError` for
    a source that is not a topo-nbv recording (or has no readable metadata) and
    :class:`WriterError` for output problems.
    """
    source, output = Path(source), Path(output)
    if output.exists():
        raise WriterError(f"{output} already exists; refusing to overwrite it")
    if output.resolve() == source.resolve():
        raise WriterError("the output must be a new file, not the source")
    scan = SegmentScan(source, validate_crcs=True).open()
    try:
        if scan.meta is None:
            raise FormatError(f"{source}: damaged before its session metadata: nothing to "
                              "recover")
        metadata = {name: dict(rec) for name, rec in scan.metadata.items()
                    if name != META_RECOVERED}
        attachments = {a.name: bytes(a.data) for a in scan.attachments}
        out = SegmentFile(output, compression=compression, fsync=fsync, metadata_copies=2,
                          metadata=metadata, attachments=attachments,
                          library=scan.header.library if scan.header else None)
        saved = 0
        try:
            for group in scan.groups():
                batch = []
                for raw in group.messages:
                    if raw.schema is None:
                        continue
                    cid = out.raw_channel(raw.topic, raw.schema.name, raw.schema.encoding,
                                          raw.schema.data, raw.channel.message_encoding,
                                          metadata=raw.channel.metadata)
                    batch.append((cid, int(raw.message.log_time), bytes(raw.message.data)))
                out.write_group(batch, sequence=group.index)
                saved += 1
        except BaseException:
            out.abort()
            output.unlink(missing_ok=True)
            raise
    finally:
        scan.close()
    lost = tuple(scan.incomplete)
    damage = tuple(scan.damage)
    # the summary of what happened goes in after the data (a metadata record may come
    # anywhere in MCAP; readers collect them all)
    out.add_metadata(META_RECOVERED, seal(META_RECOVERED, {
        "source": str(source),
        "saved_captures": str(saved),
        "lost_captures": str(len(lost)),
        "lost_indices": ",".join(i.label() for i in lost),
        "lost_causes": ",".join(i.cause.value for i in lost),
        "damage": "; ".join(d.describe() for d in damage),
    }))
    out.finish()
    return RecoverResult(source, output, saved, lost, damage)


@dataclass(frozen=True)
class RepairResult:
    """A segment rebuilt in place: what the recovery saved and where the original went."""

    recovered: RecoverResult
    original: Path  # the damaged file, kept as ``segment-NNNNN.mcap.torn[N]``


def repair_in_place(path: Path, *, compression: str = "zstd", fsync: bool = True
                    ) -> RepairResult:
    """Rebuild the segment ``path`` from its complete captures, under its own name.

    The recovered copy is written next to it (``.recovering``, replacing one a crash
    left), the original is kept as ``segment-NNNNN.mcap.torn`` (a hard link, or a copy
    where links fail; ``.torn1``, ``.torn2``... when taken), then the copy atomically
    replaces the segment. A crash at any point leaves either the original or the
    recovered file under the segment's name (FORMAT.md, "Durability, crashes and
    resume")."""
    path = Path(path)
    tmp = path.with_name(path.name + ".recovering")
    tmp.unlink(missing_ok=True)  # left over from a crash during an earlier repair
    res = recover_file(path, tmp, compression=compression, fsync=fsync)
    keep = path.with_name(path.name + ".torn")
    n = 1
    while keep.exists():
        keep = path.with_name(f"{path.name}.torn{n}")
        n += 1
    try:
        os.link(path, keep)
    except OSError:
        shutil.copy2(path, keep)
    tmp.replace(path)
    if fsync:
        with contextlib.suppress(OSError):
            fsync_dir(path.parent)
    return RepairResult(res, keep)


#: What a writer that died leaves: a segment without its footer, torn at the end.
REPAIRABLE_DAMAGE = frozenset({DamageKind.NO_FOOTER, DamageKind.TRUNCATED})


def other_damage(seg: SegmentReport) -> bool:
    """Whether the segment has damage a crash does not explain (a flipped byte, a bad
    CRC): :func:`repair_in_place` is not for it; ``recover`` writes a copy without it."""
    return bool({d.kind for d in seg.damage} - REPAIRABLE_DAMAGE)


def torn_end(seg: SegmentReport) -> bool:
    """Whether the segment is a crash's torn end and nothing else: no footer (or not
    finalised) and no damage but at its end. Writers that resume a session repair such
    segments with :func:`repair_segments` before they go on."""
    kinds = {d.kind for d in seg.damage}
    return kinds <= REPAIRABLE_DAMAGE and (bool(kinds) or not seg.finalized)


def repair_segments(paths: Sequence[Path], *, compression: str = "zstd", fsync: bool = True
                    ) -> list[RepairResult]:
    """:func:`repair_in_place` each segment, in order (the callers log the results)."""
    return [repair_in_place(p, compression=compression, fsync=fsync) for p in paths]

