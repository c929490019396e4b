"""The reader streams: peak memory stays at a few captures, not the file."""

from __future__ import annotations

import dataclasses
import tracemalloc
from pathlib import Path

import numpy as np

from recordings.layout import list_segments
from recordings.reader import open_session
from recordings.synthetic import demo_intrinsics, demo_meta, make_demo_capture
from recordings.writer import SessionWriter


def test_reading_is_memory_bounded(tmp_path: Path) -> None:
    intr = demo_intrinsics(320, 240)
    base = make_demo_capture(0, np.random.default_rng(0), intrinsics=intr, n_points=2000)
    assert base.depth is not None
    capture_bytes = base.depth.nbytes + base.points_m.nbytes  # ~178 kB
    n = 60
    d = tmp_path / "demo" / "s"
    with SessionWriter(d, demo_meta(planned_poses=n, intrinsics=intr), fsync=False,
                       compression="none", captures_per_segment=1000) as w:
        for i in range(n):
            w.write_capture(dataclasses.replace(base, index=i))
    (seg,) = list_segments(d)
    assert seg.stat().st_size > 40 * capture_bytes  # the file is far bigger than a capture

    reader = open_session(d)
    tracemalloc.start()
    try:
        count = 0
        for c in reader.captures(load_depth=True):
            assert c.depth is not None
            count += 1
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert count == n
    assert peak < 12 * capture_bytes, f"peak {peak} B for captures of {capture_bytes} B"
