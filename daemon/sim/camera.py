"""The simulated D415: renders the catalogue object on the simulated rig.

``SimCamera(config, rig, object_name, pose_provider, seed=0)``: at every capture it asks
``pose_provider()`` for the current (yaw_ticks, pitch_ticks) (the capture daemon passes
the motor bus's read-back positions), draws a small pose error (manipulator bending),
renders the rig with open3d's RaycastingScene, applies the D415 noise model to every
frame, and pushes the z16 frames through a ``rs.software_device`` depth sensor into the
same filter chain, ``rs.pointcloud`` and crop as :class:`RealSenseCamera`. It shares
the real camera's lifecycle, preconditions, retry and reconnect policy and errors
(:class:`daemon.camera.driver.CameraDriver`); only the frame source differs.

Determinism: capture ``k`` of a camera built with ``seed`` uses generators seeded with
``(seed, k, ...)``, so a run is reproducible from its seed and its pose sequence.
:meth:`inject_faults` makes the next frame waits time out or the device vanish, for
tests of the recovery paths.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daemon.camera.config import CameraConfig
from daemon.camera.driver import CameraDriver
from daemon.errors import ConfigError
from recordings.rig import RigGeometry
from recordings.types import CameraIntrinsics

log = logging.getLogger(__name__)

PoseProvider = Callable[[], tuple[int, int]]
POSE_MARGIN_TICKS = 64  # tolerated overshoot of a read-back position past a motor limit


def sim_intrinsics(config: CameraConfig) -> CameraIntrinsics:
    """The simulated camera's intrinsics: the nominal ones scaled to the stream size."""
    s, st = config.sim, config.stream
    kx, ky = st.width / s.nominal_width, st.height / s.nominal_height
    return CameraIntrinsics(
        width=st.width, height=st.height, fx=s.fx * kx, fy=s.fy * ky,
        ppx=(s.ppx + 0.5) * kx - 0.5, ppy=(s.ppy + 0.5) * ky - 0.5,
        distortion_model="plumb_bob", coeffs=(0.0, 0.0, 0.0, 0.0, 0.0),
        depth_scale_m=config.device.depth_units_m,
    )


@dataclass(frozen=True)
class SimPose:
    """The pose used for the last capture (for tests and debugging)."""

    yaw_ticks: int
    pitch_ticks: int
    pose_error: NDArray[np.float64]  # 4x4, between the arm and the object
    camera_from_object: NDArray[np.float64]  # 4x4, including the error


class SimCamera(CameraDriver):
    """A simulated D415 looking at ``object_name`` on the simulated rig."""

    poll_interval_s = 0.001

    def __init__(self, config: CameraConfig, rig: RigGeometry, object_name: str,
                 pose_provider: PoseProvider, seed: int = 0, *,
                 mesh: tuple[NDArray[np.float32], NDArray[np.int32]] | None = None) -> None:
        """``mesh``: render these (vertices in metres in the object frame, faces; e.g. the
        mounted object of :mod:`daemon.sim.mounting`) instead of the canonical catalogue
        mesh of ``object_name``, which is then only a label."""
        from daemon.sim.catalogue import object_spec

        super().__init__(config, rig)
        if mesh is None:
            object_spec(object_name)  # UnknownObjectError now, not at connect
        self._mesh = mesh
        self.object_name = object_name
        self.seed = int(seed)
        self._pose_provider = pose_provider
        self._scene: Any = None
        self._noise: Any = None
        self._synth: Any = None
        self._sensor: Any = None
        self._render: Any = None
        self._capture_index = 0
        self._frame_index = 0
        self.last_pose: SimPose | None = None
        self._pending_timeouts = 0
        self._absent_checks = 0
        self._unplugged = False

    @property
    def serial(self) -> str:
        return self.config.sim.serial

    @property
    def scene(self) -> Any:
        """The :class:`daemon.sim.scene.RigScene` (built at the first connect)."""
        if self._scene is None:
            self._build_scene()
        return self._scene

    # ------------------------------------------------------------ fault injection
    def inject_faults(self, frame_timeouts: int = 0, absent_checks: int = 0,
                      unplug: bool = False) -> None:
        """Make the next ``frame_timeouts`` frame waits time out (without waiting);
        ``absent_checks``: the device is missing for that many presence checks, then
        comes back; ``unplug``: the device is gone until :meth:`replug`."""
        self._pending_timeouts += int(frame_timeouts)
        self._absent_checks += int(absent_checks)
        self._unplugged = self._unplugged or unplug

    def replug(self) -> None:
        self._unplugged = False
        self._absent_checks = 0

    # ------------------------------------------------------------------ hooks
    def _build_scene(self) -> None:
        from daemon.sim.catalogue import mesh_arrays
        from daemon.sim.d415_noise import D415NoiseModel, FrameSynthesizer
        from daemon.sim.scene import RigScene

        intr = sim_intrinsics(self.config)
        s = self.config.sim
        mesh = self._mesh if self._mesh is not None else mesh_arrays(self.object_name)
        self._scene = RigScene(self.rig, mesh, intr,
                               rig_occluders=s.rig_occluders, background=s.background)
        self._noise = D415NoiseModel(s.noise, intr.fx)
        static = self._scene.static_render()
        self._synth = FrameSynthesizer(self._noise, static.depth_m, static.cos_incidence,
                                       self.config.device.depth_units_m, seed=self.seed)

    def _open_source(self) -> None:
        from daemon.sim.software_device import SoftwareDepthSensor

        if self._scene is None:
            self._build_scene()
        intr = sim_intrinsics(self.config)
        self._sensor = SoftwareDepthSensor(
            intr, self.config.stream.fps, self.serial, self.config.device.depth_units_m,
            queue_size=max(4, self.config.capture.frames_per_capture + 2))
        self._sensor.open()
        self._intrinsics = intr

    def _close_source(self) -> None:
        sensor, self._sensor = self._sensor, None
        if sensor is not None:
            sensor.close()

    def _discard(self, n: int) -> None:
        """Nothing to discard: frames are rendered on request, so none is stale."""

    def _device_present(self) -> bool:
        if self._absent_checks > 0:
            self._absent_checks -= 1
            return False
        return not self._unplugged

    def _begin_capture(self) -> None:
        from daemon.sim.scene import sample_pose_error

        yaw, pitch = self._pose_provider()
        yaw, pitch = int(yaw), int(pitch)
        for axis, value in ((self.rig.yaw, yaw), (self.rig.pitch, pitch)):
            # read-back positions may overshoot a limit by a few ticks; far outside is a bug
            lo, hi = axis.min_ticks - POSE_MARGIN_TICKS, axis.max_ticks + POSE_MARGIN_TICKS
            if not lo <= value <= hi:
                raise ConfigError(f"simulated {axis.name} = {value} ticks is outside "
                                  f"{axis.min_ticks}..{axis.max_ticks} (+-{POSE_MARGIN_TICKS})")
        rng = np.random.default_rng([self.seed, self._capture_index, 0])
        error = sample_pose_error(rng, self.config.sim.pose_error)
        self._render = self.scene.render(yaw, pitch, error)
        self.last_pose = SimPose(yaw, pitch, error,
                                 self.scene.camera_from_object(yaw, pitch, error))
        self._frame_index = 0
        self._capture_index += 1

    def _wait_frame(self, timeout_ms: int) -> Any | None:
        if self._sensor is None or self._unplugged or self._pending_timeouts > 0:
            self._pending_timeouts = max(0, self._pending_timeouts - 1)
            return None
        if self._render is None:
            raise RuntimeError("SimCamera frame requested outside a capture")
        rng = np.random.default_rng([self.seed, self._capture_index, 1 + self._frame_index])
        self._frame_index += 1
        r = self._render
        z16 = self._synth.frame(r.depth_m, r.cos_incidence, r.dynamic_box, rng)
        self._sensor.push(z16)
        return self._sensor.wait(timeout_ms)
