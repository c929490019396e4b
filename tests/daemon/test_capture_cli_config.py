"""``nbv-capture run`` configuration-class failures (exit 2, so systemd's
``RestartPreventExitStatus=2`` stops restarting) and the geometry a session records."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from daemon.camera.config import load_camera_config
from daemon.camera.errors import CameraNotFoundError
from daemon.cli_capture import session_geometry
from daemon.cli_errors import device_absent
from daemon.motors.config import load_rig_config
from daemon.motors.errors import MotorCommError, SerialPortNotFoundError
from daemon.rig import RigError
from recordings.rig import RigGeometry

BIN = Path(sys.executable).parent


def _wrapped(inner: BaseException) -> RigError:
    try:
        try:
            raise inner
        except Exception as exc:
            raise RigError(f"device: {exc}") from exc
    except RigError as outer:
        return outer


def test_absent_devices_are_configuration_failures() -> None:
    assert device_absent(_wrapped(CameraNotFoundError([])))
    assert device_absent(_wrapped(SerialPortNotFoundError("gone", port="/dev/x")))
    assert device_absent(CameraNotFoundError(["123"], wanted="456"))
    assert not device_absent(_wrapped(MotorCommError("no reply from ID 1")))
    assert not device_absent(RigError("camera delivers no frame"))


def test_missing_serial_port_exits_2_with_its_name(tmp_path: Path) -> None:
    proc = subprocess.run(
        [str(BIN / "nbv-capture"), "run", "--object", "mug", "--poses", "2",
         "--port", "/dev/nonexistent-dxl", "--out", str(tmp_path / "out"),
         "--runtime-dir", str(tmp_path / "run"), "--no-progress", "--no-fsync"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert "serial port /dev/nonexistent-dxl does not exist" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_recorded_geometry_has_the_camera_crop(tmp_path: Path) -> None:
    motors = load_rig_config()
    default = session_geometry(motors, load_camera_config())
    assert default.crop_half_extent_m == RigGeometry().crop_half_extent_m
    assert default.yaw.max_ticks == motors.yaw.max_position_ticks
    toml = tmp_path / "camera.toml"
    toml.write_text("[crop]\nhalf_extent_m = 0.07\n")
    assert session_geometry(motors, load_camera_config(toml)).crop_half_extent_m == 0.07
