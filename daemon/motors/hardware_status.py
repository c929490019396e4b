"""Hardware Error Status (X-series item 70, 1 byte) and the status packet's error byte.

The whole byte is decoded: bit 5 (overload) included (the original release masked the
register with 0xF and so never saw an overload).
"""

from __future__ import annotations

import enum

#: Error byte of a Protocol 2.0 status packet: bit 7 = hardware error alert.
ALERT_BIT = 0x80
ERROR_CODE_MASK = 0x7F


class HardwareFault(enum.IntFlag):
    """Bits of Hardware Error Status (also the bits of the Shutdown item)."""

    INPUT_VOLTAGE = 1 << 0
    OVERHEATING = 1 << 2
    MOTOR_ENCODER = 1 << 3
    ELECTRICAL_SHOCK = 1 << 4
    OVERLOAD = 1 << 5


_FAULT_TEXT = {
    HardwareFault.INPUT_VOLTAGE: "input voltage error (outside Min/Max Voltage Limit)",
    HardwareFault.OVERHEATING: "overheating (Present Temperature above Temperature Limit)",
    HardwareFault.MOTOR_ENCODER: "motor encoder error",
    HardwareFault.ELECTRICAL_SHOCK: "electrical shock error (or insufficient power)",
    HardwareFault.OVERLOAD: "overload (persistent load above the maximum output)",
}


def decode_hardware_status(value: int) -> tuple[HardwareFault, ...]:
    """Named faults set in a Hardware Error Status byte (unknown bits are ignored)."""
    return tuple(f for f in HardwareFault if value & f)


def describe_faults(faults: tuple[HardwareFault, ...]) -> str:
    """"overload, overheating" style text for log lines and error messages."""
    if not faults:
        return "no fault bits set"
    return "; ".join(_FAULT_TEXT[f] for f in faults)


class StatusError(enum.IntEnum):
    """Error numbers (bits 0-6 of the error byte) of Protocol 2.0 status packets."""

    NONE = 0
    RESULT_FAIL = 1
    INSTRUCTION = 2
    CRC = 3
    DATA_RANGE = 4
    DATA_LENGTH = 5
    DATA_LIMIT = 6
    ACCESS = 7

    @classmethod
    def of(cls, error_byte: int) -> StatusError | int:
        code = error_byte & ERROR_CODE_MASK
        try:
            return cls(code)
        except ValueError:
            return code
