"""``recover``: rebuild a complete, indexed segment from a damaged one.

Every complete capture group is copied byte for byte (same schemas, topics, log times
and sequence numbers) into a new file with a summary and footer; metadata records and
attachments are copied too, plus a ``topo_nbv.recovered`` record saying what was lost.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from recordings.errors import FormatError, WriterError
from recordings.mcapio import Damage, IncompleteCapture, SegmentScan
from recordings.metadata import META_RECOVERED
from recordings.segment import SegmentFile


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
    scan = SegmentScan(source).open()
    try:
        if scan.meta is None:
            raise FormatError(f"{source}: damaged before its session metadata: nothing to "
                              "recover")
        metadata = {name: dict(rec) for name, rec in scan.metadata.items()
                    if name != META_RECOVERED}
        attachments = {a.name: bytes(a.data) for a in scan.attachments}
        out = SegmentFile(output, compression=compression, fsync=fsync,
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
                                          raw.schema.data, raw.channel.message_encoding)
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
    out.add_metadata(META_RECOVERED, {
        "source": str(source),
        "saved_captures": str(saved),
        "lost_captures": str(len(lost)),
        "lost_indices": ",".join("?" if i.index is None else str(i.index) for i in lost),
        "damage": "; ".join(d.describe() for d in damage),
    })
    out.finish()
    return RecoverResult(source, output, saved, lost, damage)
