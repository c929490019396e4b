"""Damaged files: truncation at random offsets, corrupted bytes, foreign files."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter

from recordings.errors import FormatError, NotASessionError, NotMcapError, RecordingError
from recordings.layout import list_segments
from recordings.mcapio import DamageKind, SegmentScan
from recordings.metadata import META_SESSION, SEAL_KEY, seal, session_records
from recordings.reader import open_session, read_file
from recordings.types import Capture
from tests.recordings.conftest import assert_same_capture, demo_captures, write_session

N_CAPTURES = 6


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Capture], list[int]]:
    """One finalized segment, its captures and the end offset of each capture's chunk."""
    d = tmp_path_factory.mktemp("ref") / "demo" / "s1"
    caps = demo_captures(N_CAPTURES, failed=(4,))
    write_session(d, caps)
    (seg,) = list_segments(d)
    with seg.open("rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        ends = sorted(c.chunk_start_offset + c.chunk_length for c in summary.chunk_indexes)
    assert len(ends) == N_CAPTURES
    return seg, caps, ends


def _truncated(src: Path, dst: Path, n: int) -> Path:
    dst.write_bytes(src.read_bytes()[:n])
    return dst


def test_truncated_at_random_offsets_yields_every_complete_capture(
    reference: tuple[Path, list[Capture], list[int]], tmp_path: Path
) -> None:
    seg, caps, ends = reference
    size = seg.stat().st_size
    rng = np.random.default_rng(1234)
    offsets = set(rng.integers(0, size, 150).tolist())
    offsets |= {0, 1, 7, 8, 9, 20, size - 1, size - 8}
    offsets |= {e + d for e in ends for d in (-1, 0, 1)}
    for off in sorted(offsets):
        path = _truncated(seg, tmp_path / "t.mcap", off)
        expected = sum(1 for e in ends if e <= off)
        got = list(read_file(path, load_depth=True))
        assert [c.index for c in got] == list(range(expected)), off
        for a, b in zip(caps, got, strict=False):
            assert_same_capture(a, b)
        with SegmentScan(path) as scan:
            list(scan.groups())
        assert not scan.finalized
        assert scan.damage and scan.damage[-1].kind in (DamageKind.TRUNCATED,
                                                        DamageKind.NO_FOOTER)
        assert all(i.index is None or i.index >= expected for i in scan.incomplete)
        assert len(scan.incomplete) <= 1


def test_footerless_file_reads_where_mcap_make_reader_does_not(
    reference: tuple[Path, list[Capture], list[int]], tmp_path: Path
) -> None:
    seg, _, ends = reference
    path = _truncated(seg, tmp_path / "t.mcap", ends[3])  # ends exactly after capture 3
    assert [c.index for c in read_file(path)] == [0, 1, 2, 3]
    with SegmentScan(path) as scan:
        list(scan.groups())
    assert [d.kind for d in scan.damage] == [DamageKind.NO_FOOTER]
    assert scan.incomplete == []


def test_session_with_torn_last_segment(
    reference: tuple[Path, list[Capture], list[int]], tmp_path: Path
) -> None:
    seg, _, ends = reference
    d = tmp_path / "demo" / "s1"
    d.mkdir(parents=True)
    shutil.copy(seg, d / "segment-00000.mcap")
    _truncated(seg, d / "segment-00001.mcap", (ends[1] + ends[2]) // 2)  # mid capture 2
    r = open_session(d)
    got = list(r.captures())
    assert [c.index for c in got] == [*range(N_CAPTURES), 0, 1]
    rep = r.report
    assert not rep.ok
    assert rep.damaged_segments == [d / "segment-00001.mcap"]
    assert [i.index for i in rep.incomplete_captures] == [None]  # torn chunk
    assert [(x.index, x.skipped) for x in rep.duplicates] == [(0, False), (1, False)]
    deduped = list(r.captures(dedupe=True))
    assert [c.index for c in deduped] == list(range(N_CAPTURES))
    assert all(x.skipped for x in r.report.duplicates)


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_corrupted_bytes_never_crash_and_crc_protects_captures(
    reference: tuple[Path, list[Capture], list[int]], tmp_path: Path, data: st.DataObject
) -> None:
    seg, caps, _ = reference
    raw = bytearray(seg.read_bytes())
    n_flips = data.draw(st.integers(1, 4))
    for _ in range(n_flips):
        pos = data.draw(st.integers(0, len(raw) - 1))
        raw[pos] ^= data.draw(st.integers(1, 255))
    path = tmp_path / "c.mcap"
    path.write_bytes(bytes(raw))
    try:
        got = list(read_file(path, load_depth=True, validate_crcs=True))
    except (NotMcapError, FormatError):
        return  # magic or metadata hit: a clear, typed error naming the file
    by_index = {c.index: c for c in caps}
    for c in got:
        assert c.index in by_index
        assert_same_capture(by_index[c.index], c)


def test_crc_mismatch_in_one_chunk_skips_only_that_capture(
    reference: tuple[Path, list[Capture], list[int]], tmp_path: Path
) -> None:
    seg, _, ends = reference
    raw = bytearray(seg.read_bytes())
    raw[ends[2] - 2000] ^= 0xFF  # inside capture 2's compressed data
    path = tmp_path / "c.mcap"
    path.write_bytes(bytes(raw))
    with SegmentScan(path, validate_crcs=True) as scan:
        got = [g.index for g in scan.groups()]
    assert got == [0, 1, 3, 4, 5]
    assert {d.kind for d in scan.damage} & {DamageKind.CRC, DamageKind.CORRUPT}


def test_not_mcap_file_names_the_file(tmp_path: Path) -> None:
    p = tmp_path / "segment-00000.mcap"
    p.write_text("hello, I am a text file\n")
    with pytest.raises(NotMcapError, match=str(p)):
        read_file(p)
    with pytest.raises(NotMcapError, match="not an MCAP file"):
        open_session(tmp_path)


def test_foreign_mcap_gives_format_error(tmp_path: Path) -> None:
    p = tmp_path / "other.mcap"
    with p.open("wb") as f:
        w = McapWriter(f)
        w.start(profile="ros2", library="someone-else")
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        cid = w.register_channel("/chatter", "cdr", sid)
        w.add_message(cid, 1, b"\x00\x01\x00\x00\x01\x00\x00\x00\x00", 1)
        w.finish()
    with pytest.raises(FormatError, match=r"other\.mcap.*not a topo-nbv recording"):
        read_file(p)


def test_newer_format_version_is_refused(session_dir: Path) -> None:
    meta = write_session(session_dir, demo_captures(1))
    (seg,) = list_segments(session_dir)
    raw = seg.read_bytes()
    key = b"format_version\x01\x00\x00\x001"
    assert raw.count(key) == 2  # the record and its copy
    # a newer writer seals its record: change the version and the seal together
    record = session_records(meta)[META_SESSION]
    newer = seal(META_SESSION, {**record, "format_version": "9"})
    old_crc, new_crc = record[SEAL_KEY].encode(), newer[SEAL_KEY].encode()
    assert raw.count(old_crc) == 2
    seg.write_bytes(raw.replace(key, key[:-1] + b"9").replace(old_crc, new_crc))
    with pytest.raises(FormatError, match="format version 9 is not supported"):
        open_session(session_dir)
    # the same change without its seal is damage, not a newer format
    seg.write_bytes(raw.replace(key, key[:-1] + b"9"))
    with SegmentScan(seg) as scan:
        assert scan.meta is None
        assert [d.kind for d in scan.damage] == [DamageKind.CRC, DamageKind.CRC]
        assert all("topo_nbv.session" in d.detail for d in scan.damage)


def test_empty_and_missing_paths(tmp_path: Path) -> None:
    with pytest.raises(NotASessionError):
        open_session(tmp_path)
    with pytest.raises(NotASessionError):
        open_session(tmp_path / "nope")
    empty = tmp_path / "segment-00000.mcap"
    empty.write_bytes(b"")
    assert list(read_file(empty)) == []
    with pytest.raises(FormatError, match="no segment has readable session metadata"):
        open_session(tmp_path)
    assert issubclass(FormatError, RecordingError)


def test_verify_detects_metadata_and_summary_corruption(
    reference: tuple[Path, list[Capture], list[int]], tmp_path: Path
) -> None:
    from recordings.verify import verify

    seg, _, _ = reference
    raw = seg.read_bytes()
    assert verify(seg).ok
    # a metadata value (not covered by any chunk CRC): only the data-section CRC sees it
    key = b"software_version"
    pos = raw.index(key) + len(key) + 5
    bad = bytearray(raw)
    bad[pos] ^= 0x01
    p1 = tmp_path / "meta.mcap"
    p1.write_bytes(bytes(bad))
    res = verify(p1)
    assert not res.ok and any("data section CRC" in p for p in res.problems)
    # a byte in the summary (after the last chunk's message indexes)
    bad = bytearray(raw)
    bad[len(raw) - 100] ^= 0x01
    p2 = tmp_path / "summary.mcap"
    p2.write_bytes(bytes(bad))
    res = verify(p2)
    assert not res.ok and any("CRC" in p or "corrupt" in p for p in res.problems), res.problems
