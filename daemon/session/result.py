"""The outcome of a session run: its state, counts, timing and exit code."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from daemon.status import DaemonState

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_ABORTED = 130


@dataclass
class LoopTiming:
    """Where this run's wall time per pose went (seconds, summed)."""

    n: int = 0
    total_s: float = 0.0
    move_s: float = 0.0
    settle_s: float = 0.0
    grab_s: float = 0.0
    write_s: float = 0.0  # in the writer thread when writes are pipelined
    samples: deque[float] = field(default_factory=lambda: deque(maxlen=10_000))
    """Per-pose overhead (loop time not moving, settling or grabbing), last 10,000."""

    @property
    def overhead_s(self) -> float:
        """Time not spent moving, settling or grabbing/rendering."""
        return self.total_s - self.move_s - self.settle_s - self.grab_s

    def per_pose(self, seconds: float) -> float:
        return seconds / self.n if self.n else 0.0


@dataclass(frozen=True)
class SessionResult:
    state: DaemonState
    session_dir: Path
    planned: int
    completed: int
    ok: int
    failed: int
    written: int  # captures written by this run
    reason: str
    timing: LoopTiming
    aborted: bool = False  # a second signal cut the run short (files are still readable)

    @property
    def exit_code(self) -> int:
        if self.aborted:
            return EXIT_ABORTED
        if self.state in (DaemonState.DONE, DaemonState.STOPPED):
            return EXIT_OK
        if self.state is DaemonState.FAILED:
            return EXIT_FAILED
        return EXIT_ABORTED
