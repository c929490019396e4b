"""Find the motors on a bus: a broadcast PING at each baud rate (``nbv-capture scan``)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import serial
from dynamixel_sdk import COMM_RX_TIMEOUT, COMM_SUCCESS

from daemon.motors.control_table import table_for_model_number
from daemon.motors.errors import MotorCommError
from daemon.motors.packet import StuffingPacketHandler
from daemon.motors.port import WaitingPortHandler

#: X-series baud rates that dynamixel-sdk's PortHandler can set (not 4.5 Mbps), the
#: factory default first.
SCAN_BAUD_RATES = (57600, 1_000_000, 115200, 2_000_000, 3_000_000, 4_000_000, 9600)


@dataclass(frozen=True)
class FoundMotor:
    baud_rate: int
    motor_id: int
    model_number: int
    model: str | None  # None: no shipped control table for this model number
    firmware_version: int


def scan_bus(
    port_name: str,
    baud_rates: Sequence[int] = SCAN_BAUD_RATES,
    *,
    latency_timer_ms: float = 16.0,
    on_baud_rate: Callable[[int], None] | None = None,
) -> list[FoundMotor]:
    """Every motor that answers a broadcast PING, at each of ``baud_rates``.

    A broadcast PING waits for all 253 possible IDs: about 1.4 s at 57600 baud and 4.5 s
    at 9600 baud.
    """
    port = WaitingPortHandler(port_name, latency_timer_ms=latency_timer_ms)
    ph = StuffingPacketHandler()
    found: list[FoundMotor] = []
    try:
        for baud in baud_rates:
            if on_baud_rate is not None:
                on_baud_rate(baud)
            if not port.setBaudRate(baud):
                raise MotorCommError(f"{port_name}: dynamixel-sdk cannot set {baud} baud")
            replies, comm = ph.broadcastPing(port)
            if comm not in (COMM_SUCCESS, COMM_RX_TIMEOUT) and not replies:
                continue  # garbage at this rate (motors at another one)
            for motor_id, (model_number, firmware) in sorted(replies.items()):
                table = table_for_model_number(int(model_number))
                found.append(FoundMotor(baud, int(motor_id), int(model_number),
                                        table.model if table else None, int(firmware)))  # fmt: skip
    except (serial.SerialException, OSError) as exc:
        raise MotorCommError(f"cannot scan serial port {port_name}: {exc}") from None
    finally:
        if port.is_open:
            port.closePort()
    return found
