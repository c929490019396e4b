"""Camera configuration and presets: defaults, the shipped files, clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from daemon.camera.config import (
    DEFAULT_CONFIG_PATH,
    CameraConfig,
    SpatialConfig,
    load_camera_config,
)
from daemon.camera.preset import PRESET_FORMAT, load_preset
from daemon.errors import ConfigError
from recordings.rig import RigGeometry


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "cam.toml"
    path.write_text(text)
    return path


def test_shipped_config_defaults() -> None:
    cfg = load_camera_config()
    assert cfg.source_path == DEFAULT_CONFIG_PATH
    s = cfg.stream
    assert (s.width, s.height, s.fps, s.format) == (1280, 720, 30, "z16")
    assert cfg.device.depth_units_m == 0.001
    assert cfg.device.exposure_us is None  # auto exposure
    assert cfg.device.preset_file is not None and cfg.device.preset_file.name == (
        "high_accuracy.json")
    f = cfg.filters
    # geometry-changing stages are off by default
    assert not (f.decimation.enabled or f.spatial.enabled or f.hole_filling.enabled)
    assert cfg.crop_half_extent(RigGeometry().crop_half_extent_m) == 0.1
    assert cfg.capture.reconnect_budget >= 1 and cfg.capture.frame_timeout_ms > 0
    # the shipped file says what the dataclass defaults say
    assert cfg.stream == CameraConfig().stream
    assert cfg.filters == CameraConfig().filters
    assert cfg.sim == CameraConfig().sim
    assert cfg.capture == CameraConfig().capture


def test_crop_from_the_file_wins_over_the_rig(tmp_path: Path) -> None:
    cfg = load_camera_config(_write(tmp_path, "[crop]\nhalf_extent_m = 0.07\n"))
    assert cfg.crop_half_extent(0.1) == 0.07
    assert load_camera_config(_write(tmp_path, "")).crop_half_extent(0.1) == 0.1


def test_partial_file_keeps_defaults(tmp_path: Path) -> None:
    cfg = load_camera_config(_write(tmp_path, "[filters.temporal]\nenabled = true\n"
                                              "[capture]\nframes_per_capture = 4\n"))
    assert cfg.filters.temporal.enabled and cfg.filters.temporal.smooth_alpha == 0.4
    assert cfg.capture.frames_per_capture == 4
    assert cfg.stream.width == 1280
    assert cfg.device.preset_file is None  # no preset unless asked for


@pytest.mark.parametrize(("text", "match"), [
    ("[stream]\nwidht = 1280\n", r"unknown key\(s\) in \[stream\]: widht"),
    ("[filters.spatial]\nsmooth_alpha = 2.0\n", r"\[filters.spatial\] smooth_alpha = 2.0 is "
                                                r"out of range 0.25..1"),
    ("[stream]\nwidth = \"big\"\n", r"\[stream\] width must be an integer"),
    ("[stream]\nformat = \"rgb8\"\n", "not one of z16"),
    ("[capture]\nframe_timeout_ms = 1.5\n", "must be an integer"),
    ("[filters]\ndisparity_domain = 1\n", "must be true or false"),
    ("[crop]\nhalf_extent_m = 5.0\n", "crop_half_extent_m = 5.0 is out of range"),
    ("[crop]\ncentre = 1\n", r"unknown key\(s\) in \[crop\]"),
    ("[device]\npreset_file = \"missing.json\"\n", "preset_file .*missing.json does not exist"),
    ("[sim.noise]\ngrazing_start_deg = 80.0\ngrazing_end_deg = 70.0\n", "below"),
    ("not toml at all [", "not valid TOML"),
])
def test_bad_values_name_file_table_key_and_range(tmp_path: Path, text: str,
                                                  match: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=match) as info:
        load_camera_config(path)
    assert str(path) in str(info.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_camera_config(tmp_path / "none.toml")


def test_dataclass_ranges_apply_in_code_too() -> None:
    with pytest.raises(ConfigError, match="magnitude = 9"):
        SpatialConfig(magnitude=9)


def test_preset_relative_to_the_toml(tmp_path: Path) -> None:
    (tmp_path / "p.json").write_text(json.dumps({"param-depthclampmax": "1500"}))
    cfg = load_camera_config(_write(tmp_path, "[device]\npreset_file = \"p.json\"\n"))
    assert cfg.device.preset_file == (tmp_path / "p.json").resolve()
    preset = load_preset(cfg.device.preset_file)
    # a plain realsense-viewer advanced-mode file goes to rs400_advanced_mode as is
    assert preset.visual_preset is None
    assert preset.advanced_mode == {"param-depthclampmax": "1500"}


def test_shipped_high_accuracy_preset() -> None:
    cfg = load_camera_config()
    assert cfg.device.preset_file is not None
    preset = load_preset(cfg.device.preset_file)
    assert preset.name == "High Accuracy"
    assert preset.visual_preset == "high_accuracy"
    assert preset.options == {"emitter_enabled": 1.0}
    import pyrealsense2 as rs

    assert hasattr(rs.rs400_visual_preset, preset.visual_preset)
    assert all(hasattr(rs.option, name) for name in preset.options)


@pytest.mark.parametrize(("data", "match"), [
    ({"format": PRESET_FORMAT, "visual_preset": "ultra"}, "visual_preset 'ultra'"),
    ({"format": PRESET_FORMAT, "options": {"laser_power": "high"}}, "numbers"),
    ({"format": PRESET_FORMAT, "colour": 1}, "unknown key"),
    ([1, 2], "must be an object"),
])
def test_bad_presets(tmp_path: Path, data: object, match: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match=match):
        load_preset(path)
