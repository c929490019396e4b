"""Issue 19, item 2: the ingest skips a damaged capture with a named reason.

A capture whose chunk CRC failed (a flipped byte that still decompresses), and captures
whose clouds pass every CRC but cannot be what the rig recorded (non-finite or absurd
coordinates, outside the recorded crop box), are counted as skipped, named, and never
indexed nor kept as a bucket's representative cloud.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from recordings.layout import list_segments
from recordings.rig import RigGeometry
from recordings.synthetic import demo_meta, demo_points
from recordings.types import Capture, CaptureStatus
from recordings.writer import SessionWriter
from trainer.errors import ConfigError
from trainer.views.ingest import (
    DAMAGE_NON_FINITE,
    DAMAGE_OUTSIDE_CROP,
    IngestConfig,
    check_capture,
    ingest,
)

RIG = RigGeometry()
N = 8


def _capture(i: int, points: np.ndarray) -> Capture:
    return Capture(
        index=i, object_name="demo", status=CaptureStatus.OK,
        goal_yaw_ticks=100 * i, goal_pitch_ticks=2048, yaw_ticks=100 * i, pitch_ticks=2048,
        reached_tolerance=True, move_duration_s=1.0, stamp_ns=1_700_000_000_000_000_000 + i,
        points_m=np.asarray(points, dtype=np.float32),
    )


def _session(root: Path, bad: dict[int, np.ndarray]) -> Path:
    d = root / "demo" / "s1"
    rng = np.random.default_rng(5)
    meta = dataclasses.replace(demo_meta(planned_poses=N, seed=1), object_name="demo")
    with SessionWriter(d, meta, fsync=False) as w:
        for i in range(N):
            w.write_capture(_capture(i, bad.get(i, demo_points(300, RIG, rng))))
    return d


def test_check_capture_limits() -> None:
    rng = np.random.default_rng(1)
    good = demo_points(500, RIG, rng)
    assert check_capture(good, RIG) is None
    centre = RIG.object_centre_camera_m()
    edge = np.array([centre + RIG.crop_half_extent_m * np.array([1.0, -1.0, 1.0])])
    assert check_capture(edge.astype(np.float32), RIG) is None  # the box is inclusive
    nan = good.copy()
    nan[3, 1] = np.nan
    inf = good.copy()
    inf[0, 0] = np.inf
    far = good.copy()
    far[7] = (0.0, 0.0, 1e21)
    out = good.copy()
    out[2, 0] = centre[0] + RIG.crop_half_extent_m + 0.01
    assert check_capture(nan, RIG)[0] == DAMAGE_NON_FINITE  # type: ignore[index]
    assert check_capture(inf, RIG)[0] == DAMAGE_NON_FINITE  # type: ignore[index]
    assert check_capture(far, RIG)[0] == DAMAGE_OUTSIDE_CROP  # type: ignore[index]
    assert check_capture(out, RIG)[0] == DAMAGE_OUTSIDE_CROP  # type: ignore[index]
    with pytest.raises(ConfigError, match="crop_margin_m"):
        IngestConfig(crop_margin_m=float("nan"))


def test_damaged_captures_are_skipped_named_and_never_kept(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    base = demo_points(300, RIG, rng)
    far = base.copy()
    far[10] = (0.0, 0.0, 1e21)  # the point at 1e21 m, with a valid CRC
    nan = base.copy()
    nan[0] = np.nan
    d = _session(tmp_path / "rec", {2: far, 5: nan})
    # and a flipped byte inside capture 6's chunk (most such flips still decompress)
    (seg,) = list_segments(d)
    with seg.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    start, length = sorted((c.chunk_start_offset, c.chunk_length)
                           for c in summary.chunk_indexes)[6]
    raw = bytearray(seg.read_bytes())
    raw[start + length // 2] ^= 0x10
    seg.write_bytes(bytes(raw))

    idx = ingest([tmp_path / "rec"], cfg=IngestConfig(n_yaw=20, n_pitch=10, keep_per_bucket=3))
    demo = idx["demo"]
    (s,) = demo.sessions
    indexed = {r.capture_index for r in demo.records}
    assert indexed == {0, 1, 3, 4, 7}
    assert {(c.capture_index, c.reason) for c in s.damaged} == {
        (2, DAMAGE_OUTSIDE_CROP), (5, DAMAGE_NON_FINITE)}
    assert s.n_incomplete == 1  # the CRC-failed chunk
    assert s.n_skipped == 3 == demo.n_skipped
    assert s.n_captures == N - 1 and s.n_ok == N - 1 - 2
    text = "; ".join(s.skipped)
    assert "outside_crop" in text and "non_finite" in text and "CRC" in text
    assert "3 captures skipped" in demo.summary()
    for pts in demo.kept_clouds.values():
        assert check_capture(pts, RIG) is None
