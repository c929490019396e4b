"""The rig's motor configuration (``firmware_config/motors/rig.toml``) as typed dataclasses.

Everything is checked when the file is loaded, before anything touches a motor: unknown
keys, unknown items, values outside the model's range, duplicate IDs, position limits,
the park pose. Errors are :class:`daemon.errors.ConfigError` naming file, key and range.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from daemon.errors import ConfigError
from daemon.motors.control_table import (
    MOTOR_CONFIG_DIR,
    Area,
    ControlTable,
    Item,
    baud_code,
    known_models,
    load_control_table,
)

DEFAULT_RIG_CONFIG = MOTOR_CONFIG_DIR / "rig.toml"
ROLES = ("yaw", "pitch")
POSITION_CONTROL_MODE = 3
DRIVE_MODE_REVERSE = 0x01  # Drive Mode bit 0
#: A tolerance above this records poses far from their goal as reached (a yaw bucket of
#: the 20 x 10 grid is 205 ticks wide).
MAX_TOLERANCE_TICKS = 200
#: A Temperature Limit below this trips the overheating shutdown in normal use at room
#: temperature (the XL430 runs 10-20 degC above ambient when it holds and moves a load).
MIN_TEMPERATURE_LIMIT_C = 60
#: Items the rig config may not set: changing them would lose contact with the motor or
#: break the driver's assumptions (status packets after every instruction).
FORBIDDEN_SETTINGS = {
    "ID": "the motor ID is the motor's `id` key",
    "Baud Rate": "the bus baud rate is [bus] baud_rate",
    "Protocol Type": "the driver speaks Protocol 2.0 only",
    "Status Return Level": "the driver needs a status packet after every instruction",
    "Torque Enable": "the driver switches torque itself",
    "Goal Position": "goals are given to move()",
}


@dataclass(frozen=True)
class Setting:
    """One configured control-table value of one motor."""

    item: Item
    value: int

    @property
    def name(self) -> str:
        return self.item.name

    @property
    def area(self) -> Area:
        return self.item.area


@dataclass(frozen=True)
class MotorConfig:
    """One motor of the rig."""

    role: str  # "yaw" or "pitch"
    motor_id: int
    model: str
    table: ControlTable = dataclasses.field(repr=False, compare=False)
    settings: tuple[Setting, ...] = ()

    def value(self, name: str) -> int:
        """Configured value of item ``name`` or, when not configured, its reset value."""
        item = self.table.item(name)
        for s in self.settings:
            if s.item == item:
                return s.value
        if isinstance(item.reset, int):
            return item.reset
        raise KeyError(f"{name!r} has no configured or reset value")

    @property
    def min_position_ticks(self) -> int:
        return self.value("Min Position Limit")

    @property
    def max_position_ticks(self) -> int:
        return self.value("Max Position Limit")

    @property
    def model_number(self) -> int:
        return self.table.model_number

    def describe(self) -> str:
        return f"{self.role} motor (ID {self.motor_id}, {self.model})"


@dataclass(frozen=True)
class ParkPose:
    yaw_ticks: int
    pitch_ticks: int


@dataclass(frozen=True)
class MotorRigConfig:
    """The motor bus of the rig: port, baud rate, both motors and the move policy."""

    source: Path
    port: str
    baud_rate: int
    protocol: float
    yaw: MotorConfig
    pitch: MotorConfig
    move_tolerance_ticks: int
    move_timeout_s: float
    move_poll_interval_s: float
    move_timeout_policy: str  # "raise" or "return"
    park: ParkPose
    comm_retries: int  # retries per transaction after the first attempt
    retry_backoff_s: float
    latency_timer_ms: float
    reboot_wait_s: float

    @property
    def motors(self) -> tuple[MotorConfig, MotorConfig]:
        """(yaw, pitch)."""
        return (self.yaw, self.pitch)

    def motor(self, role_or_id: str | int) -> MotorConfig:
        for m in self.motors:
            if role_or_id in (m.role, m.motor_id):
                return m
        raise KeyError(f"no motor {role_or_id!r} in {self.source}")

    def replace(self, **changes: Any) -> MotorRigConfig:
        """A copy with some fields changed (validated like a file)."""
        new = dataclasses.replace(self, **changes)
        _check_rig(new)
        return new


class ConfigKeyError(ConfigError):
    """A motor config key with a wrong, missing or out-of-range value (a ConfigError)."""

    def __init__(self, message: str, *, path: Path, key: str) -> None:
        super().__init__(message)
        self.path = path
        self.key = key  # dotted, e.g. "motors.yaw.settings.profile_velocity"


class _Reader:
    """Typed access to a TOML table with errors naming file and dotted key."""

    def __init__(self, path: Path, data: dict[str, Any], prefix: str) -> None:
        self.path = path
        self.data = data
        self.prefix = prefix
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def error(self, name: str, message: str) -> ConfigKeyError:
        return ConfigKeyError(f"{self.path}: key {self.key(name)!r}: {message}", path=self.path,
                              key=self.key(name))

    def _get(self, name: str, default: Any) -> Any:
        self.used.add(name)
        if name not in self.data:
            if default is _REQUIRED:
                raise ConfigError(f"{self.path}: missing key {self.key(name)!r}")
            return default
        return self.data[name]

    def integer(self, name: str, low: int, high: int, default: Any = None) -> int:
        value = self._get(name, default if default is not None else _REQUIRED)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, f"expected an integer in {low}..{high}, got {value!r}")
        if not low <= value <= high:
            raise self.error(name, f"{value} is outside the allowed range {low}..{high}")
        return value

    def number(self, name: str, low: float, high: float, default: Any = None) -> float:
        value = self._get(name, default if default is not None else _REQUIRED)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(name, f"expected a number in {low}..{high}, got {value!r}")
        if not math.isfinite(value):
            raise self.error(name, f"{value} is not a finite number (allowed {low}..{high})")
        if not low <= float(value) <= high:
            raise self.error(name, f"{value} is outside the allowed range {low}..{high}")
        return float(value)

    def string(self, name: str, default: Any = None, choices: tuple[str, ...] = ()) -> str:
        value = self._get(name, default if default is not None else _REQUIRED)
        if not isinstance(value, str) or not value:
            raise self.error(name, f"expected a non-empty string, got {value!r}")
        if choices and value not in choices:
            raise self.error(name, f"{value!r} is not one of {list(choices)}")
        return value

    def table(self, name: str, required: bool = True) -> _Reader:
        value = self._get(name, _REQUIRED if required else {})
        if not isinstance(value, dict):
            raise self.error(name, f"expected a table, got {value!r}")
        return _Reader(self.path, value, self.key(name))

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            where = f"[{self.prefix}]" if self.prefix else "the top level"
            raise ConfigError(
                f"{self.path}: unknown key(s) {unknown} in {where}; allowed: {sorted(self.used)}"
            )


_REQUIRED = object()


def _read_settings(reader: _Reader, table: ControlTable) -> tuple[Setting, ...]:
    settings: list[Setting] = []
    for key, value in reader.data.items():
        reader.used.add(key)
        if not table.has(key):
            writable = sorted(i.key for i in table if i.writable and "indirect" not in i.key)
            raise reader.error(
                key, f"{table.model} has no control-table item {key!r}; settable items: {writable}"
            )
        item = table.item(key)
        if item.name in FORBIDDEN_SETTINGS:
            raise reader.error(key, f"may not be set here: {FORBIDDEN_SETTINGS[item.name]}")
        if not item.writable:
            raise reader.error(key, f"{item.name!r} is read-only")
        if isinstance(value, bool) or not isinstance(value, int):
            raise reader.error(
                key, f"expected an integer in {item.describe_range()}, got {value!r}"
            )
        if not item.static_check(value):
            raise reader.error(
                key,
                f"{value} is outside the allowed range {item.describe_range()} of "
                f"{table.model} item {item.name!r}",
            )
        settings.append(Setting(item, value))
    # Bounds that refer to other items (e.g. Goal PWM within +-PWM Limit).
    configured = {s.item.name: s.value for s in settings}

    def lookup(name: str) -> int:
        if name in configured:
            return configured[name]
        reset = table.item(name).reset
        return reset if isinstance(reset, int) else 0

    for s in settings:
        if not s.item.limit_check(s.value, lookup):
            raise reader.error(
                s.item.key,
                f"{s.value} is outside the allowed range {s.item.describe_range(lookup)} of "
                f"{table.model} item {s.item.name!r}",
            )
    return tuple(settings)


def _read_motor(role: str, section: _Reader) -> MotorConfig:
    motor = section.table(role)
    motor_id = motor.integer("id", 0, 252)
    model = motor.string("model")
    try:
        table = load_control_table(model)
    except ConfigError:
        raise motor.error("model", f"unknown model {model!r}; known: {known_models()}") from None
    settings = _read_settings(motor.table("settings", required=False), table)
    motor.finish()
    cfg = MotorConfig(role=role, motor_id=motor_id, model=table.model, table=table,
                      settings=settings)  # fmt: skip
    mode = cfg.value("Operating Mode")
    if mode != POSITION_CONTROL_MODE:
        raise motor.error(
            "settings.operating_mode",
            f"{mode} is not supported: the rig driver uses position control mode "
            f"({POSITION_CONTROL_MODE})",
        )
    lo, hi = cfg.min_position_ticks, cfg.max_position_ticks
    if lo > hi:
        raise motor.error(
            "settings.min_position_limit",
            f"{lo} is above max_position_limit {hi} (allowed range 0..{hi})",
        )
    drive = cfg.value("Drive Mode")
    if drive & DRIVE_MODE_REVERSE:
        raise motor.error(
            "settings.drive_mode",
            f"{drive} sets bit 0 (reverse mode): the motor would count ticks the other way "
            "round and every recorded pose would be mirrored (the rig geometry assumes normal "
            "mode); allowed: 0, 4, 8, 12")
    temp = cfg.value("Temperature Limit")
    if temp < MIN_TEMPERATURE_LIMIT_C:
        raise motor.error(
            "settings.temperature_limit",
            f"{temp} is below {MIN_TEMPERATURE_LIMIT_C} degC: the motor would shut down with "
            f"overheating in normal use (allowed {MIN_TEMPERATURE_LIMIT_C}..100)")
    supply = round(table.nominal_supply_v * 10)
    v_lo, v_hi = cfg.value("Min Voltage Limit"), cfg.value("Max Voltage Limit")
    if not v_lo <= supply <= v_hi:
        key = "settings.min_voltage_limit" if v_lo > supply else "settings.max_voltage_limit"
        raise motor.error(
            key,
            f"voltage limits {v_lo / 10:g}..{v_hi / 10:g} V exclude the {table.model}'s "
            f"nominal supply {table.nominal_supply_v:g} V: it would report an input voltage "
            "error at once")
    return cfg


def longest_move_s(motor: MotorConfig) -> float:
    """Seconds the profile of ``motor`` takes from one position limit to the other
    (velocity-based: trapezoid or triangle; time-based: Profile Velocity in ms). 0.0 when
    the profile is unlimited (Profile Velocity 0 and no Velocity Limit)."""
    table = motor.table
    distance = float(motor.max_position_ticks - motor.min_position_ticks)
    pv, pa = motor.value("Profile Velocity"), motor.value("Profile Acceleration")
    if motor.value("Drive Mode") & 0x04:  # time-based profile
        return pv / 1000.0
    v_raw = min(pv, motor.value("Velocity Limit")) if pv > 0 else motor.value("Velocity Limit")
    if v_raw <= 0 or distance <= 0:
        return 0.0
    v = table.velocity_ticks_per_s(v_raw)
    if pa <= 0:
        return distance / v
    a = table.acceleration_ticks_per_s2(pa)
    if distance >= v * v / a:
        return distance / v + v / a
    return 2.0 * math.sqrt(distance / a)


def load_rig_config(path: Path | None = None) -> MotorRigConfig:
    """Load and validate a rig motor config (default: the shipped ``rig.toml``)."""
    path = Path(path) if path is not None else DEFAULT_RIG_CONFIG
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: motor config file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read motor config: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None

    top = _Reader(path, data, "")
    bus = top.table("bus")
    port = bus.string("port")
    baud_rate = bus.integer("baud_rate", 9600, 4_500_000)
    try:
        baud_code(baud_rate)
    except ConfigError as exc:
        raise bus.error("baud_rate", str(exc)) from None
    protocol = bus.number("protocol", 2.0, 2.0, default=2.0)
    latency = bus.number("latency_timer_ms", 0.0, 1000.0, default=16)
    retries = bus.integer("comm_retries", 0, 20, default=3)
    backoff = bus.number("retry_backoff_s", 0.0, 5.0, default=0.01)
    reboot_wait = bus.number("reboot_wait_s", 0.05, 30.0, default=2.0)
    bus.finish()

    move = top.table("move")
    tolerance = move.integer("tolerance_ticks", 1, MAX_TOLERANCE_TICKS)
    timeout = move.number("timeout_s", 0.01, 600.0)
    poll = move.number("poll_interval_s", 0.0, 1.0, default=0.01)
    policy = move.string("on_timeout", default="raise", choices=("raise", "return"))
    move.finish()

    park = top.table("park")
    park_pose = ParkPose(park.integer("yaw_ticks", 0, 4095), park.integer("pitch_ticks", 0, 4095))
    park.finish()

    motors = top.table("motors")
    yaw = _read_motor("yaw", motors)
    pitch = _read_motor("pitch", motors)
    motors.finish()
    top.finish()

    cfg = MotorRigConfig(
        source=path,
        port=port,
        baud_rate=baud_rate,
        protocol=protocol,
        yaw=yaw,
        pitch=pitch,
        move_tolerance_ticks=tolerance,
        move_timeout_s=timeout,
        move_poll_interval_s=poll,
        move_timeout_policy=policy,
        park=park_pose,
        comm_retries=retries,
        retry_backoff_s=backoff,
        latency_timer_ms=latency,
        reboot_wait_s=reboot_wait,
    )
    _check_rig(cfg)
    for m in cfg.motors:
        need = longest_move_s(m)
        if need > cfg.move_timeout_s:
            raise ConfigError(
                f"{path}: key 'move.timeout_s': {cfg.move_timeout_s:g} s is shorter than the "
                f"{m.role} motor's longest move ({need:.1f} s from {m.min_position_ticks} to "
                f"{m.max_position_ticks} ticks at its profile velocity/acceleration): such "
                "moves would always time out")
    return cfg


def _check_rig(cfg: MotorRigConfig) -> None:
    """Checks across motors (also run by :meth:`MotorRigConfig.replace`)."""
    where = cfg.source
    if cfg.yaw.motor_id == cfg.pitch.motor_id:
        raise ConfigError(
            f"{where}: keys 'motors.yaw.id' and 'motors.pitch.id': duplicate motor ID "
            f"{cfg.yaw.motor_id}; each motor needs its own ID in 0..252"
        )
    for motor, ticks in ((cfg.yaw, cfg.park.yaw_ticks), (cfg.pitch, cfg.park.pitch_ticks)):
        lo, hi = motor.min_position_ticks, motor.max_position_ticks
        if not lo <= ticks <= hi:
            raise ConfigError(
                f"{where}: key 'park.{motor.role}_ticks': {ticks} is outside the "
                f"{motor.role} position limits {lo}..{hi}"
            )
    if cfg.move_poll_interval_s > cfg.move_timeout_s:
        raise ConfigError(
            f"{where}: key 'move.poll_interval_s': {cfg.move_poll_interval_s:g} s is longer "
            f"than move.timeout_s {cfg.move_timeout_s:g} s")
    for name in ("move_timeout_s", "move_poll_interval_s", "retry_backoff_s",
                 "latency_timer_ms", "reboot_wait_s"):
        value = getattr(cfg, name)
        if not math.isfinite(value):
            raise ConfigError(f"{where}: {name} = {value!r} is not a finite number")
    if cfg.move_timeout_policy not in ("raise", "return"):
        raise ConfigError(f"{where}: key 'move.on_timeout': must be 'raise' or 'return'")
