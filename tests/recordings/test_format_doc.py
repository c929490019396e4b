"""Issue 19, item 11: FORMAT.md and the files agree (checked with the mcap library, not
this package's reader): offered_qos_profiles on every channel, the metadata records'
crc32 recomputed from the document's recipe, make_reader on a torn file, and files
written before these additions still read."""

from __future__ import annotations

import json
import zlib
from pathlib import Path

import pytest
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader

from recordings import metadata as metadata_mod
from recordings import segment as segment_mod
from recordings.layout import list_segments
from recordings.reader import open_session
from recordings.recover import recover_file
from recordings.verify import verify
from tests.recordings.conftest import demo_captures, write_session

yaml = pytest.importorskip("yaml")  # PyYAML comes with the dependencies, but is not one


def _doc_crc(name: str, record: dict[str, str]) -> str:
    """FORMAT.md: CRC32 of the JSON of [name, sorted [key, value] pairs], ',' and ':'."""
    items = sorted([k, v] for k, v in record.items() if k != "crc32")
    text = json.dumps([name, items], separators=(",", ":"), ensure_ascii=False)
    return f"{zlib.crc32(text.encode('utf-8')):08x}"


def test_channels_and_metadata_as_documented(session_dir: Path) -> None:
    write_session(session_dir, demo_captures(3))
    (seg,) = list_segments(session_dir)
    with seg.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None
        for ch in summary.channels.values():
            qos = yaml.safe_load(ch.metadata["offered_qos_profiles"])
            assert isinstance(qos, list) and len(qos) == 1, ch.topic
            assert (qos[0]["reliability"], qos[0]["durability"], qos[0]["history"]) == (1, 2, 1)
        records = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
    names = [n for n, _ in records]
    assert names == ["topo_nbv.session", "topo_nbv.rig", "topo_nbv.segment"] * 2
    for name, rec in records:
        assert rec["crc32"] == _doc_crc(name, rec), name


def test_make_reader_raises_on_a_torn_file_as_documented(session_dir: Path,
                                                         tmp_path: Path) -> None:
    write_session(session_dir, demo_captures(4))
    (seg,) = list_segments(session_dir)
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(seg.read_bytes()[: seg.stat().st_size * 2 // 3])
    with torn.open("rb") as f, pytest.raises(McapError):
        list(make_reader(f).iter_messages())
    sequences: list[int] = []
    with torn.open("rb") as f, pytest.raises(McapError):
        for _, _, msg in NonSeekingReader(f, validate_crcs=True).iter_messages(
                log_time_order=False):
            sequences.append(msg.sequence)
    complete = [c.index for c in open_session(torn).captures()]
    assert complete and set(complete) <= set(sequences)


def test_files_without_seals_or_qos_still_read(session_dir: Path, tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """Files written before the crc32 keys and offered_qos_profiles existed."""
    monkeypatch.setattr(metadata_mod, "seal", lambda name, record: dict(record))
    monkeypatch.setattr(segment_mod, "channel_metadata", lambda source=None: dict(source or {}))
    caps = demo_captures(3)
    write_session(session_dir, caps)
    monkeypatch.undo()
    (seg,) = list_segments(session_dir)
    with seg.open("rb") as f:
        reader = make_reader(f)
        assert all("crc32" not in dict(m.metadata) for m in reader.iter_metadata())
        summary = reader.get_summary()
        assert summary is not None
        assert all(not ch.metadata for ch in summary.channels.values())
    assert [c.index for c in open_session(session_dir).captures()] == [0, 1, 2]
    assert verify(session_dir).ok
    out = tmp_path / "copy.mcap"
    recover_file(seg, out, fsync=False)
    with out.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert all("offered_qos_profiles" in ch.metadata for ch in summary.channels.values())
