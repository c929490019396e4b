"""One emulated X-series motor: control-table memory, position controller, faults.

State is evaluated lazily at the simulated time of each access (no background thread):
the trajectory is a :mod:`daemon.sim.dxl_profile` profile, pending fault events (a
hardware fault tripping mid-move) are applied in time order before a value is read.

Frames: internally positions are "physical" ticks; registers are in the homing-offset
frame (Present Position = physical + Homing Offset), as on the real motor.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from daemon.motors.control_table import (
    X_SERIES_BAUD_RATES,
    Area,
    ControlTable,
    Item,
    baud_code,
    load_control_table,
)
from daemon.motors.hardware_status import ALERT_BIT, HardwareFault, StatusError
from daemon.sim.dxl_faults import Fault, FaultBook, FaultSpec
from daemon.sim.dxl_profile import Profile, ProfileKind, plan_time_profile, plan_velocity_profile

POSITION_MODE = 3
EXTENDED_POSITION_MODE = 4
IN_POSITION_TICKS = 4  # Moving Status bit 0 within this many ticks of the goal
FOLLOWING_ERROR_TICKS = 64
TEMPERATURE_TAU_S = 600.0
MOVING_BIT_IN_POSITION = 0x01
MOVING_BIT_PROFILE_ONGOING = 0x02
MOVING_BIT_FOLLOWING_ERROR = 0x08


@dataclass(frozen=True)
class VirtualMotorSpec:
    """How one emulated motor starts (picklable, for the emulator process)."""

    motor_id: int
    model: str = "XL430-W250"
    baud_rate: int = 57600
    position_ticks: int = 2048
    firmware_version: int | None = None  # None: the control table's
    eeprom: Mapping[str, int] = field(default_factory=dict)  # EEPROM values at power-up
    supply_voltage_v: float | None = None  # None: the model's nominal supply
    ambient_temp_c: float = 28.0


class VirtualMotor:
    """A Dynamixel X-series motor as seen through its control table."""

    def __init__(
        self,
        spec: VirtualMotorSpec,
        clock: Callable[[], float],
        *,
        rng: random.Random | None = None,
        noise_ticks: int = 2,
        table: ControlTable | None = None,
    ) -> None:
        self.spec = spec
        self.table = table or load_control_table(spec.model)
        self.clock = clock  # simulated seconds
        self.rng = rng or random.Random(spec.motor_id)
        self.noise_ticks = noise_ticks
        self.faults = FaultBook()
        self.mem = bytearray(self.table.size)
        self.offline_until = 0.0  # real (monotonic) time until which a reboot lasts
        self._pos = float(spec.position_ticks)  # physical ticks when not following a profile
        self._profile: Profile | None = None
        self._stall_x: float | None = None
        self._trip: tuple[float, HardwareFault] | None = None
        self._hw_status = 0
        self._persistent_bits = 0  # hardware faults that survive a REBOOT
        self._supply_v = spec.supply_voltage_v or self.table.nominal_supply_v
        self._temp_c = spec.ambient_temp_c
        self._temp_t = clock()
        self._registered: tuple[int, bytes] | None = None
        self._item = self.table.item
        self._power_on(keep_eeprom=False)
        self._apply_spec_eeprom()

    # ---- raw memory ------------------------------------------------------------------
    def _get(self, name: str) -> int:
        item = self._item(name)
        return item.decode(self.mem[item.address : item.end])

    def _put(self, item: Item, value: int) -> None:
        lo, hi = item.representable
        value = min(max(int(value), lo), hi)
        self.mem[item.address : item.end] = item.encode(value)

    def _set(self, name: str, value: int) -> None:
        self._put(self._item(name), value)

    @property
    def motor_id(self) -> int:
        return self._get("ID")

    @property
    def baud_rate(self) -> int:
        return X_SERIES_BAUD_RATES.get(self._get("Baud Rate"), -1)

    @property
    def torque_on(self) -> bool:
        return self._get("Torque Enable") == 1

    @property
    def firmware_version(self) -> int:
        return self._get("Firmware Version")

    @property
    def status_return_level(self) -> int:
        return self._get("Status Return Level")

    @property
    def return_delay_s(self) -> float:
        return self._get("Return Delay Time") * 2e-6

    @property
    def hardware_status(self) -> int:
        self.refresh()
        return self._hw_status

    def error_byte(self, code: int = 0) -> int:
        """Error byte of a status packet: ``code`` plus the alert bit when faulted."""
        self._process_events(self.clock())
        return (code & 0x7F) | (ALERT_BIT if self._hw_status else 0)

    # ---- power-up / reboot -----------------------------------------------------------
    def _power_on(self, *, keep_eeprom: bool) -> None:
        """Reset values into memory (RAM always, EEPROM unless ``keep_eeprom``)."""
        t = self.clock()
        self._pos, _ = self._physical_state(t)
        self._profile = None
        self._stall_x = None
        self._trip = None
        self._registered = None
        deferred: list[Item] = []
        for item in self.table:
            if keep_eeprom and item.area is Area.EEPROM:
                continue
            if isinstance(item.reset, int):
                self._put(item, item.reset)
            elif isinstance(item.reset, str):
                deferred.append(item)
            else:
                self._put(item, 0)
        if not keep_eeprom:
            self._set("ID", self.spec.motor_id)
            self._set("Baud Rate", baud_code(self.spec.baud_rate))
            self._set("Firmware Version", self.spec.firmware_version or self.table.firmware_version)
        self.refresh(t)
        for item in deferred:
            assert isinstance(item.reset, str)
            self._put(item, self._get(item.reset))
        if self.table.has("Startup Configuration") and self._get("Startup Configuration") & 1:
            self._apply(self._item("Torque Enable"), 1, t)

    def _apply_spec_eeprom(self) -> None:
        for name, value in self.spec.eeprom.items():
            item = self._item(name)
            if item.area is not Area.EEPROM:
                raise ValueError(f"{name!r} is not an EEPROM item of {self.table.model}")
            self._put(item, value)
        self.refresh()

    def reboot(self, real_now: float, boot_time_s: float) -> None:
        """REBOOT: latched errors cleared, RAM reset, EEPROM kept, offline while booting.

        The injected condition behind a hardware fault (heat, low supply) ends here.
        """
        t = self.clock()
        self._freeze(t)
        self._hw_status = 0
        self._temp_c = min(self._temp_c, self._get("Temperature Limit") - 10.0)
        self._temp_t = t
        self._supply_v = self.spec.supply_voltage_v or self.table.nominal_supply_v
        self._power_on(keep_eeprom=True)
        self._relatch_persistent(t)
        self.offline_until = real_now + boot_time_s

    def _relatch_persistent(self, t: float) -> None:
        for bit in HardwareFault:
            if self._persistent_bits & bit:
                self._latch(bit, t)

    def clear_faults(self) -> None:
        """Forget pending and persistent faults (a latched error stays until a REBOOT)."""
        self.faults.clear()
        self._persistent_bits = 0

    def factory_reset(self, option: int, real_now: float, boot_time_s: float) -> None:
        """FACTORY RESET: 0xFF all, 0x01 all but ID, 0x02 all but ID and Baud Rate."""
        keep_id = self._get("ID")
        keep_baud = self._get("Baud Rate")
        t = self.clock()
        self._freeze(t)
        self._hw_status = 0
        self._power_on(keep_eeprom=False)
        if option == 0xFF:
            self._set("ID", 1)
            self._set("Baud Rate", 1)
        else:
            self._set("ID", keep_id)
            self._set("Baud Rate", keep_baud if option == 0x02 else 1)
        self._relatch_persistent(t)
        self.offline_until = real_now + boot_time_s

    def clear_multi_turn(self) -> int:
        """CLEAR multi-turn: Present Position to its value within one turn (0..4095), the
        Goal Position shifted by the same whole turns so a motor at rest stays at rest.
        Only while stopped: a moving motor answers Result Fail and nothing changes."""
        t = self.clock()
        self.refresh(t)
        profile = self._profile
        if self._get("Moving") or (profile is not None and profile.ongoing(t) and self.torque_on):
            return StatusError.RESULT_FAIL
        self._freeze(t)
        offset = self._get("Homing Offset")
        tpr = self.table.ticks_per_rev
        present = round(self._pos) + offset
        shift = present % tpr - present
        if shift:
            self._pos += shift
            goal = self._item("Goal Position")
            lo, hi = goal.representable
            self._put(goal, min(max(self._get("Goal Position") + shift, lo), hi))
        self.refresh(t)
        return 0

    # ---- motion ----------------------------------------------------------------------
    def _physical_state(self, t: float) -> tuple[float, float]:
        profile = self._profile
        if profile is None:
            return self._pos, 0.0
        x, v = profile.state(t)
        if self._stall_x is not None:
            direction = math.copysign(1.0, profile.x_end - profile.x_start)
            if (x - self._stall_x) * direction >= 0:
                return self._stall_x, 0.0
        return x, v

    def _freeze(self, t: float) -> None:
        self._pos, _ = self._physical_state(t)
        self._profile = None
        self._stall_x = None
        self._trip = None

    def _limits_ticks_s(self) -> tuple[float, float]:
        """(v_max ticks/s, a_max ticks/s^2) of a velocity-based profile."""
        table = self.table
        v_limit_raw = self._get("Velocity Limit") or 1023
        pv = self._get("Profile Velocity")
        pa = self._get("Profile Acceleration")
        v_raw = min(pv, v_limit_raw) if pv > 0 else v_limit_raw
        v_max = table.velocity_ticks_per_s(v_raw)
        a_max = table.acceleration_ticks_per_s2(pa) if pa > 0 else math.inf
        return v_max, a_max

    def _start_move(self, goal: int, t: float) -> None:
        x, v = self._physical_state(t)
        target = float(goal - self._get("Homing Offset"))
        pv = self._get("Profile Velocity")
        pa = self._get("Profile Acceleration")
        time_based = bool(self._get("Drive Mode") & 0x04)
        if time_based and pv > 0:
            profile = plan_time_profile(t, x, target, t_acc=pa / 1000.0, t_total=pv / 1000.0)
        else:
            v_max, a_max = self._limits_ticks_s()
            profile = plan_velocity_profile(t, x, v, target, v_max=v_max, a_max=a_max)
            if pv == 0 and pa == 0:
                profile = Profile(profile.t_start, profile.x_start, profile.x_end,
                                  profile.segments, ProfileKind.STEP)  # fmt: skip
        self._profile = profile
        self._pos = target
        self._stall_x = None
        self._trip = None
        fault = self.faults.take_move_fault()
        if fault is None:
            return
        if fault.fault is Fault.STALL:
            self._stall_x = x + fault.fraction * (target - x)
        elif fault.fault.hardware_bit is not None:
            when = profile.time_at_fraction(fault.fraction) if profile.duration > 0 else t
            self._trip = (when, fault.fault.hardware_bit)

    # ---- hardware faults -------------------------------------------------------------
    def inject(self, spec: FaultSpec) -> None:
        """Add a fault; an ``immediate`` hardware fault trips now."""
        if spec.immediate:
            bit = spec.fault.hardware_bit
            if bit is None:
                raise ValueError(f"{spec.fault.value} cannot be immediate")
            self.faults.applied[spec.fault] = self.faults.applied.get(spec.fault, 0) + 1
            if spec.persistent:
                self._persistent_bits |= int(bit)
            self._latch(bit, self.clock())
            return
        self.faults.add(spec)

    def _latch(self, bit: HardwareFault, t: float) -> None:
        if bit is HardwareFault.OVERHEATING:
            self._temp_c = max(self._temp_c, self._get("Temperature Limit") + 3.0)
            self._temp_t = t
        elif bit is HardwareFault.INPUT_VOLTAGE:
            self._supply_v = self._get("Min Voltage Limit") / 10.0 - 1.0
        self._hw_status |= int(bit)
        if self._get("Shutdown") & int(bit):
            self._freeze(t)
            self._set("Torque Enable", 0)

    def _process_events(self, t: float) -> None:
        if self._trip is not None and t >= self._trip[0]:
            when, bit = self._trip
            self._trip = None
            self._latch(bit, when)

    def _update_environment(self, t: float, moving: bool) -> None:
        dt = max(0.0, t - self._temp_t)
        if dt > 0:
            target = self.spec.ambient_temp_c + (5.0 if self.torque_on else 0.0)
            target += 10.0 if moving else 0.0
            self._temp_c += (target - self._temp_c) * (1.0 - math.exp(-dt / TEMPERATURE_TAU_S))
            self._temp_t = t
        if self._temp_c > self._get("Temperature Limit"):
            self._latch(HardwareFault.OVERHEATING, t)
        volts_raw = round(self._supply_v * 10)
        if not self._get("Min Voltage Limit") <= volts_raw <= self._get("Max Voltage Limit"):
            self._latch(HardwareFault.INPUT_VOLTAGE, t)

    def refresh(self, t: float | None = None) -> None:
        """Bring the live (read-only) items up to simulated time ``t``."""
        t = self.clock() if t is None else t
        self._process_events(t)
        table = self.table
        offset = self._get("Homing Offset")
        x, v = self._physical_state(t)
        profile = self._profile
        ongoing = profile is not None and profile.ongoing(t) and self.torque_on
        if profile is not None:
            tx, tv = profile.state(t)
        else:
            tx, tv = x, 0.0
        unit = table.velocity_ticks_per_s(1.0)
        v_raw = int(v / unit)
        noise = self.rng.randint(-self.noise_ticks, self.noise_ticks) if self.noise_ticks else 0
        present = round(x) + offset + noise
        goal = self._get("Goal Position")
        moving = ongoing or abs(v_raw) > self._get("Moving Threshold")
        status = 0
        if ongoing:
            status |= MOVING_BIT_PROFILE_ONGOING
        elif self.torque_on and abs(goal - (round(x) + offset)) <= IN_POSITION_TICKS:
            status |= MOVING_BIT_IN_POSITION
        if self._stall_x is not None and abs(tx - x) > FOLLOWING_ERROR_TICKS:
            status |= MOVING_BIT_FOLLOWING_ERROR
        if profile is not None:
            status |= int(profile.kind) << 4
        self._update_environment(t, moving)
        load = 0
        if self.torque_on:
            load = int(math.copysign(150, v)) if v_raw else 20
        self._set("Present Position", present)
        self._set("Present Velocity", v_raw)
        self._set("Position Trajectory", round(tx) + offset)
        self._set("Velocity Trajectory", int(tv / unit))
        self._set("Moving", 1 if moving else 0)
        self._set("Moving Status", status)
        self._set("Present PWM", load * 2)
        self._set("Present Load" if table.has("Present Load") else "Present Current", load)
        self._set("Present Input Voltage", round(self._supply_v * 10))
        self._set("Present Temperature", round(self._temp_c))
        self._set("Hardware Error Status", self._hw_status)
        self._set("Realtime Tick", int(t * 1000) % 32768)
        self._set("Registered Instruction", 1 if self._registered else 0)

    def true_position(self) -> int:
        """Present Position without encoder noise (for tests)."""
        x, _ = self._physical_state(self.clock())
        return round(x) + self._get("Homing Offset")

    # ---- register access -------------------------------------------------------------
    def _fill_indirect(self) -> None:
        for n in range(1, 57):
            name = f"Indirect Address {n}"
            if not self.table.has(name):
                break
            target = self._get(name)
            data_item = self._item(f"Indirect Data {n}")
            if 0 <= target < len(self.mem) and target != data_item.address:
                self.mem[data_item.address] = self.mem[target]

    def read(self, address: int, length: int) -> tuple[int, bytes]:
        """(status error, data) of a READ."""
        if length <= 0 or address + length > len(self.mem) or self.table.item_at(address) is None:
            return StatusError.ACCESS, b""
        self.refresh()
        if address + length > self._item("Indirect Data 1").address:
            self._fill_indirect()
        return 0, bytes(self.mem[address : address + length])

    def _indirect_target(self, item: Item) -> Item | None:
        if not item.name.startswith("Indirect Data "):
            return None
        n = item.name.rsplit(" ", 1)[1]
        target = self._get(f"Indirect Address {n}")
        return self.table.item_at(target)

    def check_write(self, address: int, data: bytes) -> tuple[int, list[tuple[Item, int]]]:
        """Validate a WRITE: (status error, [(item, value)]); nothing is changed."""
        end = address + len(data)
        if not data or end > len(self.mem):
            return StatusError.ACCESS, []
        writes: list[tuple[Item, int]] = []
        pos = address
        while pos < end:
            item = self.table.item_at(pos)
            if item is None or not item.writable:
                return StatusError.ACCESS, []
            if item.address != pos or item.end > end:
                return StatusError.DATA_LENGTH, []
            target = self._indirect_target(item)
            if target is not None:
                if not target.writable:
                    return StatusError.ACCESS, []
                raw = bytearray(self.mem[target.address : target.end])
                raw[self._get(item.name.replace("Data", "Address")) - target.address] = data[
                    pos - address
                ]
                writes.append((target, target.decode(raw)))
            else:
                writes.append((item, item.decode(data[pos - address : item.end - address])))
            pos = item.end
        torque_on = self.torque_on
        new = {item.name: value for item, value in writes}

        def lookup(name: str) -> int:
            return new[name] if name in new else self._get(name)

        for item, value in writes:
            if item.area is Area.EEPROM and torque_on:
                return StatusError.ACCESS, []
            if not item.static_check(value):
                return StatusError.DATA_RANGE, []
            if item.name == "Goal Position" and lookup("Operating Mode") != POSITION_MODE:
                if lookup("Operating Mode") == EXTENDED_POSITION_MODE and abs(value) > 1048575:
                    return StatusError.DATA_RANGE, []
                continue
            if not item.limit_check(value, lookup):
                return StatusError.DATA_LIMIT, []
        return 0, writes

    def write(self, address: int, data: bytes) -> int:
        """WRITE: validate then apply; returns the status error (0: done)."""
        t = self.clock()
        self.refresh(t)
        code, writes = self.check_write(address, data)
        if code:
            return code
        for item, value in writes:
            self._apply(item, value, t)
        return 0

    def reg_write(self, address: int, data: bytes) -> int:
        self.refresh()
        code, _ = self.check_write(address, data)
        if code == 0:
            self._registered = (address, bytes(data))
        return code

    def action(self) -> int:
        if self._registered is None:
            return StatusError.INSTRUCTION
        address, data = self._registered
        self._registered = None
        return self.write(address, data)

    def _apply(self, item: Item, value: int, t: float) -> None:
        name = item.name
        if name == "Torque Enable":
            shutdown_latched = self._hw_status & self._get("Shutdown")
            if value and shutdown_latched:
                return  # stays off until a REBOOT
            if value and not self.torque_on:
                self._freeze(t)
                self._set("Torque Enable", 1)
                x, _ = self._physical_state(t)
                self._set("Goal Position", round(x) + self._get("Homing Offset"))
            elif not value:
                self._freeze(t)
                self._set("Torque Enable", 0)
            return
        self._put(item, value)
        if name == "Goal Position" and self.torque_on:
            self._start_move(value, t)

    # ---- emulator backdoor -----------------------------------------------------------
    def poke(self, name: str, value: int) -> None:
        """Set an item without protocol checks (test set-up, e.g. a mis-set EEPROM)."""
        t = self.clock()
        self.refresh(t)
        self._apply(self._item(name), value, t)

    def peek(self, name: str) -> int:
        self.refresh()
        return self._get(name)
