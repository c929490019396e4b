"""The status file: atomic replacement, JSON round trip, human report."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from daemon.status import (
    DaemonState,
    StatusSnapshot,
    format_duration,
    format_status,
    list_status,
    read_status,
    runtime_dir,
    status_path,
    write_status,
)


def snapshot(**changes: object) -> StatusSnapshot:
    counts = [0] * 200
    counts[0] = 3
    counts[199] = 1
    base = StatusSnapshot(object_name="mug", session_dir="/x/mug/uniform-seed0",
                          pid=os.getpid(), state=DaemonState.RUNNING, planned=5000,
                          completed=1234, ok=1230, failed=4, next_index=1234,
                          seconds_per_pose=2.1, eta_s=2.1 * 3766, bucket_counts=tuple(counts),
                          last_error="MoveTimeoutError: yaw stalled", updated_ns=1)
    return base.with_(**changes)


def test_round_trip_and_atomic_replace(tmp_path: Path) -> None:
    path = status_path(tmp_path, "mug")
    write_status(path, snapshot())
    write_status(path, snapshot(completed=1235))
    assert read_status(path) == snapshot(completed=1235)
    assert [p.name for p in tmp_path.iterdir()] == ["mug.status.json"]  # no temp files left
    assert json.loads(path.read_text())["alive"] is True
    assert oct(path.stat().st_mode & 0o777) == "0o644"
    assert list_status(tmp_path) == [snapshot(completed=1235)]


def test_progress_line_is_the_systemd_status() -> None:
    assert snapshot().progress_line() == "1234/5000 poses, 4 failed, 2.10 s/pose, ETA 2h11m"
    assert format_duration(42) == "42s" and format_duration(185) == "3m05s"


def test_report_names_a_dead_daemon_and_shows_coverage() -> None:
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    report = format_status(snapshot(pid=int(dead.stdout)))
    assert "is gone" in report and "re-run to resume" in report
    assert "1234/5000 poses" in report and "MoveTimeoutError" in report
    assert "coverage:  2/200 buckets" in report and "min 0 max 3" in report
    assert f"pid {os.getpid()}" in format_status(snapshot())  # alive


def test_runtime_dir_follows_systemd_then_xdg() -> None:
    assert runtime_dir({"RUNTIME_DIRECTORY": "/run/nbv-capture"}) == Path("/run/nbv-capture")
    assert runtime_dir({"XDG_RUNTIME_DIR": "/run/user/7"}) == Path("/run/user/7/nbv-capture")
    assert runtime_dir({}).name.startswith("nbv-capture-")
