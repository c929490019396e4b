"""One daemon per rig and per session: advisory ``flock`` locks that name their holder.

Each lock is a small file holding the holder's PID and command line, locked with
``flock(LOCK_EX | LOCK_NB)`` (:mod:`recordings.locking`, the project's one lock helper,
whose errors this module turns into the daemon's). The kernel drops the lock when the
holder dies (even by SIGKILL), so there are no stale locks to clean up. A serial device
can additionally be flocked itself (the same advisory lock pyserial's ``exclusive=True``
takes), so two daemons configured with different lock directories still cannot share a
port.

A second instance gets :class:`LockHeldError` whose message names the holder's PID.
"""

from __future__ import annotations

import fcntl
import os
import re
from collections.abc import Iterable
from pathlib import Path
from types import TracebackType

from daemon.errors import DaemonError
from recordings import locking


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


class FileLock(locking.FileLock):
    """:class:`recordings.locking.FileLock` (an exclusive, non-blocking flock on a lock
    file that records the holder's PID) raising the daemon's errors."""

    def acquire(self) -> None:
        try:
            super().acquire()
        except locking.LockHeldError as exc:
            raise LockHeldError(exc.what, exc.path, exc.holder_pid, exc.holder_cmd) from None
        except locking.LockError as exc:
            raise LockError(str(exc)) from exc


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
            pid = locking.holder_from_proc_locks(Path(self.device))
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


def rig_lock(lock_dir: Path, port: str) -> LockSet:
    """Lock of one rig: a lock file named after the port, plus a flock on the device."""
    file_lock = FileLock(Path(lock_dir) / port_lock_name(port), f"rig on serial port {port}")
    return LockSet([file_lock, DeviceLock(port)])
