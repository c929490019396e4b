"""Exclusive advisory ``flock`` locks that name their holder: the one lock helper of the
project (the capture daemon's session and rig locks, ``nbv-rec import``'s session lock,
the trainer's view store).

Each lock is a small file holding the holder's PID and command line, locked with
``flock(LOCK_EX)`` (``LOCK_NB`` unless ``blocking``). The kernel drops the lock when the
holder dies (even by SIGKILL), so there are no stale locks to clean up. Another holder
gives :class:`LockHeldError`, whose message names its PID.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import sys
import time
from pathlib import Path
from types import TracebackType
from typing import Self

from recordings.errors import RecordingError


class LockError(RecordingError):
    """The lock file could not be created, opened or locked (permissions, a missing or
    read-only directory)."""


class LockHeldError(LockError):
    """Another process holds the lock."""

    def __init__(self, what: str, path: Path, holder_pid: int | None, holder_cmd: str) -> None:
        self.what = what
        self.path = path
        self.holder_pid = holder_pid
        self.holder_cmd = holder_cmd
        who = f"PID {holder_pid}" if holder_pid is not None else "another process (PID unknown)"
        cmd = f" ({holder_cmd})" if holder_cmd else ""
        super().__init__(f"{what} is already in use by {who}{cmd}; lock file {path}")


def read_holder(path: Path) -> tuple[int | None, str]:
    """PID and command line written by the holder (retried briefly: it writes after locking)."""
    for _ in range(20):
        try:
            text = path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            text = ""
        first, _, rest = text.partition("\n")
        if first.strip().isdigit():
            return int(first.strip()), rest.strip()
        time.sleep(0.01)
    return holder_from_proc_locks(path), ""


def holder_from_proc_locks(path: Path) -> int | None:
    """PID holding a flock on ``path`` according to /proc/locks (Linux), if visible."""
    try:
        st = path.stat()
        lines = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return None
    want = (os.major(st.st_dev), os.minor(st.st_dev), st.st_ino)
    for line in lines:
        parts = line.split()
        # "1: FLOCK  ADVISORY  WRITE 1234 00:1a:5678 0 EOF"
        if len(parts) < 6 or parts[1] != "FLOCK":
            continue
        try:
            pid = int(parts[4])
            major_s, minor_s, ino_s = parts[5].split(":")
            key = (int(major_s, 16), int(minor_s, 16), int(ino_s))
        except ValueError:
            continue
        if key == want:
            return pid
    return None


class FileLock:
    """An exclusive flock on a lock file that records the holder's PID (non-blocking
    unless ``blocking``: then it waits for the holder)."""

    def __init__(self, path: Path, what: str, *, blocking: bool = False) -> None:
        self.path = Path(path)
        self.what = what
        self.blocking = blocking
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> None:
        if self._fd is not None:
            return
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise LockError(f"cannot open lock file {self.path} for {self.what}: {exc}") from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX if self.blocking else fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            pid, cmd = read_holder(self.path)
            raise LockHeldError(self.what, self.path, pid, cmd) from None
        except OSError as exc:
            os.close(fd)
            raise LockError(f"cannot lock {self.path} for {self.what}: {exc}") from exc
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n{' '.join(sys.argv)}\n".encode(), 0)
        self._fd = fd

    def release(self) -> None:
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
        os.close(fd)  # closing drops the flock

    def __enter__(self) -> Self:
        self.acquire()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.release()
