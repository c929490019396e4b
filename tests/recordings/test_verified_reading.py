"""Issue 19, items 1 and 3: what is read is verified, and one bad byte loses one capture.

Flipped bytes inside chunks (which zstd usually still decompresses), in metadata
records, in a chunk's length or opcode: no reader path (``read_file``, ``open_session``,
``survey``/``info``, ``recover``) ever yields a capture that differs from what was
written, and everything outside the damaged record is still read.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from recordings.layout import list_segments
from recordings.mcapio import DamageKind, DropCause, SegmentScan
from recordings.reader import open_session, read_file
from recordings.recover import recover_file
from recordings.segment import QOS_KEY, SegmentFile
from recordings.survey import survey
from recordings.types import Capture
from recordings.verify import verify
from tests.recordings.conftest import assert_same_capture, demo_captures, write_session

N = 6


def _chunks(seg: Path) -> list[tuple[int, int]]:
    """(start offset, length) of every chunk record, from the summary."""
    with seg.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return sorted((c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes)


def _flip(src: bytes, offset: int, dst: Path) -> Path:
    b = bytearray(src)
    b[offset] ^= 0x5A
    dst.write_bytes(bytes(b))
    return dst


def _all_equal_to_written(got: list[Capture], written: list[Capture]) -> None:
    by_index = {c.index: c for c in written}
    assert len({c.index for c in got}) == len(got)
    for c in got:
        assert_same_capture(by_index[c.index], c, depth=c.depth is not None)


@pytest.fixture(scope="module")
def ref(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Capture]]:
    d = tmp_path_factory.mktemp("ver") / "demo" / "s1"
    caps = demo_captures(N, failed=(4,))
    write_session(d, caps)
    (seg,) = list_segments(d)
    return seg, caps


def test_flipped_chunk_bytes_never_reach_a_result(ref: tuple[Path, list[Capture]],
                                                  tmp_path: Path) -> None:
    seg, caps = ref
    raw = seg.read_bytes()
    chunks = _chunks(seg)
    rng = np.random.default_rng(19)
    n_crc = 0
    for k in range(40):
        start, length = chunks[k % len(chunks)]
        off = int(rng.integers(start + 60, start + length))  # inside the compressed records
        path = _flip(raw, off, tmp_path / "f.mcap")
        got = list(read_file(path, load_depth=True))
        _all_equal_to_written(got, caps)
        assert len(got) == N - 1, off  # exactly the damaged chunk's capture is dropped
        s = survey(path)
        assert len(s.captures) == N - 1 and len(s.incomplete) == 1
        out = tmp_path / f"r{k}.mcap"
        res = recover_file(path, out, fsync=False)
        assert res.saved == N - 1 and res.lost_count == 1
        cause = res.lost[0].cause
        assert cause in (DropCause.CRC, DropCause.CORRUPT)
        n_crc += cause is DropCause.CRC
        assert f"1 {cause.value}:" in res.describe_dropped()
        _all_equal_to_written(list(read_file(out, load_depth=True)), caps)
        lost = chunks.index((start, length))
        # the copy is undamaged; only the gap it honestly has is reported
        gap = [f"missing capture indices: {lost}"] if 0 < lost < N - 1 else []
        assert verify(out).problems == gap
        if cause is DropCause.CRC:
            # the damaged chunk's messages name its capture, for the report only
            assert res.lost[0].claimed_index in (None, lost)
    assert n_crc > 0  # most flips decompress: only the CRC catches them


def test_first_chunk_damaged_later_captures_keep_their_channels(
    ref: tuple[Path, list[Capture]], tmp_path: Path
) -> None:
    seg, caps = ref
    raw = seg.read_bytes()
    start, length = _chunks(seg)[0]
    damaged = _flip(raw, start + length // 2, tmp_path / "d.mcap")
    _all_equal_to_written(list(read_file(damaged)), caps)
    assert [c.index for c in read_file(damaged)] == list(range(1, N))
    # the same without a footer (the writer died): the channels come from later chunks
    footerless = tmp_path / "nf.mcap"
    footerless.write_bytes(damaged.read_bytes()[:_chunks(seg)[-1][0]])
    assert [c.index for c in read_file(footerless)] == list(range(1, N - 1))


def test_channels_from_the_summary_when_chunks_do_not_repeat_them(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Files written before chunks repeated their channels: the summary's copy is used."""
    monkeypatch.setattr(SegmentFile, "_repeat_channels", lambda self, ids: None)
    d = tmp_path / "old" / "demo" / "s1"
    caps = demo_captures(N)
    write_session(d, caps)
    (seg,) = list_segments(d)
    start, length = _chunks(seg)[0]
    damaged = _flip(seg.read_bytes(), start + length // 2, tmp_path / "d.mcap")
    got = list(read_file(damaged))
    assert [c.index for c in got] == list(range(1, N))
    _all_equal_to_written(got, caps)


def test_every_chunk_repeats_its_schemas_and_channels_with_qos(
    ref: tuple[Path, list[Capture]]
) -> None:
    from mcap.records import Channel, Chunk, Message, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    seg, _ = ref
    with seg.open("rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) == N
    for chunk in chunks:
        recs = breakup_chunk(chunk, validate_crc=True)
        chans = {r.id: r for r in recs if isinstance(r, Channel)}
        schemas = {r.id for r in recs if isinstance(r, Schema)}
        used = {r.channel_id for r in recs if isinstance(r, Message)}
        assert used <= set(chans) and {chans[c].schema_id for c in used} <= schemas
        assert all(QOS_KEY in c.metadata and "reliability: 1" in c.metadata[QOS_KEY]
                   for c in chans.values())


def test_metadata_flip_loses_no_capture_of_a_multi_segment_session(tmp_path: Path) -> None:
    d = tmp_path / "rec" / "demo" / "s1"
    caps = demo_captures(N)
    write_session(d, caps, captures_per_segment=3)
    first, second = list_segments(d)
    raw = first.read_bytes()
    key = b"rig_geometry"
    at = raw.index(key) + len(key) + 40  # inside the rig record's JSON value
    _flip(raw, at, first)
    reader = open_session(d)
    got = list(reader.captures())
    assert [c.index for c in got] == list(range(N))
    _all_equal_to_written(got, caps)
    damage, data_crc = reader.report.damage  # the record, then the data section's CRC
    assert damage.kind is DamageKind.CRC and "topo_nbv.rig" in damage.detail
    assert data_crc.kind is DamageKind.CRC and "data section" in data_crc.detail
    v = verify(d)
    assert not v.ok and any("topo_nbv.rig" in p for p in v.problems)
    del second


def test_broken_framing_resumes_at_the_next_chunk_of_the_summary(
    ref: tuple[Path, list[Capture]], tmp_path: Path
) -> None:
    seg, caps = ref
    raw = seg.read_bytes()
    start, _ = _chunks(seg)[1]
    for off, what in ((start + 1 + 5, "length"), (start, "opcode")):
        path = _flip(raw, off, tmp_path / f"{what}.mcap")
        got = list(read_file(path))
        _all_equal_to_written(got, caps)
        assert [c.index for c in got] == [0, 2, 3, 4, 5], what
        with SegmentScan(path) as scan:
            list(scan.groups())
        assert scan.damage, what
        res = recover_file(path, tmp_path / f"{what}-rec.mcap", fsync=False)
        assert res.saved == N - 1
        assert res.damage, what


def test_without_a_summary_reading_resumes_at_the_next_chunk_found(
    ref: tuple[Path, list[Capture]], tmp_path: Path
) -> None:
    seg, caps = ref
    chunks = _chunks(seg)
    raw = seg.read_bytes()[: chunks[-1][0] + chunks[-1][1]]  # the writer died: no footer
    start, _ = chunks[2]
    path = _flip(raw, start + 1 + 4, tmp_path / "nf.mcap")  # capture 2's chunk length
    got = list(read_file(path))
    _all_equal_to_written(got, caps)
    assert [c.index for c in got] == [0, 1, 3, 4, 5]
    with SegmentScan(path) as scan:
        list(scan.groups())
    assert any("found by scanning" in d.detail for d in scan.damage)


def test_damaged_magic_and_lost_session_record_name(tmp_path: Path) -> None:
    d = tmp_path / "rec" / "demo" / "s1"
    caps = demo_captures(N)
    write_session(d, caps, captures_per_segment=3)
    first, _ = list_segments(d)
    raw = first.read_bytes()
    _flip(raw, 3, first)  # a byte of the MCAP magic
    got = list(open_session(d).captures())
    assert [c.index for c in got] == list(range(N))
    name = raw.index(b"topo_nbv.session")
    _flip(raw, name + 10, first)  # the session record's name
    reader = open_session(d)
    assert [c.index for c in reader.captures()] == list(range(N))
    # the flipped record is damage (its seal covers its name); its copy is used
    assert any("CRC" in x.detail for x in reader.report.damage)
    assert reader.report.segments[0].captures == 3


def test_a_zero_filled_tail_is_a_torn_end(ref: tuple[Path, list[Capture]],
                                          tmp_path: Path) -> None:
    """A power cut can leave the file's last blocks as zeros: still a torn end (the
    daemon's resume repairs those), not corruption."""
    seg, _ = ref
    chunks = _chunks(seg)
    raw = seg.read_bytes()[: chunks[3][0]] + bytes(5000)
    path = tmp_path / "zeros.mcap"
    path.write_bytes(raw)
    got = list(read_file(path))
    assert [c.index for c in got] == [0, 1, 2]
    with SegmentScan(path) as scan:
        list(scan.groups())
    assert [d.kind for d in scan.damage] == [DamageKind.TRUNCATED]


def test_a_damaged_attachment_comes_from_another_segment(tmp_path: Path) -> None:
    from tests.recordings.conftest import ATTACHMENTS

    d = tmp_path / "rec" / "demo" / "s1"
    write_session(d, demo_captures(4), captures_per_segment=2)
    first = list_segments(d)[0]
    raw = first.read_bytes()
    at = raw.index(b"[yaw]\nid = 2")
    _flip(raw, at + 3, first)
    reader = open_session(d)
    assert reader.attachments() == ATTACHMENTS
    with SegmentScan(first) as scan:
        assert {a.name for a in scan.attachments} == set(ATTACHMENTS) - {"motors.toml"}
