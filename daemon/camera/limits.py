"""The allowed values of every camera config key, as data
(``firmware_config/camera/limits.toml``, each range with its reason), and their check.

Shared by the camera config (:mod:`daemon.camera.config`) and the preset files
(:mod:`daemon.camera.preset`), which import it and not each other.
"""

from __future__ import annotations

import functools
import math
import tomllib
from dataclasses import dataclass
from typing import Any

from daemon.errors import ConfigError
from firmware_config import CONFIG_DIR

LIMITS_PATH = CONFIG_DIR / "camera" / "limits.toml"


class ConfigValueError(ConfigError):
    """A camera config value outside its allowed values (a :class:`ConfigError`)."""

    def __init__(self, message: str, *, key: str, value: Any, allowed: str) -> None:
        super().__init__(message)
        self.key = key  # "[table] key" as in the file
        self.value = value
        self.allowed = allowed  # "lo..hi", "one of ...", "finite"


@dataclass(frozen=True)
class Limit:
    """The allowed values of one config key (from limits.toml)."""

    key: str  # as written in the file: "[table] key"
    why: str
    low: float | None = None
    high: float | None = None
    values: tuple[Any, ...] = ()
    min_length: int | None = None
    max_length: int | None = None

    def describe(self) -> str:
        if self.values:
            return "one of " + ", ".join(str(v) for v in self.values)
        if self.min_length is not None:
            return f"{self.min_length}..{self.max_length} characters"
        return f"{self.low:g}..{self.high:g}"

    def check(self, value: Any) -> None:
        """Raise ConfigError naming the key and value unless ``value`` is allowed."""
        bad = ""
        if isinstance(value, float) and not math.isfinite(value):
            bad = "is not a finite number"
        elif self.values:
            if value not in self.values:
                bad = f"is not {self.describe()}"
        elif self.min_length is not None:
            if not isinstance(value, str) or not (
                    self.min_length <= len(value) <= (self.max_length or len(value))):
                bad = f"must be {self.describe()}"
        elif (self.low is not None and self.high is not None
              and not self.low <= value <= self.high):
            bad = f"is out of range {self.describe()}"
        if bad:
            raise ConfigValueError(f"{self.key} = {value!r} {bad} ({self.why})", key=self.key,
                                   value=value, allowed=self.describe())


@functools.cache
def limits() -> dict[str, dict[str, Limit]]:
    """limits.toml: table name ("" for the top level) -> key -> Limit."""
    data = tomllib.loads(LIMITS_PATH.read_text(encoding="utf-8"))
    out: dict[str, dict[str, Limit]] = {}

    def walk(table: dict[str, Any], name: str) -> None:
        for key, spec in table.items():
            if isinstance(spec, dict) and "why" in spec:
                where = f"[{name}] {key}" if name else key
                out.setdefault(name, {})[key] = Limit(
                    key=where, why=str(spec["why"]), low=spec.get("min"), high=spec.get("max"),
                    values=tuple(spec.get("values", ())), min_length=spec.get("min_length"),
                    max_length=spec.get("max_length"))
            elif isinstance(spec, dict):
                walk(spec, f"{name}.{key}" if name else key)
            else:  # pragma: no cover - a malformed shipped file
                raise ConfigError(f"{LIMITS_PATH}: [{name}] {key} has no 'why'")

    walk(data, "")
    return out
