"""Resumable after SIGKILL: a run killed mid-way keeps its committed batches, and the next
run computes exactly the rest."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from trainer.hashtable import HashConfig, load_tables, run
from trainer.testing.view_sources import SyntheticSource
from trainer.topology import compute_betti

SOURCE = SyntheticSource(objects=("torus",), n_yaw=4, n_pitch=3, points_per_view=700)
N_ENTRIES = 12 * 13 // 2

CHILD = """
import sys
from pathlib import Path
from trainer.hashtable import HashConfig, run
from trainer.testing.view_sources import SyntheticSource
src = SyntheticSource(objects=("torus",), n_yaw=4, n_pitch=3, points_per_view=700)
run(HashConfig(src, Path(sys.argv[1]), workers=1, commit_every=4, progress=False))
"""


def _count(path: Path) -> int:
    if not path.exists():
        return 0
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as conn:
            return int(conn.execute("SELECT COUNT(*) FROM betti").fetchone()[0])
    except sqlite3.OperationalError:  # not created yet
        return 0


def test_sigkill_loses_at_most_the_open_batch(tmp_path: Path) -> None:
    db = tmp_path / "kill.sqlite"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(db)])
    try:
        deadline = time.monotonic() + 60
        while _count(db) < 8 and time.monotonic() < deadline and child.poll() is None:
            time.sleep(0.05)
        os.kill(child.pid, signal.SIGKILL)
        assert child.wait(10) == -signal.SIGKILL
    finally:
        if child.poll() is None:
            child.kill()
    kept = _count(db)
    assert 8 <= kept < N_ENTRIES, kept
    assert kept % 4 == 0  # whole batches only: the open one was lost

    resumed = run(HashConfig(SOURCE, db, workers=1, progress=False))
    assert resumed.n_before == kept and resumed.n_computed == N_ENTRIES - kept
    assert resumed.complete
    (table,) = load_tables(db).values()
    views = SOURCE.open().views("torus")
    for a, b in [(0, 0), (0, 1), (3, 7), (11, 11)]:  # before and after the kill alike
        union = views.clouds[a] if a == b else np.concatenate([views.clouds[a], views.clouds[b]])
        np.testing.assert_array_equal(table.betti[a, b, :, 1], compute_betti(union).beta1)
