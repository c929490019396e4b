"""One daemon per rig and per session: advisory ``flock`` locks that name their holder.

Each lock is a small file holding the holder's PID and command line, locked with
``flock(LOCK_EX | LOCK_NB)``. The kernel drops the lock when the holder dies (even by
SIGKILL), so there are no stale locks to clean up. A serial device can additionally be
flocked itself (the same advisory lock pyserial's ``exclusive=True`` takes), so two
daemons configured with different lock directories still cannot share a port.

A second instance gets :class:`LockHeldError` whose message names the holder's PID.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from types import TracebackType

from daemon.errors import DaemonError


class LockHeldError(DaemonError):
    """Another process holds the lock."""

    def __init__(self, what: str, path: Path, holder_pid: int | None, holder_cmd: str) -> None:
        self.what = what
        self.path = path
        self.holder_pid = holder_pid
        self.holder_cmd = holder_cmd
        who = f"PID {holder_pid}" if holder_pid is not None else "another process (PID unknown)"
        cmd = f" ({holder_cmd})" if holder_cmd else ""
        super().__init__(f"{what} is already in use by {who}{cmd}; lock file {path}. "
                         f"Stop that process first (e.g. `kill {holder_pid or '<pid>'}` "
                         f"or `systemctl stop nbv-capture@<object>`).")


class LockError(DaemonError):
    """The lock file could not be created or opened (permissions, missing directory)."""


def port_lock_name(port: str) -> str:
    """File name of the lock for a serial port: ``rig-ttyUSB0.lock``."""
    return "rig-" + re.sub(r"[^A-Za-z0-9._-]+", "_", port.strip("/")) + ".lock"


def _read_holder(path: Path) -> tuple[int | None, str]:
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
    return _holder_from_proc_locks(path), ""


def _holder_from_proc_locks(path: Path) -> int | None:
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
    """An exclusive, non-blocking flock on a lock file that records the holder's PID."""

    def __init__(self, path: Path, what: str) -> None:
        self.path = Path(path)
        self.what = what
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
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            pid, cmd = _read_holder(self.path)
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

    def __enter__(self) -> FileLock:
        self.acquire()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.release()


class DeviceLock:
    """An exclusive flock on a serial device node itself (no-op if the node is absent)."""

    def __init__(self, device: str) -> None:
        self.device = device
        self._fd: int | None = None

    def acquire(self) -> None:
        if self._fd is not None or not Path(self.device).exists():
            return
        try:
            fd = os.open(self.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK | os.O_CLOEXEC)
        except OSError as exc:
            raise LockError(f"cannot open serial port {self.device} to lock it: {exc}") from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            pid = _holder_from_proc_locks(Path(self.device))
            raise LockHeldError(f"serial port {self.device}", Path(self.device), pid, "") from None
        except OSError as exc:
            os.close(fd)
            raise LockError(f"cannot lock serial port {self.device}: {exc}") from exc
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.close(fd)


class LockSet:
    """Acquire several locks in order (all or none); release in reverse order."""

    def __init__(self, locks: Iterable[FileLock | DeviceLock]) -> None:
        self.locks = list(locks)
        self._taken: list[FileLock | DeviceLock] = []

    def acquire(self) -> None:
        try:
            for lock in self.locks:
                lock.acquire()
                self._taken.append(lock)
        except BaseException:
            self.release()
            raise

    def release(self) -> None:
        while self._taken:
            self._taken.pop().release()

    def __enter__(self) -> LockSet:
        self.acquire()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.release()


def session_lock(lock_dir: Path, object_name: str, session_id: str) -> FileLock:
    """Lock of one capture session (one writer per session directory)."""
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", f"session-{object_name}-{session_id}") + ".lock"
    return FileLock(Path(lock_dir) / name, f"capture session {object_name}/{session_id}")


def rig_lock(lock_dir: Path, port: str) -> LockSet:
    """Lock of one rig: a lock file named after the port, plus a flock on the device."""
    file_lock = FileLock(Path(lock_dir) / port_lock_name(port), f"rig on serial port {port}")
    return LockSet([file_lock, DeviceLock(port)])
