"""Wiring of the emulated rig for ``--sim``.

:class:`SimRig` starts the Dynamixel emulator in its own process on a pseudo-terminal,
connects the real driver (:class:`DynamixelBus`, i.e. dynamixel-sdk) to it, and builds
simulated D415 cameras that render the chosen object (a canonical catalogue mesh, or the
mounted mesh given as ``mesh``, :mod:`daemon.sim.mounting`) at the pose the motor bus
read back after the last move (:class:`ReadbackTracker`): the camera sees what the
encoders report, exactly as on the real rig. ``sim_speed`` is the emulator's time scale
(motion runs that many times faster than real time).

    with SimRig(motor_cfg, camera_cfg, geometry, "bunny", sim_speed=50) as sim:
        rig = Rig(sim.bus, sim.camera_factory(), camera_factory=sim.camera_factory)
"""

from __future__ import annotations

import logging
from types import TracebackType
from typing import TYPE_CHECKING

from daemon.motors.base import MotorBus, MoveResult

if TYPE_CHECKING:
    from daemon.camera.config import CameraConfig
    from daemon.motors.config import MotorRigConfig
    from daemon.motors.driver import DynamixelBus
    from daemon.sim.camera import SimCamera
    from daemon.sim.dxl_emulator import EmulatorProcess
    from daemon.sim.scene import Mesh
    from recordings.rig import RigGeometry

log = logging.getLogger(__name__)


class ReadbackTracker:
    """A :class:`MotorBus` wrapper remembering the last read-back (yaw, pitch) ticks.

    Everything is delegated to the wrapped bus (same preconditions, same errors);
    :meth:`positions` is the simulated camera's pose provider.
    """

    def __init__(self, bus: DynamixelBus) -> None:
        self.inner = bus
        self._last: tuple[int, int] | None = None

    def positions(self) -> tuple[int, int]:
        """Read-back ticks of the last move (read from the bus if there was none yet)."""
        if self._last is None:
            self._last = self.inner.read_positions()
        return self._last

    # ---- MotorBus ---------------------------------------------------------------------
    def connect(self) -> None:
        self._last = None
        self.inner.connect()

    def apply_settings(self) -> None:
        self.inner.apply_settings()

    def move(self, yaw_ticks: int, pitch_ticks: int) -> MoveResult:
        try:
            result = self.inner.move(yaw_ticks, pitch_ticks)
        except BaseException:
            self._last = None  # unknown where it stopped: read it back when asked
            raise
        self._last = (result.yaw_ticks, result.pitch_ticks)
        return result

    def read_positions(self) -> tuple[int, int]:
        self._last = self.inner.read_positions()
        return self._last

    def park(self) -> None:
        self._last = None
        self.inner.park()

    def torque_off(self) -> None:
        self.inner.torque_off()

    def abort(self) -> None:
        self.inner.abort()

    def close(self, *, park: bool = True) -> None:
        self._last = None
        self.inner.close(park=park)

    def __enter__(self) -> ReadbackTracker:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class SimRig:
    """The emulator process, the real driver on its pty, and simulated cameras."""

    def __init__(
        self,
        motor_config: MotorRigConfig,
        camera_config: CameraConfig,
        geometry: RigGeometry,
        object_name: str,
        *,
        sim_speed: float = 50.0,
        seed: int = 0,
        mesh: Mesh | None = None,
    ) -> None:
        """``mesh``: render these (the mounted object: vertices in metres in the object
        frame, faces) instead of the canonical catalogue mesh of ``object_name``."""
        import math

        from daemon.errors import ConfigError
        from daemon.sim.catalogue import object_spec
        from daemon.sim.dxl_emulator import MAX_TIME_SCALE

        if not (math.isfinite(sim_speed) and 0 < sim_speed <= MAX_TIME_SCALE):
            raise ConfigError(f"--sim-speed = {sim_speed!r} is outside (0, {MAX_TIME_SCALE:g}]: "
                              "the emulated rig needs a finite speed-up factor")
        if mesh is None:
            object_spec(object_name)  # UnknownObjectError (a ConfigError) names the catalogue
        self.mesh = mesh
        self.motor_config = motor_config
        self.camera_config = camera_config
        self.geometry = geometry
        self.object_name = object_name
        self.sim_speed = sim_speed
        self.seed = seed
        self.emulator: EmulatorProcess | None = None
        self._bus: ReadbackTracker | None = None
        self.cameras_made = 0
        self.last_camera: SimCamera | None = None

    def start(self) -> SimRig:
        from daemon.motors.driver import DynamixelBus
        from daemon.sim.dxl_emulator import EmulatorProcess

        if self.emulator is None:
            self.emulator = EmulatorProcess(self.motor_config, time_scale=self.sim_speed,
                                            seed=self.seed)
            log.info("event=sim_started port=%s time_scale=%g emulator_pid=%s",
                     self.emulator.port, self.sim_speed, self.emulator.pid)
            self._bus = ReadbackTracker(DynamixelBus(self.motor_config, port=self.emulator.port))
        return self

    @property
    def bus(self) -> MotorBus:
        if self._bus is None:
            raise RuntimeError("SimRig.start() first")
        return self._bus

    @property
    def port(self) -> str:
        if self.emulator is None:
            raise RuntimeError("SimRig.start() first")
        return self.emulator.port

    def camera_factory(self) -> SimCamera:
        """A new simulated D415 rendering the object at the bus's read-back pose."""
        from daemon.sim.camera import SimCamera

        if self._bus is None:
            raise RuntimeError("SimRig.start() first")
        self.cameras_made += 1
        cam = SimCamera(self.camera_config, self.geometry, self.object_name,
                        self._bus.positions, seed=self.seed, mesh=self.mesh)
        self.last_camera = cam
        return cam

    def close(self) -> None:
        """Stop the emulator (close the rig first so the driver parks and torques off)."""
        emu, self.emulator = self.emulator, None
        if emu is not None:
            emu.close()

    def __enter__(self) -> SimRig:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
