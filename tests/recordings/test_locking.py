"""The one lock helper (recordings.locking): a held lock names its holder; a blocking
lock waits for the holder; the daemon's and the importer's locks are the same flock."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from daemon.lock import FileLock as DaemonFileLock
from daemon.lock import LockHeldError as DaemonLockHeld
from recordings.locking import FileLock, LockError, LockHeldError


def test_a_second_holder_is_refused_naming_the_first(tmp_path: Path) -> None:
    path = tmp_path / "a" / ".s.lock"
    with FileLock(path, "session s"):
        assert path.read_text().split("\n")[0].isdigit()  # the holder's PID
        with pytest.raises(LockHeldError) as err:
            FileLock(path, "session s").acquire()
        assert err.value.holder_pid is not None and "session s is already in use" in str(err.value)
        # the daemon's lock on the same file is refused too, with the daemon's error
        with pytest.raises(DaemonLockHeld):
            DaemonFileLock(path, "capture session").acquire()
    assert path.read_text() == ""  # released: the PID is cleared
    with DaemonFileLock(path, "capture session"), pytest.raises(LockHeldError):
        FileLock(path, "import").acquire()


def test_a_blocking_lock_waits_for_the_holder(tmp_path: Path) -> None:
    path = tmp_path / ".lock"
    holder = FileLock(path, "store")
    holder.acquire()
    got: list[float] = []

    def wait() -> None:
        with FileLock(path, "store", blocking=True):
            got.append(time.monotonic())

    t = threading.Thread(target=wait)
    t.start()
    time.sleep(0.3)
    assert not got  # still waiting
    released = time.monotonic()
    holder.release()
    t.join(timeout=10)
    assert got and got[0] >= released


def test_an_unwritable_place_is_a_lock_error_naming_it(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(LockError) as err:
        FileLock(blocker / ".lock", "the view store").acquire()
    assert str(blocker / ".lock") in str(err.value)
