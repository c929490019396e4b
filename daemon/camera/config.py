"""Typed camera configuration, loaded from ``firmware_config/camera/d415.toml``.

One file configures both the real D415 and the simulated one, because both feed the
same post-processing and cropping code (:mod:`daemon.camera.processing`). Every key is
checked: an unknown key, a wrong type, a non-finite number or a value outside its range
raises :class:`daemon.errors.ConfigError` naming the file, the table, the key, the value
and the range. The ranges are data (``firmware_config/camera/limits.toml``, each with its
reason); every field of every table has one. On top of the ranges,
:func:`check_visibility` refuses combinations that would blind the camera (every capture
empty): a depth unit whose deepest value is nearer than the crop box, a crop box the
simulated camera cannot see (principal point, focal length, nearest stereo depth), a
frame timeout shorter than one frame period, an exposure longer than one.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from daemon.camera.limits import LIMITS_PATH, ConfigValueError, Limit, limits
from daemon.errors import ConfigError
from firmware_config import CONFIG_DIR
from recordings.rig import RigGeometry

DEFAULT_CONFIG_PATH = CONFIG_DIR / "camera" / "d415.toml"
Z16_MAX = 65535  # the deepest z16 value
SQRT3 = math.sqrt(3.0)


class _Checked:
    """Mixin: validate every plain field against limits.toml after construction.

    ``_TABLE`` names the dataclass's table in the config file; ``_KEYS`` maps a field to
    its key when they differ (``crop_half_extent_m`` is ``[crop] half_extent_m``). Nested
    tables, booleans and paths are checked by type when the file is read.
    """

    _TABLE: ClassVar[str] = ""
    _KEYS: ClassVar[dict[str, tuple[str, str]]] = {}

    @classmethod
    def limit_for(cls, name: str) -> Limit | None:
        table, key = cls._KEYS.get(name, (cls._TABLE, name))
        return limits().get(table, {}).get(key)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if value is None or isinstance(value, bool | Path | _Checked):
                continue
            limit = self.limit_for(f.name)
            if limit is None:
                if f.name == "source_path":
                    continue
                raise ConfigError(f"{LIMITS_PATH} has no range for {self._TABLE}.{f.name}")
            limit.check(value)


@dataclass(frozen=True)
class StreamConfig(_Checked):
    """The depth stream requested from the camera (1280x720 is the D415's optimum)."""

    width: int = 1280
    height: int = 720
    fps: int = 30
    format: str = "z16"
    _TABLE: ClassVar[str] = "stream"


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
    _TABLE: ClassVar[str] = "device"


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
    _TABLE: ClassVar[str] = "capture"


@dataclass(frozen=True)
class DecimationConfig(_Checked):
    """librealsense decimation filter (changes the resolution: off by default)."""

    enabled: bool = False
    magnitude: int = 2
    _TABLE: ClassVar[str] = "filters.decimation"


@dataclass(frozen=True)
class SpatialConfig(_Checked):
    """Edge-preserving spatial filter (smooths geometry: off by default)."""

    enabled: bool = False
    magnitude: int = 2
    smooth_alpha: float = 0.5
    smooth_delta: float = 20.0
    holes_fill: int = 0
    _TABLE: ClassVar[str] = "filters.spatial"


@dataclass(frozen=True)
class TemporalConfig(_Checked):
    """Temporal filter over the ``frames_per_capture`` frames of one capture, at rest."""

    enabled: bool = False
    smooth_alpha: float = 0.4
    smooth_delta: float = 20.0
    persistence: int = 3
    _TABLE: ClassVar[str] = "filters.temporal"


@dataclass(frozen=True)
class HoleFillingConfig(_Checked):
    """Hole filling (invents depth: off by default). mode 0 left, 1 farthest, 2 nearest."""

    enabled: bool = False
    mode: int = 1
    _TABLE: ClassVar[str] = "filters.hole_filling"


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
    _TABLE: ClassVar[str] = "sim.noise"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.grazing_end_deg <= self.grazing_start_deg:
            raise ConfigError(
                f"[sim.noise] grazing_end_deg = {self.grazing_end_deg} is not above "
                f"grazing_start_deg = {self.grazing_start_deg}"
            )


@dataclass(frozen=True)
class PoseErrorConfig(_Checked):
    """Random pose error per capture (the manipulator bending), per axis, 1 sigma."""

    rotation_std_deg: float = 0.3
    translation_std_m: float = 0.0005
    _TABLE: ClassVar[str] = "sim.pose_error"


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
    _TABLE: ClassVar[str] = "sim"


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
    _TABLE: ClassVar[str] = ""
    _KEYS: ClassVar[dict[str, tuple[str, str]]] = {
        "crop_half_extent_m": ("crop", "half_extent_m")}

    def crop_half_extent(self, rig_half_extent_m: float) -> float:
        """The crop half-extent in metres: this config's, else the rig's."""
        if self.crop_half_extent_m is None:
            return rig_half_extent_m
        return self.crop_half_extent_m


# ----------------------------------------------------------------------------- loading


def check_visibility(cfg: CameraConfig, geometry: RigGeometry | None = None) -> None:
    """Refuse settings that would blind the camera at the rig's geometry (``geometry``:
    the default rig): every capture would be recorded with no points. Raises ConfigError
    naming the key and value and what they contradict (run by :func:`load_camera_config`)."""
    geometry = geometry or RigGeometry()
    src = f"{cfg.source_path}: " if cfg.source_path is not None else ""
    half = cfg.crop_half_extent(geometry.crop_half_extent_m)
    cx, cy, cz = (float(v) for v in geometry.object_centre_camera_m())
    far_m = cz + half
    units = cfg.device.depth_units_m
    if Z16_MAX * units < far_m:
        raise ConfigError(
            f"{src}[device] depth_units_m = {units!r}: the deepest z16 value ({Z16_MAX} units) "
            f"is {Z16_MAX * units:.3f} m, nearer than the far side of the crop box "
            f"({far_m:.3f} m from the camera): every capture would be empty; use at least "
            f"{far_m / Z16_MAX:.3g}")
    fps = cfg.stream.fps
    period_ms = 1000.0 / fps
    if cfg.capture.frame_timeout_ms < period_ms:
        raise ConfigError(
            f"{src}[capture] frame_timeout_ms = {cfg.capture.frame_timeout_ms}: shorter than "
            f"one frame period at {fps} fps ({period_ms:.1f} ms): every wait would time out")
    exposure = cfg.device.exposure_us
    if exposure is not None and exposure > 1e6 / fps:
        raise ConfigError(
            f"{src}[device] exposure_us = {exposure}: longer than one frame period at {fps} "
            f"fps ({1e6 / fps:.0f} us)")
    sim = cfg.sim
    for key, value, size in (("ppx", sim.ppx, sim.nominal_width),
                             ("ppy", sim.ppy, sim.nominal_height)):
        if value > size - 1:
            raise ConfigError(f"{src}[sim] {key} = {value!r}: outside the nominal image "
                              f"(0..{size - 1} pixels)")
    st = cfg.stream
    kx, ky = st.width / sim.nominal_width, st.height / sim.nominal_height
    fx, fy = sim.fx * kx, sim.fy * ky
    u = (sim.ppx + 0.5) * kx - 0.5 + fx * cx / cz
    v = (sim.ppy + 0.5) * ky - 0.5 + fy * cy / cz
    if not (0 <= u <= st.width - 1 and 0 <= v <= st.height - 1):
        raise ConfigError(
            f"{src}[sim] ppx = {sim.ppx!r}, ppy = {sim.ppy!r}: the object centre projects to "
            f"pixel ({u:.0f}, {v:.0f}), outside the {st.width}x{st.height} image: the "
            "simulated camera would not see the object")
    box_px = 2.0 * half * min(fx, fy) / cz
    if box_px < 4.0:
        raise ConfigError(
            f"{src}[sim] fx = {sim.fx!r}, fy = {sim.fy!r}: the crop box spans {box_px:.1f} "
            "pixels of the image: the simulated camera would see nothing of the object")
    noise = sim.noise
    if noise.enabled:
        nearest_m = fx * noise.baseline_m / noise.max_disparity_px
        if nearest_m >= far_m:
            raise ConfigError(
                f"{src}[sim.noise] max_disparity_px = {noise.max_disparity_px!r}, baseline_m = "
                f"{noise.baseline_m!r}: the nearest depth the stereo model measures is "
                f"{nearest_m:.2f} m, beyond the crop box ({far_m:.2f} m): every pixel would "
                "drop out")


def load_camera_config(path: Path | None = None,
                       geometry: RigGeometry | None = None) -> CameraConfig:
    """Load and validate a camera TOML (default: the shipped ``camera/d415.toml``),
    including :func:`check_visibility` at ``geometry`` (default: the reference rig)."""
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
    if cfg.device.preset_file is not None:
        from daemon.camera.preset import load_preset

        try:
            load_preset(cfg.device.preset_file)  # checked now, not at the first connect
        except ConfigError as exc:
            raise ConfigError(f"{path}: [device] preset_file: {exc}") from None
    cfg = dataclasses.replace(cfg, source_path=path)
    check_visibility(cfg, geometry)
    return cfg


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
    except ConfigValueError as exc:  # the message names the table and key
        raise ConfigValueError(f"{path}: {exc}", key=exc.key, value=exc.value,
                               allowed=exc.allowed) from exc
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc


def _convert(hint: Any, value: Any, path: Path, table: str, name: str) -> Any:
    where = f"[{table}] {name}" if table else name
    if not table and name == "crop_half_extent_m":
        where = "[crop] half_extent_m"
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
        if not math.isfinite(value):
            raise ConfigError(f"{path}: {where} = {value!r} is not a finite number")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: {where} must be a string, got {value!r}")
        return value
    raise ConfigError(f"{path}: {where}: unsupported type {hint!r}")  # pragma: no cover
