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
    session_status_path,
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
    own = session_status_path(tmp_path, "mug", "/x/mug/uniform-seed0")
    # the session's own file and the object's link to it; no temp files left
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["mug.status.json", own.name])
    assert path.is_symlink() and path.resolve() == own.resolve()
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


def _dead_pid() -> int:
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    return int(proc.stdout)


def test_two_sessions_of_one_object_keep_their_own_status(tmp_path: Path) -> None:
    """Issue 19.9: a second session of the object must not overwrite the first's status."""
    path = status_path(tmp_path, "mug")
    a = snapshot(session_dir="/x/mug/uniform-seed0", completed=10)
    b = snapshot(session_dir="/y/mug/stratified-seed3", completed=77, schedule="stratified")
    write_status(path, a)
    write_status(path, b)  # both alive (this pid) and running
    write_status(path, a.with_(completed=11))
    assert read_status(session_status_path(tmp_path, "mug", a.session_dir)).completed == 11
    assert read_status(session_status_path(tmp_path, "mug", b.session_dir)).completed == 77
    assert read_status(path).session_dir == a.session_dir  # the first live session keeps it
    listed = list_status(tmp_path, "mug")
    assert sorted(s.completed for s in listed) == [11, 77]  # each once, the link skipped
    assert list_status(tmp_path, "cup") == []
    # the holder finishes: the next write of the other session takes the object's link
    write_status(path, a.with_(state=DaemonState.DONE))
    write_status(path, b.with_(completed=78))
    assert read_status(path).completed == 78
    assert read_status(session_status_path(tmp_path, "mug", a.session_dir)).state \
        is DaemonState.DONE


def test_a_dead_holder_and_an_old_plain_file_are_taken_over(tmp_path: Path) -> None:
    path = status_path(tmp_path, "mug")
    old = snapshot(session_dir="/old/mug/uniform-seed0", pid=_dead_pid(), completed=5)
    path.write_text(old.to_json())  # the previous layout: one plain file per object
    new = snapshot(session_dir="/new/mug/uniform-seed1", completed=1)
    write_status(path, new)
    assert read_status(path) == new
    kept = session_status_path(tmp_path, "mug", old.session_dir)
    assert read_status(kept).completed == 5  # the old session's status is kept, not lost
    # a running holder whose process is gone is stale: the link moves to a live session
    write_status(path, new.with_(pid=_dead_pid()))
    third = snapshot(session_dir="/third/mug/uniform-seed2", completed=9)
    write_status(path, third)
    assert read_status(path).session_dir == third.session_dir
    assert len(list_status(tmp_path)) == 3


def test_a_status_of_a_huge_plan_is_refused_like_the_plan() -> None:
    """Issue 19.6: the session's status is built before its index list; a plan beyond
    MAX_POSES stops there with the --poses message (exit 2 in the CLI)."""
    import pytest

    from daemon.errors import ConfigError
    from daemon.schedule import MAX_POSES

    assert snapshot(planned=MAX_POSES).planned == MAX_POSES
    with pytest.raises(ConfigError, match=r"--poses = 1000000000 is outside 1\.\.1,000,000"):
        snapshot(planned=10**9)


def test_an_impossible_status_file_is_a_value_error_naming_it(tmp_path: Path) -> None:
    import pytest

    path = tmp_path / "mug.status.json"
    data = json.loads(snapshot().to_json())
    data["planned"] = 10**9
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"mug\.status\.json"):
        read_status(path)
    assert list_status(tmp_path) == []  # skipped, not a crash of `nbv-capture status`


# ------------------------------------------------------------------ nbv-capture status
def _status_cli(*args: str) -> tuple[int, str]:
    from click.testing import CliRunner

    from daemon.cli import main

    res = CliRunner().invoke(main, ["status", *args])
    return res.exit_code, res.output


def test_status_of_an_object_lists_every_session_current_first(tmp_path: Path) -> None:
    """Issue 19.9: each session has its own file; ``status --object`` shows all of them,
    the one the object's link points at (the first live session) first."""
    path = status_path(tmp_path, "mug")
    a = snapshot(session_dir="/x/mug/uniform-seed0", completed=10, updated_ns=5)
    b = snapshot(session_dir="/y/mug/stratified-seed3", completed=77, schedule="stratified",
                 updated_ns=9, pid=_dead_pid(), state=DaemonState.STOPPED)
    write_status(path, a)  # a holds the link (alive, running)
    write_status(path, b)  # b later, newer, but it does not take the link from a
    write_status(status_path(tmp_path, "cup"), snapshot(object_name="cup",
                                                        session_dir="/x/cup/uniform-seed0"))
    code, out = _status_cli("--object", "mug", "--runtime-dir", str(tmp_path))
    assert code == 0, out
    assert out.count("object:    mug") == 2 and "cup" not in out
    assert out.index("/x/mug/uniform-seed0") < out.index("/y/mug/stratified-seed3")
    assert "10/5000 poses" in out and "77/5000 poses" in out
    code, out = _status_cli("--object", "mug", "--json", "--runtime-dir", str(tmp_path))
    assert code == 0, out
    docs = json.loads(out)
    assert [(d["session_dir"], d["completed"]) for d in docs] == [
        ("/x/mug/uniform-seed0", 10), ("/y/mug/stratified-seed3", 77)]
    assert [d["alive"] for d in docs] == [True, False]
    # every session of every object, each once (the object links are not counted again)
    code, out = _status_cli("--json", "--runtime-dir", str(tmp_path))
    assert code == 0 and sorted(d["object_name"] for d in json.loads(out)) == [
        "cup", "mug", "mug"]


def test_status_of_an_object_reads_the_old_layout_and_names_what_is_missing(
        tmp_path: Path) -> None:
    old = snapshot(session_dir="/old/mug/uniform-seed0", completed=5)
    status_path(tmp_path, "mug").write_text(old.to_json())  # one plain file per object
    code, out = _status_cli("--object", "mug", "--json", "--runtime-dir", str(tmp_path))
    assert code == 0 and [d["completed"] for d in json.loads(out)] == [5]
    code, out = _status_cli("--object", "cup", "--runtime-dir", str(tmp_path))
    assert code == 1 and "no status for object 'cup'" in out and str(tmp_path) in out
    status_path(tmp_path, "mug").write_text("{not json")
    code, out = _status_cli("--object", "mug", "--runtime-dir", str(tmp_path))
    assert code == 1 and "cannot read" in out and "mug.status.json" in out
    assert "Traceback" not in out


def test_run_refuses_more_poses_than_max_poses_before_touching_anything(
        tmp_path: Path) -> None:
    """Issue 19.6: ``--poses`` is bounded by daemon.schedule.MAX_POSES (exit 2, named)."""
    from daemon import cli_capture
    from daemon.schedule import MAX_POSES

    assert cli_capture.MAX_POSES == MAX_POSES  # the CLI's copy of the bound
    from click.testing import CliRunner

    from daemon.cli import main

    out = tmp_path / "out"
    for args in (["--poses", str(MAX_POSES + 1)], ["--poses", "1000000000"]):
        res = CliRunner().invoke(main, ["run", "--sim", "--object", "bunny", *args,
                                        "--out", str(out), "--runtime-dir", str(tmp_path)])
        assert res.exit_code == 2, res.output
        assert "--poses" in res.output and "1<=x<=1000000" in res.output
    res = CliRunner().invoke(main, ["run", "--sim", "--object", "bunny", "--out", str(out),
                                    "--runtime-dir", str(tmp_path)],
                             env={"NBV_CAPTURE_POSES": str(MAX_POSES + 1)})
    assert res.exit_code == 2 and "1<=x<=1000000" in res.output
    assert not out.exists()
    help_text = CliRunner().invoke(main, ["run", "--help"]).output
    assert "1<=x<=1000000" in help_text
