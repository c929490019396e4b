"""The depth camera: a real Intel RealSense D415 and a simulated one, one interface.

* :class:`daemon.camera.base.DepthCamera` / :class:`~daemon.camera.base.DepthFrame`: the
  interface the capture daemon uses (connect / capture / close, context manager).
* :class:`daemon.camera.realsense.RealSenseCamera` ``(config, rig, serial=None, *,
  playback_file=None)``: the D415 over ``rs.pipeline`` (or a recorded file).
* :class:`daemon.sim.camera.SimCamera` ``(config, rig, object_name, pose_provider,
  seed=0, *, mesh=None)``: renders a catalogue object (:mod:`daemon.sim.catalogue`), or
  the given (mounted, :mod:`daemon.sim.mounting`) mesh, on the simulated rig. It lives
  with the emulated rig in :mod:`daemon.sim`, which builds on this package (never the
  reverse).
* :func:`daemon.camera.config.load_camera_config` ``(path=None)``: the typed settings
  (``firmware_config/camera/d415.toml``).

Both cameras share :mod:`daemon.camera.driver` (lifecycle, retries, reconnects, errors)
and :mod:`daemon.camera.processing` (filters, ``rs.pointcloud``, crop); errors are in
:mod:`daemon.camera.errors`. ``pyrealsense2`` and ``open3d`` are imported lazily.
"""

from daemon.camera.base import DepthCamera, DepthFrame
from daemon.camera.config import CameraConfig, load_camera_config
from daemon.camera.errors import (
    CameraNotFoundError,
    CameraSetupError,
    CameraStateError,
    DeviceLostError,
    FrameTimeoutError,
)

__all__ = [
    "CameraConfig",
    "CameraNotFoundError",
    "CameraSetupError",
    "CameraStateError",
    "DepthCamera",
    "DepthFrame",
    "DeviceLostError",
    "FrameTimeoutError",
    "load_camera_config",
]
