"""The motor bus interface used by the rig control layer.

The real implementation drives dynamixel-sdk over a serial port; in simulation the
very same implementation talks to the Protocol 2.0 emulator on a pseudo-terminal.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import TracebackType
from typing import Protocol


@dataclass(frozen=True)
class MoveResult:
    """Outcome of one move of both axes."""

    goal_yaw_ticks: int
    goal_pitch_ticks: int
    yaw_ticks: int  # read back after the move
    pitch_ticks: int
    duration_s: float
    reached_tolerance: bool


class MotorBus(Protocol):
    """Two-axis (yaw, pitch) manipulator."""

    def connect(self) -> None: ...
    def apply_settings(self) -> None: ...
    def move(self, yaw_ticks: int, pitch_ticks: int) -> MoveResult: ...
    def read_positions(self) -> tuple[int, int]:
        """Present (yaw, pitch) in ticks."""
        ...
    def park(self) -> None: ...
    def torque_off(self) -> None: ...
    def close(self) -> None:
        """Park, torque off, close the port (idempotent)."""
        ...
    def __enter__(self) -> MotorBus: ...
    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...
