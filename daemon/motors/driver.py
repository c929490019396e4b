"""The rig's two-axis Dynamixel bus over dynamixel-sdk: :class:`DynamixelBus`.

Lifecycle: ``connect()`` (open port, set baud rate, ping and check every motor's model),
``apply_settings()`` (EEPROM items with torque off, RAM items, read back and compare,
torque on), ``move()`` / ``read_positions()`` / ``park()``, ``close()`` (park, torque off,
close the port; idempotent, also used by the context manager on errors).

Signals: the daemon owns signal handling. From a SIGTERM handler call :meth:`abort` (it
only sets a flag: a running move stops with :class:`MoveAbortedError` within one poll
interval); then call :meth:`close` from the main flow, which clears the flag, parks and
switches torque off.
"""

from __future__ import annotations

import errno
import logging
import numbers
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from types import TracebackType

import serial

from daemon.errors import ConfigError
from daemon.motors.base import MoveResult
from daemon.motors.bus_io import BusIO, IOCounters
from daemon.motors.config import MotorConfig, MotorRigConfig
from daemon.motors.control_table import Area, Item, table_for_model_number
from daemon.motors.errors import (
    BusClosedError,
    GoalOutOfLimitsError,
    MotorCommError,
    MotorError,
    MotorHardwareError,
    MotorNotFoundError,
    MoveAbortedError,
    MoveTimeoutError,
    SerialPortNotFoundError,
    SettingsMismatchError,
    WrongModelError,
)
from daemon.motors.hardware_status import decode_hardware_status, describe_faults
from daemon.motors.port import WaitingPortHandler

log = logging.getLogger(__name__)

#: Items read by every poll of a move, as one contiguous SYNC READ block.
POLL_FIRST_ITEM = "Goal Position"
POLL_LAST_ITEM = "Present Position"


@dataclass(frozen=True)
class SettingReading:
    """A configured value next to the value read from the motor."""

    motor_id: int
    role: str
    item: str
    area: str  # "eeprom" / "ram"
    configured: int
    actual: int

    @property
    def matches(self) -> bool:
        return self.configured == self.actual


@dataclass(frozen=True)
class SettingDiff:
    """A setting whose motor value differs from the configuration."""

    motor_id: int
    role: str
    item: str
    configured: int
    actual: int

    def __str__(self) -> str:
        return (
            f"{self.role} (ID {self.motor_id}) {self.item}: configured {self.configured}, "
            f"motor has {self.actual}"
        )


@dataclass(frozen=True)
class AxisState:
    """One motor as seen by one poll."""

    goal_ticks: int
    present_ticks: int
    moving: bool
    moving_status: int


class DynamixelBus:
    """Two Dynamixel X-series motors (yaw, pitch) on one Protocol 2.0 bus.

    Implements :class:`daemon.motors.base.MotorBus`. ``port`` overrides the config's serial
    port (e.g. the emulator's pseudo-terminal).
    """

    def __init__(self, config: MotorRigConfig, *, port: str | None = None) -> None:
        self.config = config
        self.port_name = port or config.port
        self._check_layout()
        self._lock = threading.RLock()
        self._port: WaitingPortHandler | None = None
        self._io: BusIO | None = None
        self._torque_on: dict[int, bool] = {}
        self._abort_requested = False
        self.firmware_versions: dict[int, int] = {}
        yaw = config.yaw.table
        self._goal_item = yaw.item("Goal Position")
        self._present_item = yaw.item("Present Position")
        self._moving_item = yaw.item("Moving")
        self._moving_status_item = yaw.item("Moving Status")
        self._torque_item = yaw.item("Torque Enable")
        self._hw_status_item = yaw.item("Hardware Error Status")
        self._poll_span = yaw.span(POLL_FIRST_ITEM, POLL_LAST_ITEM)

    def _check_layout(self) -> None:
        """Sync reads/writes need the same addresses on both motors."""
        names = ("Goal Position", "Present Position", "Moving", "Moving Status",
                 "Torque Enable", "Hardware Error Status")  # fmt: skip
        yaw, pitch = self.config.yaw.table, self.config.pitch.table
        for name in names:
            a, b = yaw.item(name), pitch.item(name)
            if (a.address, a.size) != (b.address, b.size):
                raise ConfigError(
                    f"{self.config.source}: {yaw.model} and {pitch.model} place {name!r} at "
                    f"different addresses; the driver needs one control-table layout"
                )

    # ---- properties ------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._io is not None

    @property
    def counters(self) -> IOCounters:
        """Transactions/retries/failures since connect (zeros when not connected)."""
        return self._io.counters if self._io is not None else IOCounters()

    def _describe(self, motor_id: int) -> str:
        for m in self.config.motors:
            if m.motor_id == motor_id:
                return m.describe()
        return f"motor ID {motor_id}"

    def _require_io(self) -> BusIO:
        if self._io is None:
            raise BusClosedError(
                f"motor bus on {self.port_name} is not connected (call connect() first)"
            )
        return self._io

    # ---- lifecycle -------------------------------------------------------------------
    def connect(self) -> None:
        """Open the port, set the baud rate, ping every motor and check its model."""
        with self._lock:
            if self._io is not None:
                return
            cfg = self.config
            port = WaitingPortHandler(self.port_name, latency_timer_ms=cfg.latency_timer_ms)
            try:
                ok = port.setBaudRate(cfg.baud_rate)
            except BaseException as exc:
                _discard_port(port)  # the SDK may have opened it before failing
                if getattr(exc, "errno", None) == errno.ENOENT:
                    raise SerialPortNotFoundError(
                        f"serial port {self.port_name} does not exist (is the U2D2 plugged "
                        "in? check the port in the motor config or pass --port)",
                        port=self.port_name,
                    ) from None
                if isinstance(exc, (serial.SerialException, OSError)):
                    raise MotorCommError(
                        f"cannot open serial port {self.port_name}: {exc}"
                    ) from None
                raise
            if not ok:
                _discard_port(port)
                raise MotorCommError(
                    f"{self.port_name}: dynamixel-sdk does not support {cfg.baud_rate} baud"
                )
            io = BusIO(port, retries=cfg.comm_retries, backoff_s=cfg.retry_backoff_s,
                       describe=self._describe)  # fmt: skip
            self._port, self._io = port, io
            try:
                for motor in cfg.motors:
                    self._identify(io, motor)
                    torque = io.read(motor.motor_id, self._torque_item)
                    self._torque_on[motor.motor_id] = bool(torque)
                if io.alerts:
                    self._recover_at_connect(io)
            except BaseException:
                self._close_port()
                raise
            log.info(
                "motor bus on %s at %d baud: %s",
                self.port_name,
                cfg.baud_rate,
                ", ".join(
                    f"{m.describe()} firmware v{self.firmware_versions.get(m.motor_id)}"
                    for m in cfg.motors
                ),
            )

    def _identify(self, io: BusIO, motor: MotorConfig) -> None:
        try:
            model_number = io.ping(motor.motor_id)
        except MotorCommError as exc:
            raise MotorNotFoundError(
                f"{motor.describe()} does not answer on {self.port_name} at "
                f"{self.config.baud_rate} baud ({exc}). Check power and wiring, and that the "
                f"motor has ID {motor.motor_id} and this baud rate "
                f"(`nbv-capture scan --port {self.port_name}` lists the motors on the bus)",
                motor_id=motor.motor_id,
                port=self.port_name,
            ) from None
        if model_number != motor.model_number:
            table = table_for_model_number(model_number)
            found = table.model if table else "an unknown model"
            raise WrongModelError(
                f"motor ID {motor.motor_id} on {self.port_name} is {found} (model number "
                f"{model_number}), but the config expects the {motor.role} motor to be a "
                f"{motor.model} (model number {motor.model_number})",
                motor_id=motor.motor_id,
                expected=motor.model_number,
                found=model_number,
            )
        fw_item = motor.table.item("Firmware Version")
        self.firmware_versions[motor.motor_id] = io.read(motor.motor_id, fw_item)

    def _recover_at_connect(self, io: BusIO) -> None:
        faulted = self._read_alerts(io)
        if not faulted:
            return
        for motor_id, status in faulted.items():
            log.warning(
                "%s reports hardware error 0x%02x at connect (%s); rebooting it",
                self._describe(motor_id), status, describe_faults(decode_hardware_status(status)),
            )  # fmt: skip
        still = self._reboot_and_wait(io, faulted)
        if still:
            motor_id, status = next(iter(still.items()))
            raise self._hardware_error(motor_id, status, still, "that persists after a reboot")

    def close(self, *, park: bool = True) -> None:
        """Park (unless ``park=False``), torque off, close the port. Idempotent; errors while
        parking or switching torque off are logged, the port is always closed."""
        with self._lock:
            if self._io is None:
                return
            self._abort_requested = False
            if self._port is not None:
                self._port.release()
            try:
                if park:
                    try:
                        self.park()
                    except MotorError as exc:
                        log.error("park before torque off failed: %s", exc)
            finally:
                try:
                    self.torque_off()
                except MotorError as exc:
                    log.error("torque off failed: %s", exc)
                finally:
                    self._close_port()

    def _close_port(self) -> None:
        port, self._port, self._io = self._port, None, None
        self._torque_on.clear()
        if port is not None and port.is_open:
            try:
                port.closePort()
            except (OSError, serial.SerialException) as exc:  # pragma: no cover - best effort
                log.warning("closing %s: %s", self.port_name, exc)

    def abort(self) -> None:
        """Make a running move stop with MoveAbortedError (async-signal-safe: sets a flag)."""
        self._abort_requested = True

    def __enter__(self) -> DynamixelBus:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # ---- settings --------------------------------------------------------------------
    def apply_settings(self, *, enable_torque: bool = True) -> None:
        """Write the configured settings (EEPROM items only where they differ, with torque
        off), read everything back and compare, then torque on (``enable_torque``)."""
        with self._lock:
            io = self._require_io()
            for motor in self.config.motors:
                self._apply_motor(io, motor)
            diffs = self.verify_settings()
            if diffs:
                raise SettingsMismatchError(
                    "settings read back differ from the configuration: "
                    + "; ".join(str(d) for d in diffs)
                )
            self._raise_on_alerts(io)
            if enable_torque:
                for motor in self.config.motors:
                    self._set_torque(io, motor.motor_id, on=True)

    def _apply_motor(self, io: BusIO, motor: MotorConfig) -> None:
        """Write ``motor``'s settings: differing EEPROM items (torque off first, since the
        motor refuses EEPROM writes with torque on), then every RAM item. Torque is left
        as it was when no EEPROM item differs (the object does not drop on a reconnect)."""
        eeprom = [s for s in motor.settings if s.area is Area.EEPROM]
        current = self._read_items(io, motor, [s.item for s in eeprom])
        stale = [s for s in eeprom if current[s.item.name] != s.value]
        if stale:
            self._set_torque(io, motor.motor_id, on=False)
            for s in stale:
                log.info("%s: EEPROM %s %d -> %d", motor.describe(), s.name,
                         current[s.item.name], s.value)  # fmt: skip
                io.write(motor.motor_id, s.item, s.value)
        for s in motor.settings:
            if s.area is Area.RAM:
                io.write(motor.motor_id, s.item, s.value)

    def _read_items(self, io: BusIO, motor: MotorConfig, items: Sequence[Item]) -> dict[str, int]:
        """Values of ``items`` from one READ of the block that spans them."""
        if not items:
            return {}
        start = min(i.address for i in items)
        end = max(i.end for i in items)
        block = io.read_block(motor.motor_id, start, end - start)
        return {i.name: i.decode(block[i.address - start : i.end - start]) for i in items}

    def read_settings(self) -> list[SettingReading]:
        """Every configured setting with the value read from its motor."""
        with self._lock:
            io = self._require_io()
            out: list[SettingReading] = []
            for motor in self.config.motors:
                actual = self._read_items(io, motor, [s.item for s in motor.settings])
                for s in motor.settings:
                    out.append(SettingReading(motor.motor_id, motor.role, s.name,
                                              s.area.value, s.value, actual[s.name]))  # fmt: skip
            return out

    def verify_settings(self) -> list[SettingDiff]:
        """Settings whose motor value differs from the configuration (empty: all match)."""
        return [
            SettingDiff(r.motor_id, r.role, r.item, r.configured, r.actual)
            for r in self.read_settings()
            if not r.matches
        ]

    def read_item(self, role_or_id: str | int, name: str) -> int:
        """One control-table item of one motor (for tools and diagnostics)."""
        with self._lock:
            io = self._require_io()
            motor = self.config.motor(role_or_id)
            return io.read(motor.motor_id, motor.table.item(name))

    # ---- torque / hardware errors ----------------------------------------------------
    def _set_torque(self, io: BusIO, motor_id: int, *, on: bool) -> None:
        io.write(motor_id, self._torque_item, 1 if on else 0)
        self._torque_on[motor_id] = on

    def torque_off(self) -> None:
        """Torque off on both motors (tries both, then raises the first error)."""
        with self._lock:
            io = self._require_io()
            first: MotorError | None = None
            for motor in self.config.motors:
                try:
                    self._set_torque(io, motor.motor_id, on=False)
                except MotorError as exc:
                    first = first or exc
            if first is not None:
                raise first

    def read_hardware_status(self) -> dict[str, int]:
        """Hardware Error Status of each motor by role (0: no fault)."""
        with self._lock:
            io = self._require_io()
            return {m.role: io.read(m.motor_id, self._hw_status_item) for m in self.config.motors}

    def _read_alerts(self, io: BusIO) -> dict[int, int]:
        """Hardware Error Status of every motor that raised the alert bit (non-zero only)."""
        alerted = sorted(io.alerts)
        io.alerts.clear()
        faulted: dict[int, int] = {}
        for motor_id in alerted:
            status = io.read(motor_id, self._hw_status_item)
            if status:
                faulted[motor_id] = status
            else:
                log.warning("%s raised the alert bit but Hardware Error Status is 0",
                            self._describe(motor_id))  # fmt: skip
        io.alerts.difference_update(set(alerted) - set(faulted))
        return faulted

    def _hardware_error(
        self, motor_id: int, status: int, faulted: dict[int, int], context: str = ""
    ) -> MotorHardwareError:
        return MotorHardwareError.from_status(
            motor_id, self._role(motor_id), status, context, faulted
        )

    def _role(self, motor_id: int) -> str:
        for m in self.config.motors:
            if m.motor_id == motor_id:
                return m.role
        return "?"

    def _raise_on_alerts(self, io: BusIO) -> None:
        if not io.alerts:
            return
        faulted = self._read_alerts(io)
        if faulted:
            motor_id, status = next(iter(faulted.items()))
            raise self._hardware_error(motor_id, status, faulted)

    def _reboot_and_wait(self, io: BusIO, motor_ids: Iterable[int]) -> dict[int, int]:
        """REBOOT each motor and wait until it answers again; the motors whose hardware
        error is still latched afterwards (ID -> Hardware Error Status).

        A lost status packet of the REBOOT is not retried blindly (the motor may be booting);
        the motor is pinged back and, if its error is still latched (the REBOOT never
        arrived), rebooted again, within the retry budget.
        """
        still: dict[int, int] = {}
        for motor_id in motor_ids:
            for attempt in range(1 + self.config.comm_retries):
                io.reboot(motor_id)
                self._torque_on[motor_id] = False
                self._wait_for(io, motor_id)
                io.alerts.discard(motor_id)
                status = io.read(motor_id, self._hw_status_item)
                io.alerts.discard(motor_id)
                if status == 0:
                    break
                if attempt == self.config.comm_retries:
                    still[motor_id] = status
                    break
                log.warning("%s still reports 0x%02x after a REBOOT; rebooting again",
                            self._describe(motor_id), status)  # fmt: skip
        return still

    def _wait_for(self, io: BusIO, motor_id: int) -> None:
        deadline = time.monotonic() + self.config.reboot_wait_s
        while True:
            try:
                io.ping(motor_id, retries=0)
                return
            except MotorCommError:
                if time.monotonic() >= deadline:
                    raise MotorCommError(
                        f"{self._describe(motor_id)} did not answer within "
                        f"{self.config.reboot_wait_s} s after a REBOOT"
                    ) from None

    def reboot(self, role_or_id: str | int) -> None:
        """Reboot one motor, wait for it, re-apply its settings (torque stays off)."""
        with self._lock:
            io = self._require_io()
            motor = self.config.motor(role_or_id)
            still = self._reboot_and_wait(io, [motor.motor_id])
            if still:
                raise self._hardware_error(motor.motor_id, still[motor.motor_id], still,
                                           "that persists after a reboot")  # fmt: skip
            self._apply_motor(io, motor)

    def _recover(self, io: BusIO, faulted: dict[int, int]) -> None:
        """Hardware-error policy, step 2: reboot, re-apply settings, torque on."""
        still = self._reboot_and_wait(io, faulted)
        if still:
            motor_id, status = next(iter(still.items()))
            raise self._hardware_error(motor_id, status, still, "that persists after a reboot")
        for motor_id in faulted:
            motor = self.config.motor(motor_id)
            self._apply_motor(io, motor)
            diffs = [d for d in self.verify_settings() if d.motor_id == motor_id]
            if diffs:
                raise SettingsMismatchError(
                    f"after a reboot: {'; '.join(str(d) for d in diffs)}"
                )
        self._raise_on_alerts(io)
        for motor_id in faulted:
            self._set_torque(io, motor_id, on=True)

    # ---- moves -----------------------------------------------------------------------
    def _check_goal(self, motor: MotorConfig, ticks: int) -> int:
        if isinstance(ticks, bool) or not isinstance(ticks, numbers.Integral):
            raise TypeError(f"{motor.role} goal must be an integer number of ticks, got {ticks!r}")
        ticks = int(ticks)
        lo, hi = motor.min_position_ticks, motor.max_position_ticks
        if not lo <= ticks <= hi:
            raise GoalOutOfLimitsError(motor.role, ticks, lo, hi)
        return ticks

    def move(self, yaw_ticks: int, pitch_ticks: int) -> MoveResult:
        """Move both axes (one SYNC WRITE), wait until both are within tolerance and not
        moving; return the read-back ticks and the duration.

        Goals outside the configured limits raise GoalOutOfLimitsError before anything is
        sent. A hardware error is logged, the motor rebooted and re-configured, and the move
        retried once; a second one raises MotorHardwareError. A timeout raises
        MoveTimeoutError (or returns ``reached_tolerance=False`` with ``on_timeout =
        "return"``).
        """
        cfg = self.config
        yaw_ticks = self._check_goal(cfg.yaw, yaw_ticks)
        pitch_ticks = self._check_goal(cfg.pitch, pitch_ticks)
        with self._lock:
            io = self._require_io()
            try:
                return self._move_once(io, yaw_ticks, pitch_ticks)
            except MotorHardwareError as first:
                log.error("%s; rebooting, re-applying settings and retrying the move once",
                          first)  # fmt: skip
                self._recover(io, first.faulted or {first.motor_id: first.status})
            try:
                return self._move_once(io, yaw_ticks, pitch_ticks)
            except MotorHardwareError as second:
                raise self._hardware_error(
                    second.motor_id, second.status, second.faulted,
                    "again after a reboot and one retry of the move",
                ) from second  # fmt: skip

    def _poll(self, io: BusIO) -> dict[int, AxisState]:
        start, length = self._poll_span
        ids = [m.motor_id for m in self.config.motors]
        blocks = io.sync_read(start, length, ids)

        def value(block: bytes, item: Item) -> int:
            return item.decode(block[item.address - start : item.end - start])

        return {
            motor_id: AxisState(
                goal_ticks=value(block, self._goal_item),
                present_ticks=value(block, self._present_item),
                moving=bool(value(block, self._moving_item)),
                moving_status=value(block, self._moving_status_item),
            )
            for motor_id, block in blocks.items()
        }

    def _move_once(self, io: BusIO, yaw_ticks: int, pitch_ticks: int) -> MoveResult:
        cfg = self.config
        goals = {cfg.yaw.motor_id: yaw_ticks, cfg.pitch.motor_id: pitch_ticks}
        self._raise_on_alerts(io)
        for motor_id in goals:
            if not self._torque_on.get(motor_id):
                self._set_torque(io, motor_id, on=True)
        io.sync_write(self._goal_item, goals)
        t0 = time.monotonic()
        deadline = t0 + cfg.move_timeout_s
        resends = 0
        while True:
            states = self._poll(io)
            self._raise_on_alerts(io)
            stale = [i for i, s in states.items() if s.goal_ticks != goals[i]]
            if stale:
                # A motor missed the SYNC WRITE (it has no status packet to tell us).
                if resends >= cfg.comm_retries:
                    raise MotorCommError(
                        f"{self._describe(stale[0])} did not take goal {goals[stale[0]]} "
                        f"after {resends + 1} SYNC WRITE(s)"
                    )
                resends += 1
                log.warning("goal not taken by %s; re-sending", self._describe(stale[0]))
                io.sync_write(self._goal_item, goals)
                continue
            settled = all(
                abs(s.present_ticks - goals[i]) <= cfg.move_tolerance_ticks and not s.moving
                for i, s in states.items()
            )
            now = time.monotonic()
            y, p = states[cfg.yaw.motor_id], states[cfg.pitch.motor_id]
            if settled or now >= deadline:
                result = MoveResult(
                    goal_yaw_ticks=yaw_ticks,
                    goal_pitch_ticks=pitch_ticks,
                    yaw_ticks=y.present_ticks,
                    pitch_ticks=p.present_ticks,
                    duration_s=now - t0,
                    reached_tolerance=settled,
                )
                if settled:
                    return result
                return self._timed_out(result, y, p)
            if self._abort_requested:
                raise MoveAbortedError(
                    f"move to yaw {yaw_ticks}, pitch {pitch_ticks} aborted at yaw "
                    f"{y.present_ticks}, pitch {p.present_ticks}"
                )
            if cfg.move_poll_interval_s > 0:
                time.sleep(cfg.move_poll_interval_s)

    def _timed_out(self, result: MoveResult, y: AxisState, p: AxisState) -> MoveResult:
        cfg = self.config
        msg = (
            f"move to yaw {result.goal_yaw_ticks}, pitch {result.goal_pitch_ticks} did not "
            f"settle within {cfg.move_tolerance_ticks} ticks in {cfg.move_timeout_s} s: yaw at "
            f"{y.present_ticks} ({'moving' if y.moving else 'stopped'}), pitch at "
            f"{p.present_ticks} ({'moving' if p.moving else 'stopped'})"
        )
        if cfg.move_timeout_policy == "return":
            log.warning("%s", msg)
            return result
        raise MoveTimeoutError(msg, result)

    def read_positions(self) -> tuple[int, int]:
        """Present (yaw, pitch) in ticks, from one SYNC READ."""
        with self._lock:
            io = self._require_io()
            ids = [m.motor_id for m in self.config.motors]
            item = self._present_item
            blocks = io.sync_read(item.address, item.size, ids)
            return (item.decode(blocks[ids[0]]), item.decode(blocks[ids[1]]))

    def park(self) -> None:
        """Move to the configured park pose."""
        self.move(self.config.park.yaw_ticks, self.config.park.pitch_ticks)


def _discard_port(port: WaitingPortHandler) -> None:
    """Close a port that failed to set up, if the SDK got as far as opening it."""
    ser = port.ser
    if ser is None:
        return
    try:
        ser.close()
    except (OSError, serial.SerialException) as exc:  # pragma: no cover - best effort
        log.warning("closing %s: %s", port.port_name, exc)
    port.is_open = False
