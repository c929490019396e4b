"""Register access over dynamixel-sdk with a bounded retry budget and typed errors.

Every SDK call returns (value, comm_result, error) and never retries. Here a failed
transaction (timeout, corrupt reply, a CRC error reported by the motor) is retried up to
``retries`` times, then raises :class:`MotorCommError`. A status error (access, data range,
...) is not retried: it raises :class:`MotorCommandError`. The hardware-alert bit (bit 7 of
the error byte) is not an error of the transaction: the motor ID is recorded in
:attr:`BusIO.alerts` for the caller to act on (read Hardware Error Status, reboot).

SDK faults worked around here and in :mod:`daemon.motors.port` / :mod:`daemon.motors.packet`:
the SDK's ``readRx`` takes any status packet of the right ID (a late reply to an earlier
read passes as data: :meth:`BusIO._rx_status` checks its length), its receive loop spins a
core (:class:`~daemon.motors.port.WaitingPortHandler` waits in ``select``), and its byte
stuffing is wrong in both directions
(:class:`~daemon.motors.packet.StuffingPacketHandler`). Group reads use the plain SYNC
READ with one status packet per motor, never the SDK's fast sync/bulk reads.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TypeVar

import serial
from dynamixel_sdk import (
    COMM_PORT_BUSY,
    COMM_RX_CORRUPT,
    COMM_SUCCESS,
    GroupSyncRead,
    GroupSyncWrite,
)

from daemon.motors.control_table import Item
from daemon.motors.errors import MotorCommandError, MotorCommError
from daemon.motors.hardware_status import ALERT_BIT, ERROR_CODE_MASK, StatusError
from daemon.motors.packet import StuffingPacketHandler
from daemon.motors.port import WaitingPortHandler

log = logging.getLogger(__name__)

try:
    import termios

    _PORT_ERRORS: tuple[type[BaseException], ...] = (
        OSError, serial.SerialException, termios.error,
    )  # fmt: skip
except ImportError:  # pragma: no cover - not POSIX
    _PORT_ERRORS = (OSError, serial.SerialException)

T = TypeVar("T")


@dataclass
class IOCounters:
    """Transactions done, retries spent and transactions given up since the port opened."""

    transactions: int = 0
    retries: int = 0
    failures: int = 0


class BusIO:
    """One serial bus: reads, writes, sync reads/writes, ping, reboot with retries."""

    def __init__(
        self,
        port: WaitingPortHandler,
        *,
        retries: int,
        backoff_s: float,
        describe: Callable[[int], str] = lambda i: f"motor ID {i}",
    ) -> None:
        self.port = port
        self.ph = StuffingPacketHandler()  # the SDK's handler with correct byte stuffing
        self.retries = retries
        self.backoff_s = backoff_s
        self.describe = describe
        self.alerts: set[int] = set()
        self.counters = IOCounters()
        self._sync_reads: dict[tuple[int, int, tuple[int, ...]], GroupSyncRead] = {}

    # ---- retry machinery -------------------------------------------------------------
    def _attempts(
        self,
        what: str,
        motor_id: int,
        call: Callable[[], tuple[T, int, int]],
        who: str | None = None,
    ) -> T:
        who = who or self.describe(motor_id)
        attempts = 1 + self.retries
        last = ""
        for attempt in range(attempts):
            self.counters.transactions += 1
            try:
                value, comm, error = call()
            except _PORT_ERRORS as exc:
                self.port.release()
                self.counters.failures += 1
                raise MotorCommError(
                    f"{who} on {self.port.port_name}: {what} failed: the serial port failed "
                    f"({type(exc).__name__}: {exc})"
                ) from exc
            if comm == COMM_SUCCESS:
                if error & ALERT_BIT:
                    self.alerts.add(motor_id)
                code = error & ERROR_CODE_MASK
                if code == 0:
                    return value
                if code != StatusError.CRC:
                    raise MotorCommandError(
                        f"{who} on {self.port.port_name} refused {what}: "
                        f"{_status_text(code)}",
                        motor_id=motor_id,
                        error_code=code,
                    )
                last = "the motor reported a CRC error in the instruction"
            else:
                last = str(self.ph.getTxRxResult(comm)) or f"comm result {comm}"
                if comm == COMM_PORT_BUSY:
                    self.port.release()
            if attempt + 1 < attempts:
                self.counters.retries += 1
                log.warning(
                    "%s: %s failed (%s); retry %d/%d",
                    who, what, last, attempt + 1, self.retries,
                )  # fmt: skip
                if self.backoff_s > 0:
                    time.sleep(self.backoff_s)
                self.port.clearPort()
        self.counters.failures += 1
        raise MotorCommError(
            f"{who} on {self.port.port_name}: {what} failed after "
            f"{attempts} attempt(s): {last}"
        )

    # ---- single-motor instructions ---------------------------------------------------
    def ping(self, motor_id: int, *, retries: int | None = None) -> int:
        """Model number of ``motor_id`` (MotorCommError when it does not answer)."""

        def call() -> tuple[int, int, int]:
            model, comm, error = self.ph.ping(self.port, motor_id)
            return int(model), int(comm), int(error)

        if retries is None:
            return self._attempts("PING", motor_id, call)
        saved = self.retries
        self.retries = retries
        try:
            return self._attempts("PING", motor_id, call)
        finally:
            self.retries = saved

    def _rx_status(self, motor_id: int, n_params: int) -> tuple[bytes, int, int]:
        """Receive ``motor_id``'s status packet with the SDK's rxPacket and check its length.

        The SDK's readRx slices the requested length out of whatever packet arrives, so a
        late reply to an earlier, longer read would pass as data; here a status packet
        whose parameter count is not ``n_params`` counts as corrupt (and is retried).
        """
        while True:
            rx, comm = self.ph.rxPacket(self.port, False)
            if comm != COMM_SUCCESS:
                return b"", int(comm), 0
            if rx[4] == motor_id:
                break
        error = int(rx[8])
        if error & ERROR_CODE_MASK:
            return b"", COMM_SUCCESS, error
        if (rx[5] | rx[6] << 8) != n_params + 4:  # instruction, error and CRC
            return b"", COMM_RX_CORRUPT, 0
        return bytes(rx[9 : 9 + n_params]), COMM_SUCCESS, error

    def read_block(self, motor_id: int, address: int, length: int) -> bytes:
        """``length`` bytes of the control table from ``address``."""

        def call() -> tuple[bytes, int, int]:
            comm = self.ph.readTx(self.port, motor_id, address, length)
            if comm != COMM_SUCCESS:
                return b"", int(comm), 0
            return self._rx_status(motor_id, length)

        return self._attempts(f"READ {length} byte(s) at {address}", motor_id, call)

    def read(self, motor_id: int, item: Item) -> int:
        return item.decode(self.read_block(motor_id, item.address, item.size))

    def write(self, motor_id: int, item: Item, value: int) -> None:
        data = list(item.encode(value))

        def call() -> tuple[None, int, int]:
            comm, error = self.ph.writeTxRx(self.port, motor_id, item.address, item.size, data)
            return None, int(comm), int(error)

        self._attempts(f"WRITE {item.name} = {value}", motor_id, call)

    def reboot(self, motor_id: int) -> bool:
        """Send REBOOT once (a booting motor cannot answer a repeat); True if it confirmed.

        The caller checks the outcome by pinging and reading the motor afterwards.
        """

        def call() -> tuple[None, int, int]:
            comm, error = self.ph.reboot(self.port, motor_id)
            return None, int(comm), int(error)

        saved = self.retries
        self.retries = 0
        try:
            self._attempts("REBOOT", motor_id, call)
        except MotorCommError as exc:
            log.warning("%s", exc)
            return False
        finally:
            self.retries = saved
        return True

    def clear_multi_turn(self, motor_id: int) -> None:
        """CLEAR (0x10) the multi-turn revolutions of a stopped motor (Present Position back
        within one turn). A moving motor refuses with Result Fail (MotorCommandError)."""

        def call() -> tuple[None, int, int]:
            comm, error = self.ph.clearMultiTurn(self.port, motor_id)
            return None, int(comm), int(error)

        self._attempts("CLEAR multi-turn", motor_id, call)

    # ---- group instructions ----------------------------------------------------------
    def sync_write(self, item: Item, values: Mapping[int, int]) -> None:
        """One SYNC WRITE of ``item`` for every motor in ``values`` (no status packets)."""
        group = GroupSyncWrite(self.port, self.ph, item.address, item.size)
        for motor_id, value in values.items():
            group.addParam(motor_id, list(item.encode(value)))
        first = next(iter(values))

        def call() -> tuple[None, int, int]:
            return None, int(group.txPacket()), 0

        who = " and ".join(self.describe(i) for i in values)
        self._attempts(f"SYNC WRITE {item.name}", first, call, who)

    def sync_read(self, address: int, length: int, motor_ids: Sequence[int]) -> dict[int, bytes]:
        """One SYNC READ of ``length`` bytes at ``address`` from every motor, in order."""
        key = (address, length, tuple(motor_ids))
        group = self._sync_reads.get(key)
        if group is None:
            group = GroupSyncRead(self.port, self.ph, address, length)
            for motor_id in motor_ids:
                group.addParam(motor_id)
            self._sync_reads[key] = group

        def call() -> tuple[dict[int, bytes], int, int]:
            comm = group.txPacket()  # the SDK's SYNC READ; replies read below, with errors
            if comm != COMM_SUCCESS:
                return {}, int(comm), 0
            out: dict[int, bytes] = {}
            for motor_id in motor_ids:
                data, comm, error = self._rx_status(motor_id, length)
                if comm != COMM_SUCCESS:
                    return {}, comm, 0
                if error & ALERT_BIT:
                    self.alerts.add(motor_id)
                code = error & ERROR_CODE_MASK
                if code == StatusError.CRC:
                    return {}, COMM_SUCCESS, code  # retried by _attempts
                if code:
                    raise MotorCommandError(
                        f"{self.describe(motor_id)} on {self.port.port_name} refused SYNC "
                        f"READ at {address}: {_status_text(code)}",
                        motor_id=motor_id,
                        error_code=code,
                    )
                out[motor_id] = data
            return out, COMM_SUCCESS, 0

        who = " and ".join(self.describe(i) for i in motor_ids)
        return self._attempts(f"SYNC READ {length} byte(s) at {address}", motor_ids[0], call, who)


def _status_text(code: int) -> str:
    status = StatusError.of(code)
    names = {
        StatusError.RESULT_FAIL: "result fail (could not process the instruction)",
        StatusError.INSTRUCTION: "instruction error",
        StatusError.CRC: "CRC error",
        StatusError.DATA_RANGE: "data range error (value outside the item's range)",
        StatusError.DATA_LENGTH: "data length error",
        StatusError.DATA_LIMIT: "data limit error (value outside a limit item)",
        StatusError.ACCESS: "access error (read-only/undefined address, or EEPROM with torque on)",
    }
    if isinstance(status, StatusError) and status in names:
        return f"{names[status]} [0x{code:02x}]"
    return f"status error 0x{code:02x}"
