"""Motor settings and control tables as data: the shipped files and the validation."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from daemon.errors import ConfigError
from daemon.motors.config import DEFAULT_RIG_CONFIG, load_rig_config
from daemon.motors.control_table import (
    Area,
    known_models,
    load_control_table,
    parse_control_table,
    table_for_model_number,
)
from daemon.motors.hardware_status import HardwareFault, decode_hardware_status
from firmware_config import CONFIG_DIR

RIG_TEXT = DEFAULT_RIG_CONFIG.read_text(encoding="utf-8")


def write_rig(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "rig.toml"
    path.write_text(text, encoding="utf-8")
    return path


def edited(old: str, new: str, count: int = 1) -> str:
    assert RIG_TEXT.count(old) >= count, old
    return RIG_TEXT.replace(old, new, count)


def test_shipped_rig_config_matches_reference_rig() -> None:
    cfg = load_rig_config()
    assert cfg.port == "/dev/ttyUSB0"
    assert cfg.baud_rate == 57600
    assert (cfg.yaw.motor_id, cfg.pitch.motor_id) == (2, 1)
    assert cfg.yaw.model == cfg.pitch.model == "XL430-W250"
    assert (cfg.yaw.min_position_ticks, cfg.yaw.max_position_ticks) == (0, 4095)
    assert (cfg.pitch.min_position_ticks, cfg.pitch.max_position_ticks) == (1024, 3072)
    for motor in cfg.motors:
        assert motor.value("Operating Mode") == 3
        assert motor.value("Drive Mode") == 0
        assert motor.value("Homing Offset") == 0
        assert motor.value("Profile Velocity") == 25
        assert motor.value("Profile Acceleration") == 25
    assert cfg.move_tolerance_ticks == 20
    assert cfg.move_timeout_s == 12.0
    assert cfg.comm_retries >= 1


@pytest.mark.parametrize("model", ["XL430-W250", "XM430-W350"])
def test_control_table_addresses_match_the_x_series(model: str) -> None:
    table = load_control_table(model)
    expected = {
        "Operating Mode": (11, 1), "Max Position Limit": (48, 4), "Min Position Limit": (52, 4),
        "Torque Enable": (64, 1), "Hardware Error Status": (70, 1),
        "Profile Acceleration": (108, 4), "Profile Velocity": (112, 4),
        "Goal Position": (116, 4), "Moving": (122, 1), "Moving Status": (123, 1),
        "Present Position": (132, 4), "Present Temperature": (146, 1),
    }  # fmt: skip
    for name, (address, size) in expected.items():
        item = table.item(name)
        assert (item.address, item.size) == (address, size), name
    # EEPROM is everything below Torque Enable, RAM from there on.
    for item in table:
        assert (item.area is Area.EEPROM) == (item.address < 64), item.name
    assert table.item("Indirect Data 56").address == 661
    assert table_for_model_number(table.model_number) == table


def test_models_differ_where_the_hardware_does() -> None:
    xl, xm = load_control_table("xl430-w250"), load_control_table("XM430-W350")
    assert (xl.model_number, xm.model_number) == (1060, 1020)
    assert xl.has("Present Load") and not xl.has("Present Current")
    assert xm.has("Current Limit") and xm.has("Goal Current") and not xl.has("Current Limit")
    assert set(known_models()) >= {"XL430-W250", "XM430-W350"}


def test_item_encoding_round_trips_signed_values() -> None:
    table = load_control_table("XL430-W250")
    offset = table.item("homing_offset")
    for value in (-1044479, -1, 0, 1, 1044479):
        assert offset.decode(offset.encode(value)) == value
    with pytest.raises(OverflowError):
        table.item("Torque Enable").encode(256)


def test_hardware_status_decodes_every_bit_including_overload() -> None:
    # The original release masked the register with 0xF and lost the overload bit (5).
    assert decode_hardware_status(0x20) == (HardwareFault.OVERLOAD,)
    assert decode_hardware_status(0x3D) == (
        HardwareFault.INPUT_VOLTAGE, HardwareFault.OVERHEATING, HardwareFault.MOTOR_ENCODER,
        HardwareFault.ELECTRICAL_SHOCK, HardwareFault.OVERLOAD,
    )  # fmt: skip
    assert decode_hardware_status(0) == ()


@pytest.mark.parametrize(
    ("old", "new", "pattern"),
    [
        # value outside the model's range, with key and range in the message
        ("max_position_limit = 3072", "max_position_limit = 5000",
         r"motors\.pitch\.settings\.max_position_limit.*5000.*0\.\.4095"),
        ("min_position_limit = 1024", "min_position_limit = -1",
         r"motors\.pitch\.settings\.min_position_limit.*-1.*0\.\.4095"),
        ("profile_velocity = 25", "profile_velocity = 40000",
         r"motors\.yaw\.settings\.profile_velocity.*0\.\.32767"),
        ("operating_mode = 3", "operating_mode = 2", r"operating_mode.*one of \[1, 3, 4, 16\]"),
        # unknown item
        ("shutdown = 52", "shutdwon = 52", r"motors\.yaw\.settings\.shutdwon.*no control-table"),
        # read-only and forbidden items
        ("shutdown = 52", "present_position = 5", r"present_position.*read-only"),
        ("shutdown = 52", "id = 7", r"may not be set"),
        # duplicate IDs
        ("id = 1\n", "id = 2\n", r"duplicate motor ID 2"),
        # limits inverted
        ("min_position_limit = 1024", "min_position_limit = 3500",
         r"min_position_limit.*3500.*above max_position_limit 3072"),
        # park pose outside the pitch limits
        ("pitch_ticks = 2048", "pitch_ticks = 100", r"park\.pitch_ticks.*100.*1024\.\.3072"),
        # unknown model, unknown key, bad baud rate, bad types
        ('model = "XL430-W250"', 'model = "AX-12A"', r"motors\.yaw\.model.*AX-12A"),
        ("tolerance_ticks = 20", "tolerance_ticks = 20\ntolerence = 3", r"unknown key.*tolerence"),
        ("baud_rate = 57600", "baud_rate = 56000", r"bus\.baud_rate.*56000"),
        ("timeout_s = 12.0", 'timeout_s = "long"', r"move\.timeout_s.*expected a number"),
        ("tolerance_ticks = 20", "tolerance_ticks = 0", r"move\.tolerance_ticks.*1\.\.200"),
        # values the firmware takes but that make the rig unusable (issue 19.7)
        ("tolerance_ticks = 20", "tolerance_ticks = 900", r"move\.tolerance_ticks.*900.*1\.\.200"),
        ("timeout_s = 12.0", "timeout_s = nan", r"move\.timeout_s.*nan is not a finite"),
        ("timeout_s = 12.0", "timeout_s = inf", r"move\.timeout_s.*inf is not a finite"),
        ("retry_backoff_s = 0.01", "retry_backoff_s = -inf", r"retry_backoff_s.*not a finite"),
        ("timeout_s = 12.0", "timeout_s = 2.0",
         r"move\.timeout_s.*2 s is shorter than the yaw motor's longest move \(10\.5 s"),
        ("profile_velocity = 25\n\n[motors.pitch]", "profile_velocity = 1\n\n[motors.pitch]",
         r"move\.timeout_s.*yaw motor's longest move \(261\.9 s"),
        ("drive_mode = 0", "drive_mode = 1", r"motors\.yaw\.settings\.drive_mode.*reverse mode"),
        ("shutdown = 52", "shutdown = 52\ntemperature_limit = 30",
         r"motors\.yaw\.settings\.temperature_limit.*30 is below 60"),
        ("shutdown = 52", "shutdown = 52\nmax_voltage_limit = 95",
         r"motors\.yaw\.settings\.max_voltage_limit.*6\.\.9\.5 V exclude.*11\.1 V"),
        ("shutdown = 52", "shutdown = 52\nmin_voltage_limit = 130",
         r"motors\.yaw\.settings\.min_voltage_limit.*13\.\.14 V exclude"),
    ],
)  # fmt: skip
def test_bad_config_names_file_key_and_range(
    tmp_path: Path, old: str, new: str, pattern: str
) -> None:
    path = write_rig(tmp_path, edited(old, new))
    with pytest.raises(ConfigError) as info:
        load_rig_config(path)
    message = str(info.value)
    assert str(path) in message
    assert re.search(pattern, message), message


def test_operating_mode_other_than_position_is_refused(tmp_path: Path) -> None:
    path = write_rig(tmp_path, edited("operating_mode = 3", "operating_mode = 4"))
    with pytest.raises(ConfigError, match=r"position control mode \(3\)"):
        load_rig_config(path)


def test_missing_file_and_bad_toml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_rig_config(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_rig_config(write_rig(tmp_path, "[bus\nport = 1"))


def test_replace_revalidates() -> None:
    cfg = load_rig_config()
    fast = cfg.replace(move_timeout_s=0.5)
    assert fast.move_timeout_s == 0.5 and fast.yaw == cfg.yaw
    with pytest.raises(ConfigError, match="duplicate motor ID"):
        cfg.replace(pitch=cfg.yaw)


def test_control_table_errors_name_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(
        'model = "X"\nmodel_number = 1\n'
        '[[item]]\nname = "A"\naddress = 0\nsize = 3\narea = "ram"\naccess = "r"\n',
        encoding="utf-8",
    )
    with pytest.raises(ConfigError, match=r"bad\.toml.*size.*1, 2 or 4"):
        parse_control_table(bad)


def test_udev_rule_sets_ftdi_latency_timer_to_1_ms() -> None:
    rules = list((CONFIG_DIR / "udev").glob("*.rules"))
    assert rules
    text = rules[0].read_text(encoding="utf-8")
    assert re.search(r'ATTR\{latency_timer\}="1"', text)
    assert 'DRIVERS=="ftdi_sio"' in text


def test_key_errors_carry_the_file_and_dotted_key(tmp_path: Path) -> None:
    from daemon.motors.config import ConfigKeyError

    path = write_rig(tmp_path, edited("timeout_s = 12.0", "timeout_s = nan"))
    with pytest.raises(ConfigKeyError) as info:
        load_rig_config(path)
    assert (info.value.path, info.value.key) == (path, "move.timeout_s")
