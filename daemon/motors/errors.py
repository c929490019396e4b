"""Typed motor errors, all under :class:`daemon.errors.MotorError`."""

from __future__ import annotations

from daemon.errors import MotorError
from daemon.motors.base import MoveResult
from daemon.motors.hardware_status import HardwareFault, decode_hardware_status, describe_faults


class MotorCommError(MotorError):
    """No valid reply (timeout, corrupt packet) after the retry budget, or the port failed."""


class SerialPortNotFoundError(MotorCommError):
    """The configured serial port does not exist (a configuration or wiring problem:
    retrying will not help)."""

    def __init__(self, message: str, *, port: str) -> None:
        super().__init__(message)
        self.port = port


class MotorNotFoundError(MotorCommError):
    """A configured motor ID does not answer a ping."""

    def __init__(self, message: str, *, motor_id: int, port: str) -> None:
        super().__init__(message)
        self.motor_id = motor_id
        self.port = port


class WrongModelError(MotorError):
    """A motor answered with an unexpected model number."""

    def __init__(self, message: str, *, motor_id: int, expected: int, found: int) -> None:
        super().__init__(message)
        self.motor_id = motor_id
        self.expected_model_number = expected
        self.found_model_number = found


class MotorCommandError(MotorError):
    """The motor refused an instruction (status error: access, data range, data limit, ...)."""

    def __init__(self, message: str, *, motor_id: int, error_code: int) -> None:
        super().__init__(message)
        self.motor_id = motor_id
        self.error_code = error_code


class MotorHardwareError(MotorError):
    """A motor reported a hardware error (alert bit); ``faults`` decodes item 70."""

    def __init__(
        self,
        message: str,
        *,
        motor_id: int,
        role: str,
        status: int,
        faults: tuple[HardwareFault, ...],
        faulted: dict[int, int] | None = None,
    ) -> None:
        super().__init__(message)
        self.motor_id = motor_id
        self.role = role
        self.status = status
        self.faults = faults
        #: Hardware Error Status of every faulted motor on the bus (ID -> status byte).
        self.faulted: dict[int, int] = dict(faulted) if faulted else {motor_id: status}

    @classmethod
    def from_status(
        cls,
        motor_id: int,
        role: str,
        status: int,
        context: str = "",
        faulted: dict[int, int] | None = None,
    ) -> MotorHardwareError:
        faults = decode_hardware_status(status)
        suffix = f" {context}" if context else ""
        return cls(
            f"{role} motor (ID {motor_id}) hardware error 0x{status:02x}: "
            f"{describe_faults(faults)}{suffix}",
            motor_id=motor_id,
            role=role,
            status=status,
            faults=faults,
            faulted=faulted,
        )


class SettingsMismatchError(MotorError):
    """Settings read back after writing differ from the configuration."""


class GoalOutOfLimitsError(MotorError):
    """A goal lies outside the configured position limits (nothing was sent)."""

    def __init__(self, axis: str, value: int, low: int, high: int) -> None:
        super().__init__(
            f"{axis} goal {value} ticks is outside the configured limits {low}..{high}"
        )
        self.axis = axis
        self.value = value
        self.low = low
        self.high = high


class MoveTimeoutError(MotorError):
    """The axes did not settle within tolerance before the move timeout."""

    def __init__(self, message: str, result: MoveResult) -> None:
        super().__init__(message)
        self.result = result


class MoveAbortedError(MotorError):
    """A move was interrupted by :meth:`DynamixelBus.abort` (e.g. from a SIGTERM handler)."""


class BusClosedError(MotorError):
    """The bus is not connected (connect() not called, or already closed)."""
