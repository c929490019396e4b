"""Fault injection for the emulated motors, scriptable from tests.

Communication faults act on the motor's next ``count`` status packets. Hardware faults and
stalls act on its next ``count`` moves (a Goal Position write with torque on): a hardware
fault trips ``fraction`` of the way through the move (or at once with ``immediate``),
latches the Hardware Error Status bit, sets the alert bit of every status packet and, when
the bit is in the Shutdown item, switches torque off until a REBOOT (``persistent``: it
trips again right after every REBOOT, like a broken encoder); a stall stops the motor
``fraction`` of the way to its goal while the profile runs on.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, replace

from daemon.motors.hardware_status import HardwareFault


class Fault(enum.Enum):
    NO_REPLY = "no_reply"  # the status packet is not sent
    CORRUPT_CRC = "corrupt_crc"  # the status packet's CRC is wrong
    DROP_BYTES = "drop_bytes"  # ``drop_bytes`` bytes go missing from the status packet
    DELAY_REPLY = "delay_reply"  # the status packet leaves ``delay_s`` late
    OVERLOAD = "overload"
    OVERHEATING = "overheating"
    ELECTRICAL_SHOCK = "electrical_shock"
    INPUT_VOLTAGE = "input_voltage"
    MOTOR_ENCODER = "motor_encoder"
    STALL = "stall"  # the goal is never reached

    @property
    def is_comm(self) -> bool:
        return self in _COMM

    @property
    def hardware_bit(self) -> HardwareFault | None:
        return _HARDWARE.get(self)


_COMM = {Fault.NO_REPLY, Fault.CORRUPT_CRC, Fault.DROP_BYTES, Fault.DELAY_REPLY}
_HARDWARE = {
    Fault.OVERLOAD: HardwareFault.OVERLOAD,
    Fault.OVERHEATING: HardwareFault.OVERHEATING,
    Fault.ELECTRICAL_SHOCK: HardwareFault.ELECTRICAL_SHOCK,
    Fault.INPUT_VOLTAGE: HardwareFault.INPUT_VOLTAGE,
    Fault.MOTOR_ENCODER: HardwareFault.MOTOR_ENCODER,
}


@dataclass(frozen=True)
class FaultSpec:
    """One injected fault. ``count``: status packets (comm faults) or moves affected."""

    fault: Fault
    count: int = 1
    delay_s: float = 0.2
    drop_bytes: int = 3
    fraction: float = 0.5
    immediate: bool = False
    persistent: bool = False

    def __post_init__(self) -> None:
        if self.count < 1:
            raise ValueError(f"count must be >= 1, got {self.count}")
        if not 0.0 <= self.fraction <= 1.0:
            raise ValueError(f"fraction must be in 0..1, got {self.fraction}")
        if self.delay_s < 0 or self.drop_bytes < 1:
            raise ValueError("delay_s must be >= 0 and drop_bytes >= 1")
        if self.persistent and not (self.immediate and self.fault.hardware_bit is not None):
            raise ValueError("persistent applies to immediate hardware faults only")


class FaultBook:
    """Pending faults of one motor, consumed in the order they were injected."""

    def __init__(self) -> None:
        self._pending: list[FaultSpec] = []
        self.applied: dict[Fault, int] = {}

    def add(self, spec: FaultSpec) -> None:
        self._pending.append(spec)

    def clear(self) -> None:
        self._pending.clear()

    def pending(self) -> list[FaultSpec]:
        return list(self._pending)

    def _take(self, want_comm: bool) -> FaultSpec | None:
        for i, spec in enumerate(self._pending):
            if spec.fault.is_comm == want_comm and not spec.immediate:
                if spec.count > 1:
                    self._pending[i] = replace(spec, count=spec.count - 1)
                else:
                    del self._pending[i]
                self.applied[spec.fault] = self.applied.get(spec.fault, 0) + 1
                return spec
        return None

    def take_reply_fault(self) -> FaultSpec | None:
        """The fault for the next status packet (None: send it intact)."""
        return self._take(want_comm=True)

    def take_move_fault(self) -> FaultSpec | None:
        """The hardware fault or stall for the move that starts now (None: a clean move)."""
        return self._take(want_comm=False)

    def take_immediate(self) -> list[FaultSpec]:
        """Hardware faults injected with ``immediate=True`` (removed from the book)."""
        now = [s for s in self._pending if s.immediate]
        self._pending = [s for s in self._pending if not s.immediate]
        for s in now:
            self.applied[s.fault] = self.applied.get(s.fault, 0) + 1
        return now
