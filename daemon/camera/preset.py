"""Camera presets (``firmware_config/camera/*.json``) and applying them to a D415.

Two file forms are accepted:

* a topo-nbv preset: ``{"format": "topo-nbv-camera-preset", "visual_preset": NAME,
  "options": {OPTION: VALUE}, "advanced_mode": {VIEWER_KEY: VALUE}}`` where NAME is a
  ``rs.rs400_visual_preset`` member (``high_accuracy``, ``default``, ...), OPTION an
  ``rs.option`` name and VIEWER_KEY a realsense-viewer advanced-mode key;
* a plain advanced-mode JSON as saved by realsense-viewer (all of it goes to
  ``rs400_advanced_mode.load_json``).
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from daemon.camera.errors import CameraSetupError
from daemon.camera.limits import limits
from daemon.errors import ConfigError

log = logging.getLogger(__name__)

PRESET_FORMAT = "topo-nbv-camera-preset"
VISUAL_PRESETS = ("custom", "default", "hand", "high_accuracy", "high_density",
                  "medium_density", "remove_ir_pattern")


@dataclass(frozen=True)
class CameraPreset:
    name: str
    visual_preset: str | None = None
    options: dict[str, float] = field(default_factory=dict)
    advanced_mode: dict[str, Any] = field(default_factory=dict)


def load_preset(path: Path) -> CameraPreset:
    """Parse and check a preset file (raises ConfigError naming the file and key)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise ConfigError(f"camera preset {path} does not exist") from exc
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(f"camera preset {path} is not readable JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"camera preset {path}: top level must be an object")
    if data.get("format") != PRESET_FORMAT:
        return CameraPreset(name=Path(path).stem, advanced_mode=data)
    known = {"format", "version", "name", "description", "visual_preset", "options",
             "advanced_mode"}
    unknown = set(data) - known
    if unknown:
        raise ConfigError(f"camera preset {path}: unknown key(s) {', '.join(sorted(unknown))}")
    visual = data.get("visual_preset")
    if visual is not None and visual not in VISUAL_PRESETS:
        raise ConfigError(f"camera preset {path}: visual_preset {visual!r} is not one of "
                          f"{', '.join(VISUAL_PRESETS)}")
    options = data.get("options", {})
    if not isinstance(options, dict) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in options.values()
    ):
        raise ConfigError(f"camera preset {path}: options must map option names to numbers")
    _check_options(path, options)
    advanced = data.get("advanced_mode", {})
    if not isinstance(advanced, dict):
        raise ConfigError(f"camera preset {path}: advanced_mode must be an object")
    return CameraPreset(name=str(data.get("name", Path(path).stem)), visual_preset=visual,
                        options={str(k): float(v) for k, v in options.items()},
                        advanced_mode=advanced)


def _check_options(path: Path, options: dict[str, float]) -> None:
    """Finite values, within the ranges of firmware_config/camera/limits.toml
    ([preset.options]) for the options listed there."""
    known = limits().get("preset.options", {})
    for name, value in options.items():
        limit = known.get(name)
        try:
            if limit is not None:
                limit.check(float(value))
            elif not math.isfinite(float(value)):
                raise ConfigError(f"[preset.options] {name} = {value!r} is not a finite number")
        except ConfigError as exc:
            message = str(exc).replace("[preset.options] ", "options.", 1)
            raise ConfigError(f"camera preset {path}: {message}") from None


def apply_preset(device: Any, preset: CameraPreset, wait_s: float) -> Any:
    """Write ``preset`` to a real D415 (``rs.device``) before streaming starts; return the
    device (a new handle if enabling advanced mode made the camera re-enumerate)."""
    import pyrealsense2 as rs

    sensor = device.first_depth_sensor()
    if preset.visual_preset is not None:
        value = getattr(rs.rs400_visual_preset, preset.visual_preset)
        _set_option(sensor, "visual_preset", float(int(value)))
    for name, value in preset.options.items():
        _set_option(sensor, name, value)
    if preset.advanced_mode:
        adv = rs.rs400_advanced_mode(device)
        if not adv.is_enabled():
            # Enabling advanced mode makes the camera re-enumerate; wait for it.
            log.info("enabling advanced mode on %s (the camera restarts)", _serial(device))
            adv.toggle_advanced_mode(True)
            device = _wait_for_serial(_serial(device), wait_s)
            adv = rs.rs400_advanced_mode(device)
        try:
            adv.load_json(json.dumps(preset.advanced_mode))
        except RuntimeError as exc:
            raise CameraSetupError(f"camera refused advanced-mode preset {preset.name!r}: "
                                   f"{exc}") from exc
    return device


def set_option(sensor: Any, name: str, value: float) -> None:
    """Set one ``rs.option`` by name with a clear error (used for the TOML's settings)."""
    _set_option(sensor, name, value)


def _set_option(sensor: Any, name: str, value: float) -> None:
    import pyrealsense2 as rs

    option = getattr(rs.option, name, None)
    if option is None:
        raise ConfigError(f"unknown RealSense option {name!r} in camera preset")
    if not sensor.supports(option):
        raise CameraSetupError(f"the depth sensor does not support option {name!r}")
    rng = sensor.get_option_range(option)
    if not rng.min <= value <= rng.max:
        raise CameraSetupError(f"option {name} = {value:g} outside the camera's range "
                               f"{rng.min:g}..{rng.max:g}")
    sensor.set_option(option, value)


def _serial(device: Any) -> str:
    import pyrealsense2 as rs

    return str(device.get_info(rs.camera_info.serial_number))


def _wait_for_serial(serial: str, wait_s: float) -> Any:
    import pyrealsense2 as rs

    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        for dev in rs.context().query_devices():
            if dev.get_info(rs.camera_info.serial_number) == serial:
                return dev
        time.sleep(0.25)
    raise CameraSetupError(f"camera {serial} did not come back within {wait_s:g} s after "
                           "enabling advanced mode")
