"""The real Intel RealSense D415 over ``rs.pipeline`` (or a recorded file played back).

``RealSenseCamera(config, rig, serial=None)`` streams z16 depth at the configured size,
applies the preset / options from the camera config, and hands every frame to the
shared filter chain, ``rs.pointcloud`` and crop (:mod:`daemon.camera.processing`).
``playback_file=`` plays a recorded ``.db3`` / ``.bag`` file through the very same
pipeline code (``rs.config.enable_device_from_file``) instead of opening a camera; that
is how the tests exercise this class without hardware.
"""

from __future__ import annotations

import contextlib
import logging
import time
from pathlib import Path
from typing import Any

from daemon.camera.config import CameraConfig
from daemon.camera.driver import CameraDriver
from daemon.camera.errors import CameraNotFoundError, CameraSetupError
from daemon.camera.preset import apply_preset, load_preset, set_option
from daemon.camera.processing import intrinsics_from_rs
from recordings.rig import RigGeometry

log = logging.getLogger(__name__)


def list_serials() -> list[str]:
    """Serial numbers of the RealSense devices on the bus now."""
    import pyrealsense2 as rs

    serials = []
    for dev in rs.context().query_devices():
        try:
            serials.append(str(dev.get_info(rs.camera_info.serial_number)))
        except RuntimeError:  # a device that is going away
            continue
    return serials


class RealSenseCamera(CameraDriver):
    """A D415 (first found, or the one with ``serial``), or a recorded file."""

    def __init__(self, config: CameraConfig, rig: RigGeometry, serial: str | None = None,
                 *, playback_file: Path | None = None) -> None:
        super().__init__(config, rig)
        if serial is not None and playback_file is not None:
            raise ValueError("give either serial or playback_file, not both")
        self._wanted = serial
        self._serial = serial or ""
        self._playback = Path(playback_file) if playback_file is not None else None
        self._pipeline: Any = None

    @property
    def serial(self) -> str:
        return self._serial or (self._wanted or "?")

    @property
    def is_playback(self) -> bool:
        return self._playback is not None

    # ------------------------------------------------------------------ hooks
    def _open_source(self) -> None:
        import pyrealsense2 as rs

        st = self.config.stream
        rs_cfg = rs.config()
        if self._playback is not None:
            if not self._playback.is_file():
                raise CameraNotFoundError(
                    [], detail=f"recorded camera file {self._playback} does not exist")
            rs_cfg.enable_device_from_file(str(self._playback), repeat_playback=False)
        else:
            device = self._find_device()
            self._configure_device(device)
            rs_cfg.enable_device(self._serial)
        rs_cfg.enable_stream(rs.stream.depth, st.width, st.height, rs.format.z16, st.fps)
        pipeline = rs.pipeline()
        try:
            profile = pipeline.start(rs_cfg)
        except RuntimeError as exc:
            raise CameraSetupError(
                f"cannot start a {st.width}x{st.height} z16 depth stream at {st.fps} fps on "
                f"{self._playback or self.serial}: {exc}") from exc
        device = profile.get_device()
        if self._playback is not None:
            device.as_playback().set_real_time(False)  # no drops: every frame is delivered
            self._serial = str(device.get_info(rs.camera_info.serial_number))
        stream = profile.get_stream(rs.stream.depth).as_video_stream_profile()
        scale = device.first_depth_sensor().get_depth_scale()
        self._intrinsics = intrinsics_from_rs(stream.get_intrinsics(), scale)
        self._pipeline = pipeline

    def _close_source(self) -> None:
        pipeline, self._pipeline = self._pipeline, None
        if pipeline is None:
            return
        if self._playback is not None:
            # librealsense races when a non-real-time playback is stopped while its
            # reader thread is blocked on a full queue (it aborted the process under
            # load here): return to real-time playback first, then stop.
            with contextlib.suppress(RuntimeError):
                pipeline.get_active_profile().get_device().as_playback().set_real_time(True)
        pipeline.stop()

    def _wait_frame(self, timeout_ms: int) -> Any | None:
        if self._pipeline is None:
            return None
        try:
            ok, frames = self._pipeline.try_wait_for_frames(timeout_ms)
        except RuntimeError:  # the device went away under the pipeline
            return None
        if not ok:
            return None
        depth = frames.get_depth_frame()
        return depth if depth else None

    def _device_present(self) -> bool:
        if self._playback is not None:
            return self._playback.is_file()
        return self._serial in list_serials()

    def _reset_device(self) -> bool:
        if self._playback is not None:
            return False  # a file has nothing to reset: reopening replays it
        import pyrealsense2 as rs

        for dev in rs.context().query_devices():
            if dev.get_info(rs.camera_info.serial_number) == self._serial:
                log.warning("camera %s: hardware_reset", self._serial)
                dev.hardware_reset()
                # wait (briefly) for it to drop off the bus before waiting for it to return
                deadline = time.monotonic() + 5.0
                while self._serial in list_serials() and time.monotonic() < deadline:
                    time.sleep(self.poll_interval_s)
                return True
        return False

    # -------------------------------------------------------------- internals
    def _find_device(self) -> Any:
        import pyrealsense2 as rs

        devices = list(rs.context().query_devices())
        serials = [str(d.get_info(rs.camera_info.serial_number)) for d in devices]
        if not devices:
            raise CameraNotFoundError(serials, self._wanted)
        if self._wanted is None:
            self._serial = serials[0]
            if len(serials) > 1:
                log.warning("several RealSense cameras (%s); using %s (pass a serial to "
                            "choose)", ", ".join(serials), self._serial)
            return devices[0]
        for dev, serial in zip(devices, serials, strict=True):
            if serial == self._wanted:
                self._serial = serial
                return dev
        raise CameraNotFoundError(serials, self._wanted)

    def _configure_device(self, device: Any) -> None:
        dev_cfg = self.config.device
        if dev_cfg.preset_file is not None:
            preset = load_preset(dev_cfg.preset_file)
            device = apply_preset(device, preset, self.config.capture.reconnect_wait_s)
        sensor = device.first_depth_sensor()
        set_option(sensor, "depth_units", dev_cfg.depth_units_m)
        set_option(sensor, "emitter_enabled", 1.0 if dev_cfg.emitter_enabled else 0.0)
        if dev_cfg.laser_power_mw is not None:
            set_option(sensor, "laser_power", dev_cfg.laser_power_mw)
        if dev_cfg.exposure_us is None:
            set_option(sensor, "enable_auto_exposure", 1.0)
        else:
            set_option(sensor, "enable_auto_exposure", 0.0)
            set_option(sensor, "exposure", float(dev_cfg.exposure_us))
