"""Stop requests: the signal handlers and the flags the loop polls.

Stopping
    :class:`StopRequest` is set by the signal handlers (:func:`install_signal_handlers`).
    The first SIGTERM/SIGINT lets the view in flight finish and be written, then the
    segment is closed, the rig parked and torqued off (state STOPPED, exit 0). A second
    signal aborts the move in flight through the driver (``abort()``: no exception is
    thrown into the serial I/O); that view is not recorded, the segment is closed and the
    rig torqued off without parking (exit 130). A third raises :class:`AbortNow` into
    whatever runs, except while a capture is being written or the files are being closed,
    so the files always stay readable.
"""

from __future__ import annotations

import contextlib
import logging
import signal
from collections.abc import Callable, Iterator
from types import FrameType

log = logging.getLogger("daemon.session")  # one logger for the session modules


class AbortNow(BaseException):
    """Raised by the signal handler on a second stop signal: abandon the view in flight."""



class StopRequest:
    """Stop/abort flags set by signal handlers and polled by the loop.

    1st signal: :meth:`request_stop` (finish the view in flight). 2nd: :meth:`request_abort`
    (run the abort hooks, e.g. :meth:`Rig.abort`, which makes the driver abandon the move;
    no exception is raised into the interrupted code). 3rd: :meth:`request_hard_abort`
    raises :class:`AbortNow` at once, unless a capture is being written or the daemon is
    already closing its files.
    """

    def __init__(self) -> None:
        self.stop_requested = False
        self.abort_requested = False
        self.reason = ""
        self.signals = 0
        self._critical = 0
        self._shutting_down = False
        self._abort_hooks: list[Callable[[], None]] = []

    def on_abort(self, hook: Callable[[], None]) -> None:
        self._abort_hooks.append(hook)

    @property
    def in_critical_section(self) -> bool:
        return self._critical > 0

    def request_stop(self, reason: str) -> None:
        """Finish the view in flight, then stop."""
        if not self.stop_requested:
            self.stop_requested = True
            self.reason = reason
            log.warning("event=stop_requested reason=%r (finishing the capture in flight; "
                        "send again to abort)", reason)

    def request_abort(self, reason: str) -> None:
        """Abandon the view in flight (the move is aborted by the driver), don't park."""
        self.stop_requested = True
        if not self.abort_requested:
            self.abort_requested = True
            self.reason = reason
            log.warning("event=abort_requested reason=%r", reason)
            for hook in self._abort_hooks:
                hook()

    def request_hard_abort(self, reason: str) -> None:
        """Raise AbortNow into whatever runs (unless writing or closing files)."""
        self.request_abort(reason)
        self.reason = reason
        if not self.in_critical_section and not self._shutting_down:
            raise AbortNow(reason)

    def handle_signal(self, name: str) -> None:
        self.signals += 1
        if self.signals == 1:
            self.request_stop(name)
        elif self.signals == 2:
            self.request_abort(f"second {name}")
        else:
            self.request_hard_abort(f"repeated {name}")

    def shutting_down(self) -> None:
        """From now on (closing files, parking) signals no longer interrupt anything."""
        self._shutting_down = True

    @contextlib.contextmanager
    def critical(self) -> Iterator[None]:
        """A section an abort must not interrupt (writing a capture)."""
        self._critical += 1
        try:
            yield
        finally:
            self._critical -= 1


def install_signal_handlers(stop: StopRequest) -> Callable[[], None]:
    """SIGTERM/SIGINT -> ``stop.handle_signal``. Returns a function restoring the previous
    handlers."""

    def handler(signum: int, frame: FrameType | None) -> None:
        stop.handle_signal(signal.Signals(signum).name)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}

    def restore() -> None:
        for s, h in previous.items():
            signal.signal(s, h)

    return restore
