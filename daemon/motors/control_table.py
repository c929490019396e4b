"""Dynamixel control tables as data: items read from ``firmware_config/motors/<model>.toml``.

Both the driver and the emulator use these tables; code names items ("Goal Position"),
never raw addresses. Values are raw register units; ``signed`` items are two's complement.
"""

from __future__ import annotations

import enum
import functools
import itertools
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from daemon.errors import ConfigError
from firmware_config import CONFIG_DIR

MOTOR_CONFIG_DIR = CONFIG_DIR / "motors"

#: Raw Baud Rate item value -> bits per second (X-series).
X_SERIES_BAUD_RATES: dict[int, int] = {
    0: 9600,
    1: 57600,
    2: 115200,
    3: 1_000_000,
    4: 2_000_000,
    5: 3_000_000,
    6: 4_000_000,
    7: 4_500_000,
}


def baud_code(baud_rate: int) -> int:
    """Baud Rate item value of ``baud_rate`` bps (ConfigError when the X-series lacks it)."""
    for code, bps in X_SERIES_BAUD_RATES.items():
        if bps == baud_rate:
            return code
    raise ConfigError(
        f"baud rate {baud_rate} is not an X-series rate; allowed: "
        f"{sorted(X_SERIES_BAUD_RATES.values())}"
    )


class Area(enum.Enum):
    EEPROM = "eeprom"
    RAM = "ram"


class Access(enum.Enum):
    R = "r"
    RW = "rw"


Bound = int | str  # a number, or "Item" / "-Item": bounded by another item's value


def item_key(name: str) -> str:
    """snake_case key of an item name: "Profile Velocity" -> "profile_velocity"."""
    return "_".join(name.lower().replace("(", " ").replace(")", " ").split())


@dataclass(frozen=True)
class Item:
    """One control-table item."""

    name: str
    address: int
    size: int  # bytes: 1, 2 or 4
    area: Area
    access: Access
    reset: Bound | None = None
    min: Bound | None = None
    max: Bound | None = None
    values: tuple[int, ...] | None = None
    signed: bool = False
    unit: str = ""

    @property
    def key(self) -> str:
        return item_key(self.name)

    @property
    def end(self) -> int:
        """One past the last address of this item."""
        return self.address + self.size

    @property
    def writable(self) -> bool:
        return self.access is Access.RW

    @property
    def representable(self) -> tuple[int, int]:
        """Range of values the item's bytes can hold."""
        bits = 8 * self.size
        if self.signed:
            return -(1 << (bits - 1)), (1 << (bits - 1)) - 1
        return 0, (1 << bits) - 1

    def encode(self, value: int) -> bytes:
        """Little-endian bytes of ``value`` (ValueError when it does not fit)."""
        return int(value).to_bytes(self.size, "little", signed=self.signed)

    def decode(self, data: bytes | bytearray | list[int]) -> int:
        """Value of the item's bytes."""
        raw = bytes(data)
        if len(raw) != self.size:
            raise ValueError(f"{self.name}: expected {self.size} bytes, got {len(raw)}")
        return int.from_bytes(raw, "little", signed=self.signed)

    def describe_range(self, lookup: Callable[[str], int] | None = None) -> str:
        """Human-readable allowed range, e.g. "0..4095" or "one of [1, 3, 4, 16]"."""
        if self.values is not None:
            return f"one of {list(self.values)}"
        lo, hi = self.bounds(lookup)
        return f"{lo}..{hi}"

    def bounds(self, lookup: Callable[[str], int] | None = None) -> tuple[int, int]:
        """Inclusive (min, max); references resolved with ``lookup`` (item name -> value)."""
        rep_lo, rep_hi = self.representable
        lo = _resolve(self.min, lookup, rep_lo)
        hi = _resolve(self.max, lookup, rep_hi)
        return lo, hi

    def static_check(self, value: int) -> bool:
        """True when ``value`` is within the numeric (non-referencing) range of the item."""
        rep_lo, rep_hi = self.representable
        if not rep_lo <= value <= rep_hi:
            return False
        if self.values is not None:
            return value in self.values
        if isinstance(self.min, int) and value < self.min:
            return False
        return not (isinstance(self.max, int) and value > self.max)

    def limit_check(self, value: int, lookup: Callable[[str], int]) -> bool:
        """True when ``value`` is within the bounds that reference other items."""
        if isinstance(self.min, str) and value < _resolve(self.min, lookup, 0):
            return False
        return not (isinstance(self.max, str) and value > _resolve(self.max, lookup, 0))


def _resolve(bound: Bound | None, lookup: Callable[[str], int] | None, default: int) -> int:
    if bound is None:
        return default
    if isinstance(bound, int):
        return bound
    if lookup is None:
        return default
    if bound.startswith("-"):
        return -lookup(bound[1:])
    return lookup(bound)


@dataclass(frozen=True)
class ControlTable:
    """The control table of one Dynamixel model."""

    model: str
    model_number: int
    firmware_version: int
    ticks_per_rev: int
    velocity_unit_rpm: float
    acceleration_unit_rev_per_min2: float
    nominal_supply_v: float
    items: tuple[Item, ...]
    source: Path
    _by_name: dict[str, Item] = field(init=False, repr=False, compare=False)
    _by_key: dict[str, Item] = field(init=False, repr=False, compare=False)
    _owner: dict[int, Item] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        by_name = {item.name: item for item in self.items}
        by_key = {item.key: item for item in self.items}
        object.__setattr__(self, "_by_name", by_name)
        object.__setattr__(self, "_by_key", by_key)
        owner: dict[int, Item] = {}
        for item in self.items:
            for addr in range(item.address, item.end):
                owner[addr] = item
        object.__setattr__(self, "_owner", owner)

    def __iter__(self) -> Iterator[Item]:
        return iter(self.items)

    @property
    def size(self) -> int:
        """Bytes of memory the table spans (one past its last address)."""
        return max(item.end for item in self.items)

    def has(self, name_or_key: str) -> bool:
        return name_or_key in self._by_name or name_or_key in self._by_key

    def item(self, name_or_key: str) -> Item:
        """The item called ``name_or_key`` ("Goal Position" or "goal_position")."""
        found = self._by_name.get(name_or_key) or self._by_key.get(name_or_key)
        if found is None:
            raise KeyError(f"{self.model} has no control-table item {name_or_key!r}")
        return found

    def item_at(self, address: int) -> Item | None:
        """The item that covers ``address`` (None for an undefined address)."""
        return self._owner.get(address)

    def span(self, first: str, last: str) -> tuple[int, int]:
        """(start address, length) of the block from item ``first`` to the end of ``last``."""
        start = self.item(first).address
        end = self.item(last).end
        if end <= start:
            raise ValueError(f"{last!r} does not come after {first!r} in {self.model}")
        return start, end - start

    def velocity_ticks_per_s(self, raw: float) -> float:
        """Profile/Present Velocity register units -> ticks per second."""
        return raw * self.velocity_unit_rpm * self.ticks_per_rev / 60.0

    def acceleration_ticks_per_s2(self, raw: float) -> float:
        """Profile Acceleration register units -> ticks per second squared."""
        return raw * self.acceleration_unit_rev_per_min2 * self.ticks_per_rev / 3600.0


def _table_error(path: Path, key: str, message: str) -> ConfigError:
    return ConfigError(f"{path}: {key}: {message}")


def _bound(path: Path, key: str, raw: Any) -> Bound | None:
    if raw is None or isinstance(raw, str):
        return raw
    if isinstance(raw, int) and not isinstance(raw, bool):
        return raw
    raise _table_error(path, key, f"expected an integer or an item name, got {raw!r}")


_ITEM_FIELDS = {
    "name", "address", "size", "area", "access", "reset", "min", "max", "values", "signed",
    "unit",
}  # fmt: skip
_ARRAY_FIELDS = _ITEM_FIELDS | {"first", "count", "reset_step"}


def _parse_item(path: Path, key: str, raw: dict[str, Any]) -> Item:
    unknown = set(raw) - _ITEM_FIELDS
    if unknown:
        raise _table_error(path, key, f"unknown fields {sorted(unknown)}")
    try:
        name = str(raw["name"])
        address = int(raw["address"])
        size = int(raw["size"])
        area = Area(raw["area"])
        access = Access(raw["access"])
    except KeyError as exc:
        raise _table_error(path, key, f"missing field {exc.args[0]!r}") from None
    except ValueError as exc:
        raise _table_error(path, key, str(exc)) from None
    if size not in (1, 2, 4):
        raise _table_error(path, f"{key}.size", f"must be 1, 2 or 4, got {size}")
    values = raw.get("values")
    return Item(
        name=name,
        address=address,
        size=size,
        area=area,
        access=access,
        reset=_bound(path, f"{key}.reset", raw.get("reset")),
        min=_bound(path, f"{key}.min", raw.get("min")),
        max=_bound(path, f"{key}.max", raw.get("max")),
        values=tuple(int(v) for v in values) if values is not None else None,
        signed=bool(raw.get("signed", False)),
        unit=str(raw.get("unit", "")),
    )


def _expand_array(path: Path, key: str, raw: dict[str, Any]) -> list[Item]:
    unknown = set(raw) - _ARRAY_FIELDS
    if unknown:
        raise _table_error(path, key, f"unknown fields {sorted(unknown)}")
    first = int(raw.get("first", 1))
    count = int(raw["count"])
    step = int(raw.get("reset_step", 0))
    base = {k: v for k, v in raw.items() if k not in {"first", "count", "reset_step"}}
    items: list[Item] = []
    for i in range(count):
        one = dict(base)
        one["name"] = str(raw["name"]).format(n=first + i)
        one["address"] = int(raw["address"]) + i * int(raw["size"])
        if isinstance(raw.get("reset"), int):
            one["reset"] = int(raw["reset"]) + i * step
        items.append(_parse_item(path, f"{key}[{i}]", one))
    return items


def parse_control_table(path: Path) -> ControlTable:
    """Read and check one control-table TOML file."""
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read control table: {exc}") from None
    items: list[Item] = []
    for i, raw in enumerate(data.get("item", [])):
        items.append(_parse_item(path, f"item[{i}]", raw))
    for i, raw in enumerate(data.get("item_array", [])):
        items.extend(_expand_array(path, f"item_array[{i}]", raw))
    items.sort(key=lambda it: it.address)
    for a, b in itertools.pairwise(items):
        if b.address < a.end:
            raise _table_error(path, b.name, f"overlaps {a.name!r} (address {b.address})")
    names = [it.name for it in items]
    dupes = {n for n in names if names.count(n) > 1}
    if dupes:
        raise _table_error(path, "item", f"duplicate names {sorted(dupes)}")
    known = set(names)
    for it in items:
        for bound in (it.min, it.max, it.reset):
            if isinstance(bound, str) and bound.lstrip("-") not in known:
                raise _table_error(path, it.name, f"refers to unknown item {bound!r}")
    try:
        return ControlTable(
            model=str(data["model"]),
            model_number=int(data["model_number"]),
            firmware_version=int(data.get("firmware_version", 0)),
            ticks_per_rev=int(data.get("ticks_per_rev", 4096)),
            velocity_unit_rpm=float(data.get("velocity_unit_rpm", 0.229)),
            acceleration_unit_rev_per_min2=float(
                data.get("acceleration_unit_rev_per_min2", 214.577)
            ),
            nominal_supply_v=float(data.get("nominal_supply_v", 12.0)),
            items=tuple(items),
            source=path,
        )
    except KeyError as exc:
        raise _table_error(path, str(exc.args[0]), "missing") from None


def _table_files() -> list[Path]:
    return sorted(p for p in MOTOR_CONFIG_DIR.glob("*.toml") if p.name != "rig.toml")


@functools.cache
def _all_tables() -> tuple[ControlTable, ...]:
    return tuple(parse_control_table(p) for p in _table_files())


def known_models() -> list[str]:
    """Models with a shipped control table."""
    return [t.model for t in _all_tables()]


def load_control_table(model: str) -> ControlTable:
    """The control table of ``model`` (case-insensitive, e.g. "XL430-W250")."""
    for table in _all_tables():
        if table.model.lower() == model.lower():
            return table
    raise ConfigError(f"no control table for model {model!r}; known models: {known_models()}")


def table_for_model_number(model_number: int) -> ControlTable | None:
    """The control table whose Model Number is ``model_number`` (None when unknown)."""
    for table in _all_tables():
        if table.model_number == model_number:
            return table
    return None
