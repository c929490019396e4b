"""A librealsense ``rs.software_device`` with one z16 depth sensor.

Synthetic frames pushed into it come out as genuine ``rs.depth_frame`` objects, so the
simulated camera uses the same filters and ``rs.pointcloud`` as the real one.
``rs.pipeline`` cannot start on a software device, but a recording of it can be played
back through ``rs.pipeline`` (:func:`record_depth_file`, librealsense 2.58+ writes
``.db3`` files), which is how the tests exercise the real camera class.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daemon.camera.processing import rs_intrinsics
from recordings.types import CameraIntrinsics

SENSOR_NAME = "Stereo Module"
DEVICE_NAME = "Intel RealSense D415 (simulated)"


class SoftwareDepthSensor:
    """Push z16 arrays in, get ``rs.depth_frame`` out (``open()`` first)."""

    def __init__(self, intrinsics: CameraIntrinsics, fps: int, serial: str,
                 depth_units_m: float, queue_size: int = 8) -> None:
        self.intrinsics = intrinsics
        self.fps = fps
        self.serial = serial
        self.depth_units_m = depth_units_m
        self._queue_size = queue_size
        self.device: Any = None
        self._sensor: Any = None
        self._profile: Any = None
        self._queue: Any = None
        self._started: list[Any] = []
        self._frame_number = 0

    def build(self) -> None:
        """Create the device, its depth sensor and the z16 stream (not started)."""
        import pyrealsense2 as rs

        dev = rs.software_device()
        dev.register_info(rs.camera_info.name, DEVICE_NAME)
        dev.register_info(rs.camera_info.serial_number, self.serial)
        dev.register_info(rs.camera_info.product_line, "D400")
        sensor = dev.add_sensor(SENSOR_NAME)
        vs = rs.video_stream()
        vs.type = rs.stream.depth
        vs.index = 0
        vs.uid = 0
        vs.width = self.intrinsics.width
        vs.height = self.intrinsics.height
        vs.fps = self.fps
        vs.bpp = 2
        vs.fmt = rs.format.z16
        vs.intrinsics = rs_intrinsics(self.intrinsics)
        self._profile = sensor.add_video_stream(vs, True).as_video_stream_profile()
        sensor.add_read_only_option(rs.option.depth_units, float(self.depth_units_m))
        self.device, self._sensor = dev, sensor

    def open(self) -> None:
        """Build, open and start the sensor into a frame queue."""
        import pyrealsense2 as rs

        if self.device is None:
            self.build()
        self._queue = rs.frame_queue(self._queue_size, True)
        self._start(self._sensor, self._profile, self._queue)

    def _start(self, sensor: Any, profile: Any, sink: Any) -> None:
        sensor.open(profile)
        sensor.start(sink)
        self._started.append(sensor)

    def push(self, depth: NDArray[np.uint16]) -> None:
        """Inject one z16 frame (copied by librealsense)."""
        import pyrealsense2 as rs

        if self._sensor is None:
            raise RuntimeError("SoftwareDepthSensor.push before build()/open()")
        h, w = self.intrinsics.height, self.intrinsics.width
        if depth.shape != (h, w) or depth.dtype != np.uint16:
            raise ValueError(f"expected a ({h}, {w}) uint16 frame, got {depth.shape} "
                             f"{depth.dtype}")
        f = rs.software_video_frame()
        f.pixels = np.ascontiguousarray(depth)
        f.bpp = 2
        f.stride = w * 2
        f.timestamp = time.time() * 1000.0
        f.domain = rs.timestamp_domain.system_time
        f.frame_number = self._frame_number
        f.profile = self._profile
        f.depth_units = float(self.depth_units_m)
        self._frame_number += 1
        self._sensor.on_video_frame(f)

    def wait(self, timeout_ms: int) -> Any | None:
        """The next depth frame from the queue, or None after ``timeout_ms``."""
        ok, frame = self._queue.try_wait_for_frame(timeout_ms)
        return frame.as_depth_frame() if ok else None

    def close(self) -> None:
        for sensor in reversed(self._started):
            try:
                sensor.stop()
                sensor.close()
            except RuntimeError:
                pass
        self._started.clear()
        self._queue = None


def record_depth_file(path: Path, frames: Iterable[NDArray[np.uint16]],
                      intrinsics: CameraIntrinsics, *, fps: int = 30,
                      serial: str = "SIM-D415-REC", depth_units_m: float = 0.001) -> Path:
    """Record z16 frames from a software device to ``path`` (``.db3``), playable with
    ``rs.config.enable_device_from_file`` by ``rs.pipeline``."""
    import pyrealsense2 as rs

    path = Path(path)
    if path.suffix != ".db3":
        raise ValueError(f"librealsense records to .db3 files, not {path.name!r}")
    sw = SoftwareDepthSensor(intrinsics, fps, serial, depth_units_m)
    sw.build()
    recorder = rs.recorder(str(path), sw.device)
    rec_sensor = recorder.query_sensors()[0]
    rec_profile = rec_sensor.get_stream_profiles()[0]
    queue = rs.frame_queue(64, True)
    sw._start(rec_sensor, rec_profile, queue)
    n = 0
    for depth in frames:
        sw.push(depth)
        if not queue.try_wait_for_frame(5000)[0]:
            raise RuntimeError("software device did not deliver a recorded frame")
        n += 1
    sw.close()
    del rec_sensor, recorder  # the recorder writes the file when released
    if n == 0:
        raise ValueError("record_depth_file needs at least one frame")
    return path
