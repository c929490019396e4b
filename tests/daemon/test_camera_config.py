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
    ("[crop]\nhalf_extent_m = 5.0\n", r"\[crop\] half_extent_m = 5.0 is out of range"),
    ("[crop]\ncentre = 1\n", r"unknown key\(s\) in \[crop\]"),
    ("[device]\npreset_file = \"missing.json\"\n", "preset_file .*missing.json does not exist"),
    ("[sim.noise]\ngrazing_start_deg = 80.0\ngrazing_end_deg = 70.0\n", "not above"),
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


# ------------------------------------------------------------------ blinding configs (19.7)
BLINDING = [
    # key and value in the message; the reason it is refused
    ("[device]\ndepth_units_m = 1e-6\n", r"\[device\] depth_units_m = 1e-06 is out of range"),
    ("[device]\ndepth_units_m = 1e-5\n", r"\[device\] depth_units_m = 1e-05: the deepest z16 "
                                         r"value .* nearer than the far side of the crop box"),
    ("[device]\ndepth_units_m = 0.01\n", r"depth_units_m = 0.01 is out of range"),
    ("[device]\ndepth_units_m = nan\n", r"\[device\] depth_units_m = nan is not a finite"),
    ("[device]\nexposure_us = 1\n", r"\[device\] exposure_us = 1 is out of range"),
    ("[device]\nexposure_us = 100000\n", r"exposure_us = 100000: longer than one frame"),
    ("[crop]\nhalf_extent_m = 0.005\n", r"\[crop\] half_extent_m = 0.005 is out of range"),
    ("[crop]\nhalf_extent_m = inf\n", r"\[crop\] half_extent_m = inf is not a finite"),
    ("[sim]\nppx = 1e9\n", r"\[sim\] ppx = 1000000000.0 is out of range"),
    ("[sim]\nppx = nan\n", r"\[sim\] ppx = nan is not a finite number"),
    ("[sim]\nppy = -inf\n", r"\[sim\] ppy = -inf is not a finite number"),
    ("[sim]\nppx = 1500.0\n", r"\[sim\] ppx = 1500.0: outside the nominal image"),
    ("[sim]\nppx = 1279.0\nfx = 9000.0\n", r"object centre projects to pixel .* outside"),
    ("[sim]\nfx = 1.0\n", r"\[sim\] fx = 1.0 is out of range"),
    ("[sim]\nserial = \"\"\n", r"\[sim\] serial = '' must be 1..64 characters"),
    ("[sim.noise]\nmax_disparity_px = 16.0\nbaseline_m = 0.2\n",
     r"nearest depth the stereo model measures is 11.50 m"),
    ("[sim.noise]\ndropout_fraction = 1.0\n", r"dropout_fraction = 1.0 is out of range 0..0.5"),
    ("[sim.noise]\ngrazing_start_deg = 0.0\n", r"grazing_start_deg = 0.0 is out of range"),
    ("[sim.noise]\nbaseline_m = nan\n", r"baseline_m = nan is not a finite"),
    ("[capture]\nframe_timeout_ms = 20\n", r"\[capture\] frame_timeout_ms = 20: shorter than "
                                           r"one frame period at 30 fps"),
    ("[stream]\nfps = 1\n", r"\[stream\] fps = 1 is not one of 6, 15, 30, 60, 90"),
    ("[sim.pose_error]\nrotation_std_deg = 45.0\n", r"rotation_std_deg = 45.0 is out of range"),
]


@pytest.mark.parametrize(("text", "match"), BLINDING)
def test_configs_that_blind_the_camera_are_refused_at_load(tmp_path: Path, text: str,
                                                           match: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=match) as info:
        load_camera_config(path)
    assert str(info.value).startswith(f"{path}: ")  # names the file first


def test_every_field_of_every_table_has_a_range() -> None:
    """limits.toml covers every plain field, and has no key the config does not know."""
    import dataclasses

    from daemon.camera import config as cc

    checked = [c for c in vars(cc).values()
               if isinstance(c, type) and issubclass(c, cc._Checked) and c is not cc._Checked]
    known: set[tuple[str, str]] = set()
    for cls in checked:
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            hint = str(f.type)
            if f.name == "source_path" or "Config" in hint or hint in ("bool", "Path | None"):
                continue
            limit = cls.limit_for(f.name)
            assert limit is not None, f"{cls.__name__}.{f.name} has no range"
            known.add(tuple(cls._KEYS.get(f.name, (cls._TABLE, f.name))))  # type: ignore[arg-type]
    listed = {(t, k) for t, keys in cc.limits().items() for k in keys
              if t != "preset.options"}  # options of preset files, not config fields
    assert listed == known


def test_visibility_follows_the_rig_geometry(tmp_path: Path) -> None:
    from daemon.camera.config import check_visibility

    cfg = load_camera_config(_write(tmp_path, "[device]\ndepth_units_m = 1.2e-5\n"))
    assert cfg.device.depth_units_m == 1.2e-5  # 0.79 m reaches the reference rig's box
    far = RigGeometry(camera_to_rig_translation_m=(0.011, 0.0, 0.9))
    with pytest.raises(ConfigError, match=r"depth_units_m = 1\.2e-05"):
        check_visibility(cfg, far)
    with pytest.raises(ConfigError, match=r"depth_units_m = 1\.2e-05"):
        load_camera_config(cfg.source_path, far)


@pytest.mark.parametrize(("options", "match"), [
    ('{"exposure": 1}', r"options\.exposure = 1\.0 is out of range 20\.\.165000"),
    ('{"laser_power": 1e9}', r"options\.laser_power = 1000000000\.0 is out of range"),
    ('{"gain": NaN}', r"options\.gain = nan is not a finite number"),
    ('{"some_other_option": Infinity}', r"some_other_option = inf is not a finite number"),
])
def test_preset_options_are_checked_when_the_config_is_loaded(
        tmp_path: Path, options: str, match: str) -> None:
    preset = tmp_path / "p.json"
    preset.write_text(f'{{"format": "{PRESET_FORMAT}", "options": {options}}}')
    with pytest.raises(ConfigError, match=match):
        load_preset(preset)
    cam = _write(tmp_path, '[device]\npreset_file = "p.json"\n')
    with pytest.raises(ConfigError, match=match) as info:
        load_camera_config(cam)  # at load, not at the first connect of the real camera
    assert str(cam) in str(info.value) and str(preset) in str(info.value)


def test_range_errors_carry_the_key_value_and_range(tmp_path: Path) -> None:
    from daemon.camera.config import ConfigValueError

    with pytest.raises(ConfigValueError) as info:
        load_camera_config(_write(tmp_path, "[sim]\nppx = 1e9\n"))
    assert (info.value.key, info.value.value, info.value.allowed) == ("[sim] ppx", 1e9,
                                                                      "0..1919")
    with pytest.raises(ConfigValueError) as info:
        SpatialConfig(magnitude=9)
    assert info.value.key == "[filters.spatial] magnitude" and info.value.allowed == "1..5"
