"""Ingest of real recording files: view index, torn segments, top-K clouds, content hash."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from recordings.layout import list_segments
from recordings.reader import read_file
from trainer.errors import DataError
from trainer.testing.rig import PinholeCamera, SyntheticRig, block_with_hole, write_session
from trainer.views.ingest import IngestConfig, ingest, load_clouds

CAM = PinholeCamera(stride=8)  # a few hundred points per view: fast files


def poses(n: int, seed: int) -> list[tuple[int, int]]:
    rng = np.random.default_rng(seed)
    return [
        (int(y), int(p))
        for y, p in zip(rng.integers(0, 4096, n), rng.integers(1024, 3073, n), strict=True)
    ]


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("rec")
    scene = SyntheticRig(block_with_hole(), camera=CAM)
    rng = np.random.default_rng(0)
    write_session(
        root / "block" / "s1", scene, poses(30, 1), rng, failed=(3, 17), captures_per_segment=8
    )
    write_session(root / "block" / "s2", scene, poses(12, 2), rng, captures_per_segment=5)
    write_session(root / "other" / "s1", scene, poses(6, 3), rng, object_name="other")
    return root


def test_index_every_ok_capture(recordings: Path) -> None:
    idx = ingest([recordings])
    assert sorted(idx) == ["block", "other"]
    block = idx["block"]
    assert len(block.records) == 30 - 2 + 12
    assert [s.session_id for s in block.sessions] == ["s1", "s2"]
    s1 = block.sessions[0]
    assert (s1.n_captures, s1.n_ok, s1.n_failed, s1.n_skipped) == (30, 28, 2, 0)
    expected = [p for i, p in enumerate(poses(30, 1)) if i not in (3, 17)] + poses(12, 2)
    assert [(r.yaw_ticks, r.pitch_ticks) for r in block.records] == expected
    grid = block.grid
    for r in block.records:
        assert r.action == grid.bucket_of(r.yaw_ticks, r.pitch_ticks)
        assert r.yaw_rad == pytest.approx(grid.yaw_axis.angle_rad(r.yaw_ticks))
        assert r.n_points > 0
        seg = r.location.segment
        assert seg is not None and seg.parent == r.location.session_dir
        assert r.capture_index in {c.index for c in read_file(seg)}
    assert block.records[0].session_id == "s1" and block.records[-1].session_id == "s2"
    assert sum(block.coverage.counts) == len(block.records)
    assert "40 views from 2 session(s)" in block.summary()
    assert "2 failed poses" in block.summary()


def test_objects_filter_and_missing_object(recordings: Path) -> None:
    assert list(ingest([recordings], ["other"])) == ["other"]
    with pytest.raises(DataError, match=r"'nothing'.*objects found: block, other"):
        ingest([recordings], ["nothing"])
    with pytest.raises(DataError, match="does not exist"):
        ingest([recordings / "missing"])


def test_same_session_twice_is_refused(recordings: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(recordings / "other", copy / "other")
    with pytest.raises(DataError, match="in two places"):
        ingest([recordings, copy], ["other"])
    # the same directory passed twice is the same session, not a duplicate
    assert len(ingest([recordings, recordings / "other"], ["other"])["other"].records) == 6


def test_content_hash_is_deterministic_and_tracks_changes(recordings: Path, tmp_path: Path) -> None:
    a = ingest([recordings], ["other"])["other"].content_hash
    b = ingest([recordings], ["other"])["other"].content_hash
    assert a == b
    # moving the recording does not change its content
    shutil.copytree(recordings / "other", tmp_path / "moved" / "other")
    assert ingest([tmp_path / "moved"])["other"].content_hash == a
    # another capture does
    scene = SyntheticRig(block_with_hole(), camera=CAM)
    write_session(
        tmp_path / "moved" / "other" / "s2",
        scene,
        poses(1, 9),
        np.random.default_rng(1),
        object_name="other",
    )
    assert ingest([tmp_path / "moved"])["other"].content_hash != a


def test_streaming_top_k_equals_the_selection_and_load_clouds(recordings: Path) -> None:
    for k in (1, 2):
        idx = ingest([recordings], ["block"], IngestConfig(keep_per_bucket=k))["block"]
        sel = idx.selection(k)
        assert sorted(idx.kept_clouds) == sorted(sel.selected_positions())
        plain = ingest([recordings], ["block"])["block"]
        assert plain.kept_clouds == {}
        loaded = load_clouds(plain, sel.selected_positions())
        for pos, pts in idx.kept_clouds.items():
            np.testing.assert_array_equal(loaded[pos], pts)
            assert pts.shape == (idx.records[pos].n_points, 3)
    # a cloud not kept is read from its segment
    far = [r.position for r in plain.records if r.position not in idx.kept_clouds][:3]
    got = load_clouds(idx, far)
    assert sorted(got) == far
    assert all(len(got[p]) == plain.records[p].n_points for p in far)


def _chunk_ends(seg: Path) -> list[int]:
    with seg.open("rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        return sorted(c.chunk_start_offset + c.chunk_length for c in summary.chunk_indexes)


def test_torn_last_segment_keeps_every_complete_capture(tmp_path: Path) -> None:
    scene = SyntheticRig(block_with_hole(), camera=CAM)
    sdir = tmp_path / "rec" / "block" / "torn"
    write_session(sdir, scene, poses(13, 4), np.random.default_rng(2), captures_per_segment=5)
    segs = list_segments(sdir)
    assert len(segs) == 3  # 5 + 5 + 3 captures
    before = ingest([tmp_path / "rec"])["block"]
    ends = _chunk_ends(segs[-1])
    assert len(ends) == 3
    # cut the last segment in the middle of its third capture (capture 12): the writer
    # died while writing it
    data = segs[-1].read_bytes()
    segs[-1].write_bytes(data[: (ends[1] + ends[2]) // 2])
    after = ingest([tmp_path / "rec"])["block"]
    assert [r.capture_index for r in after.records] == list(range(12))
    (s,) = after.sessions
    assert s.n_captures == 12
    assert segs[-1] in s.damaged_segments
    assert s.skipped and any(segs[-1].name in line for line in s.skipped)
    assert after.content_hash != before.content_hash
    for r_before, r_after in zip(before.records, after.records, strict=False):
        assert r_before == r_after or r_before.capture_index == 12
    # the complete captures' clouds still load from the torn segment
    clouds = load_clouds(after, [10, 11])
    assert [len(clouds[p]) for p in (10, 11)] == [after.records[p].n_points for p in (10, 11)]


def test_changed_recording_is_detected_when_loading(recordings: Path, tmp_path: Path) -> None:
    shutil.copytree(recordings / "other", tmp_path / "r" / "other")
    idx = ingest([tmp_path / "r"])["other"]
    shutil.rmtree(tmp_path / "r" / "other" / "s1")
    scene = SyntheticRig(block_with_hole(), camera=CAM)
    write_session(
        tmp_path / "r" / "other" / "s1",
        scene,
        poses(6, 99),
        np.random.default_rng(5),
        object_name="other",
    )
    with pytest.raises(DataError, match="changed since it was indexed"):
        load_clouds(idx, [0])
