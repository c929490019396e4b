"""Ingest does not keep the clouds of the captures it indexes (keep_per_bucket = 0): its
peak memory does not grow with the number of captures in a session."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

from recordings.synthetic import write_demo_session
from trainer.views.ingest import IngestConfig, ingest

N_POINTS = 4000
CLOUD_BYTES = N_POINTS * 3 * 4  # float32 (N, 3)


def _peak_bytes(root: Path) -> int:
    ingest([root], None, IngestConfig())  # warm up: imports and caches are not the session's
    tracemalloc.start()
    try:
        index = ingest([root], None, IngestConfig())
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(index["demo"].records) > 0
    assert all(r.location.segment is not None for r in index["demo"].records)
    return peak


def test_peak_memory_does_not_grow_with_the_session(tmp_path: Path) -> None:
    small, large = 10, 40
    peaks = {}
    for n in (small, large):
        root = tmp_path / f"rec{n}"
        write_demo_session(root, "demo", n_captures=n, seed=1, n_points=N_POINTS)
        peaks[n] = _peak_bytes(root)
    growth = peaks[large] - peaks[small]
    # keeping every Capture would add one cloud per capture (30 x 48 kB here); records,
    # hashes and bookkeeping are a small fraction of a cloud each
    assert growth < (large - small) * CLOUD_BYTES / 4, peaks
