"""Typed camera configuration, loaded from ``firmware_config/camera/d415.toml``.

One file configures both the real D415 and the simulated one, because both feed the
same post-processing and cropping code (:mod:`daemon.camera.processing`). Every key is
checked: an unknown key, a wrong type or an out-of-range value raises
:class:`daemon.errors.ConfigError` naming the file, the table, the key and the range.
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from daemon.errors import ConfigError
from firmware_config import CONFIG_DIR

DEFAULT_CONFIG_PATH = CONFIG_DIR / "camera" / "d415.toml"

Range = tuple[float, float]


class _Checked:
    """Mixin: validate numeric fields against ``_RANGES`` after construction."""

    _RANGES: ClassVar[dict[str, Range]] = {}
    _CHOICES: ClassVar[dict[str, tuple[str, ...]]] = {}

    def __post_init__(self) -> None:
        for name, (lo, hi) in self._RANGES.items():
            value = getattr(self, name)
            if value is not None and not lo <= value <= hi:
                raise ConfigError(f"{name} = {value!r} is out of range {lo:g}..{hi:g}")
        for name, choices in self._CHOICES.items():
            value = getattr(self, name)
            if value not in choices:
                raise ConfigError(f"{name} = {value!r} is not one of {', '.join(choices)}")


@dataclass(frozen=True)
class StreamConfig(_Checked):
    """The depth stream requested from the camera (1280x720 is the D415's optimum)."""

    width: int = 1280
    height: int = 720
    fps: int = 30
    format: str = "z16"
    _RANGES: ClassVar[dict[str, Range]] = {"width": (64, 1920), "height": (48, 1080),
                                           "fps": (1, 90)}
    _CHOICES: ClassVar[dict[str, tuple[str, ...]]] = {"format": ("z16",)}


@dataclass(frozen=True)
class DeviceConfig(_Checked):
    """Sensor settings written at connect (real camera only; a playback file is read-only).

    ``preset_file`` is either a topo-nbv preset (a firmware visual preset plus options and
    advanced-mode parameters) or a plain advanced-mode JSON as saved by realsense-viewer.
    Settings given here are applied after the preset and win over it.
    """

    preset_file: Path | None = None
    depth_units_m: float = 0.001
    exposure_us: int | None = None  # None: auto exposure
    laser_power_mw: float | None = None  # None: as the preset leaves it
    emitter_enabled: bool = True
    _RANGES: ClassVar[dict[str, Range]] = {"depth_units_m": (1e-6, 0.01),
                                           "exposure_us": (1, 200000),
                                           "laser_power_mw": (0, 360)}


@dataclass(frozen=True)
class CaptureConfig(_Checked):
    """Frame handling and the robustness budget of one capture.

    ``settle_frames`` frames are dropped at each capture so that the frame used was
    exposed after the move ended (the pipeline queues frames taken while moving);
    ``frames_per_capture`` frames then go through the filter chain (useful with the
    temporal filter, whose state is reset for every capture). A wait longer than
    ``frame_timeout_ms`` is retried ``frame_retries`` times; then the camera is
    reconnected (``hardware_reset`` if it is still on the bus), at most
    ``reconnect_budget`` times per capture, each waiting up to ``reconnect_wait_s``
    for the device to come back.
    """

    warmup_frames: int = 30
    settle_frames: int = 2
    frames_per_capture: int = 1
    frame_timeout_ms: int = 1500
    frame_retries: int = 3
    reconnect_budget: int = 2
    reconnect_wait_s: float = 10.0
    _RANGES: ClassVar[dict[str, Range]] = {
        "warmup_frames": (0, 1000), "settle_frames": (0, 100), "frames_per_capture": (1, 30),
        "frame_timeout_ms": (10, 60000), "frame_retries": (0, 100),
        "reconnect_budget": (0, 100), "reconnect_wait_s": (0, 600),
    }


@dataclass(frozen=True)
class DecimationConfig(_Checked):
    """librealsense decimation filter (changes the resolution: off by default)."""

    enabled: bool = False
    magnitude: int = 2
    _RANGES: ClassVar[dict[str, Range]] = {"magnitude": (2, 8)}


@dataclass(frozen=True)
class SpatialConfig(_Checked):
    """Edge-preserving spatial filter (smooths geometry: off by default)."""

    enabled: bool = False
    magnitude: int = 2
    smooth_alpha: float = 0.5
    smooth_delta: float = 20.0
    holes_fill: int = 0
    _RANGES: ClassVar[dict[str, Range]] = {"magnitude": (1, 5), "smooth_alpha": (0.25, 1.0),
                                           "smooth_delta": (1, 50), "holes_fill": (0, 5)}


@dataclass(frozen=True)
class TemporalConfig(_Checked):
    """Temporal filter over the ``frames_per_capture`` frames of one capture, at rest."""

    enabled: bool = False
    smooth_alpha: float = 0.4
    smooth_delta: float = 20.0
    persistence: int = 3
    _RANGES: ClassVar[dict[str, Range]] = {"smooth_alpha": (0.0, 1.0),
                                           "smooth_delta": (1, 100), "persistence": (0, 8)}


@dataclass(frozen=True)
class HoleFillingConfig(_Checked):
    """Hole filling (invents depth: off by default). mode 0 left, 1 farthest, 2 nearest."""

    enabled: bool = False
    mode: int = 1
    _RANGES: ClassVar[dict[str, Range]] = {"mode": (0, 2)}


@dataclass(frozen=True)
class FilterChainConfig(_Checked):
    """Post-processing in librealsense's recommended order: decimation,
    depth-to-disparity, spatial, temporal, disparity-to-depth, hole filling. The
    disparity transforms are used only when ``disparity_domain`` is set and the
    spatial or temporal filter is on."""

    decimation: DecimationConfig = field(default_factory=DecimationConfig)
    spatial: SpatialConfig = field(default_factory=SpatialConfig)
    temporal: TemporalConfig = field(default_factory=TemporalConfig)
    hole_filling: HoleFillingConfig = field(default_factory=HoleFillingConfig)
    disparity_domain: bool = True


@dataclass(frozen=True)
class NoiseConfig(_Checked):
    """D415 noise model of the simulated camera (see :mod:`daemon.sim.d415_noise`)."""

    enabled: bool = True
    baseline_m: float = 0.055
    subpixel_px: float = 0.08
    max_disparity_px: float = 126.0
    stereo_shadow: bool = True
    shadow_tolerance_px: float = 0.5
    grazing_start_deg: float = 75.0
    grazing_end_deg: float = 85.0
    dropout_fraction: float = 0.002
    flying_pixel_fraction: float = 0.05
    flying_edge_threshold_m: float = 0.02
    _RANGES: ClassVar[dict[str, Range]] = {
        "baseline_m": (0.001, 1.0), "subpixel_px": (0.0, 5.0), "max_disparity_px": (1, 1024),
        "shadow_tolerance_px": (0, 10), "grazing_start_deg": (0, 90),
        "grazing_end_deg": (0, 90), "dropout_fraction": (0, 1),
        "flying_pixel_fraction": (0, 1), "flying_edge_threshold_m": (0.0005, 1.0),
    }

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.grazing_end_deg < self.grazing_start_deg:
            raise ConfigError(
                f"grazing_end_deg = {self.grazing_end_deg} is below grazing_start_deg = "
                f"{self.grazing_start_deg}"
            )


@dataclass(frozen=True)
class PoseErrorConfig(_Checked):
    """Random pose error per capture (the manipulator bending), per axis, 1 sigma."""

    rotation_std_deg: float = 0.3
    translation_std_m: float = 0.0005
    _RANGES: ClassVar[dict[str, Range]] = {"rotation_std_deg": (0, 10),
                                           "translation_std_m": (0, 0.01)}


@dataclass(frozen=True)
class SimConfig(_Checked):
    """The simulated D415: nominal intrinsics (given for ``nominal_width`` x
    ``nominal_height`` and scaled to the stream size), noise, pose error, scene."""

    fx: float = 920.0
    fy: float = 920.0
    ppx: float = 639.5
    ppy: float = 359.5
    nominal_width: int = 1280
    nominal_height: int = 720
    serial: str = "SIM-D415-0001"
    rig_occluders: bool = True
    background: bool = True
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    pose_error: PoseErrorConfig = field(default_factory=PoseErrorConfig)
    _RANGES: ClassVar[dict[str, Range]] = {"fx": (10, 10000), "fy": (10, 10000),
                                           "nominal_width": (64, 1920),
                                           "nominal_height": (48, 1080)}


@dataclass(frozen=True)
class CameraConfig(_Checked):
    """Everything the camera drivers need. ``crop_half_extent_m`` None: the rig's value."""

    stream: StreamConfig = field(default_factory=StreamConfig)
    device: DeviceConfig = field(default_factory=DeviceConfig)
    capture: CaptureConfig = field(default_factory=CaptureConfig)
    filters: FilterChainConfig = field(default_factory=FilterChainConfig)
    crop_half_extent_m: float | None = None
    sim: SimConfig = field(default_factory=SimConfig)
    source_path: Path | None = None
    _RANGES: ClassVar[dict[str, Range]] = {"crop_half_extent_m": (0.005, 2.0)}

    def crop_half_extent(self, rig_half_extent_m: float) -> float:
        """The crop half-extent in metres: this config's, else the rig's."""
        if self.crop_half_extent_m is None:
            return rig_half_extent_m
        return self.crop_half_extent_m


# ----------------------------------------------------------------------------- loading


def load_camera_config(path: Path | None = None) -> CameraConfig:
    """Load and validate a camera TOML (default: the shipped ``camera/d415.toml``)."""
    path = Path(path) if path is not None else DEFAULT_CONFIG_PATH
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise ConfigError(f"camera config {path} does not exist") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read camera config {path}: {exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
    crop = data.pop("crop", {})
    if not isinstance(crop, dict):
        raise ConfigError(f"{path}: [crop] must be a table")
    unknown = set(crop) - {"half_extent_m"}
    if unknown:
        raise ConfigError(f"{path}: unknown key(s) in [crop]: {', '.join(sorted(unknown))}; "
                          "known: half_extent_m")
    if "half_extent_m" in crop:
        data["crop_half_extent_m"] = crop["half_extent_m"]
    cfg = _build(CameraConfig, data, path, "")
    if cfg.device.preset_file is not None and not cfg.device.preset_file.is_absolute():
        preset = (path.parent / cfg.device.preset_file).resolve()
        cfg = dataclasses.replace(cfg, device=dataclasses.replace(cfg.device, preset_file=preset))
    if cfg.device.preset_file is not None and not cfg.device.preset_file.exists():
        raise ConfigError(f"{path}: [device] preset_file {cfg.device.preset_file} does not exist")
    return dataclasses.replace(cfg, source_path=path)


_T = typing.TypeVar("_T")


def _build(cls: type[_T], data: Any, path: Path, table: str) -> _T:
    where = f"[{table}]" if table else "top level"
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: {where} must be a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)  # type: ignore[arg-type]
              if f.name != "source_path" and not f.name.startswith("_")}
    unknown = set(data) - set(fields)
    if unknown:
        raise ConfigError(
            f"{path}: unknown key(s) in {where}: {', '.join(sorted(unknown))}; "
            f"known: {', '.join(sorted(fields))}"
        )
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        kwargs[name] = _convert(hints[name], value, path, table, name)
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {where} {exc}") from exc


def _convert(hint: Any, value: Any, path: Path, table: str, name: str) -> Any:
    where = f"[{table}] {name}" if table else name
    args = typing.get_args(hint)
    if typing.get_origin(hint) in (types.UnionType, typing.Union):
        inner = [a for a in args if a is not type(None)]
        hint = inner[0]
    if dataclasses.is_dataclass(hint):
        return _build(hint, value, path, f"{table}.{name}" if table else name)  # type: ignore[arg-type]
    if hint is Path:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: {where} must be a string path, got {value!r}")
        return Path(value) if value else None
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: {where} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: {where} must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{path}: {where} must be a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: {where} must be a string, got {value!r}")
        return value
    raise ConfigError(f"{path}: {where}: unsupported type {hint!r}")  # pragma: no cover
