"""Locks: a second holder is refused with the first holder's PID; death frees the lock."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from daemon.lock import DeviceLock, FileLock, LockHeldError, LockSet, port_lock_name, rig_lock

HOLDER = """
import sys, time
from pathlib import Path
from daemon.lock import FileLock
lock = FileLock(Path(sys.argv[1]), "test rig")
lock.acquire()
print("locked", flush=True)
time.sleep(60)
"""


def start_holder(path: Path) -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(path)], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_second_holder_is_refused_with_the_pid(tmp_path: Path) -> None:
    path = tmp_path / "locks" / "rig.lock"
    proc = start_holder(path)
    try:
        with pytest.raises(LockHeldError) as info:
            FileLock(path, "test rig").acquire()
        assert info.value.holder_pid == proc.pid
        assert f"PID {proc.pid}" in str(info.value)
        assert "test rig" in str(info.value)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    # SIGKILL drops the flock: no stale lock
    with FileLock(path, "test rig") as lock:
        assert lock.held
        assert path.read_text().split("\n")[0] == str(os.getpid())
    assert path.read_text() == ""  # released: PID cleared


def test_lock_is_exclusive_within_one_process_too(tmp_path: Path) -> None:
    a = FileLock(tmp_path / "x.lock", "x")
    a.acquire()
    with pytest.raises(LockHeldError, match=f"PID {os.getpid()}"):
        FileLock(tmp_path / "x.lock", "x").acquire()
    a.release()
    FileLock(tmp_path / "x.lock", "x").acquire()


def test_device_lock_on_a_pty_and_lockset_is_all_or_nothing(tmp_path: Path) -> None:
    master, slave = os.openpty()
    try:
        port = os.ttyname(slave)
        first = rig_lock(tmp_path, port)
        first.acquire()
        assert (tmp_path / port_lock_name(port)).exists()
        # a second daemon using another lock directory is still stopped by the device flock
        second = LockSet([FileLock(tmp_path / "other" / "a.lock", "a"), DeviceLock(port)])
        with pytest.raises(LockHeldError, match="serial port"):
            second.acquire()
        # all or nothing: the file lock taken before the failure was released again
        FileLock(tmp_path / "other" / "a.lock", "a").acquire()
        first.release()
        DeviceLock(port).acquire()
    finally:
        os.close(master)
        os.close(slave)


def test_port_lock_names_are_file_names() -> None:
    assert port_lock_name("/dev/ttyUSB0") == "rig-dev_ttyUSB0.lock"
    assert "/" not in port_lock_name("/dev/serial/by-id/usb-FTDI:1")
