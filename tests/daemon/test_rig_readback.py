"""Issue 19.10: a FAILED capture records where the axes were read back, never the goal.

Against the emulated rig (the real driver over dynamixel-sdk, a stalled move) and against
a fake bus for the other motor errors (a read after the failure, a silent bus).
"""

from __future__ import annotations

import math
from types import TracebackType

import numpy as np
import pytest

from daemon.camera.base import DepthFrame
from daemon.motors.base import MoveResult
from daemon.motors.config import load_rig_config
from daemon.motors.driver import DynamixelBus
from daemon.motors.errors import BusClosedError, MotorCommError, MotorHardwareError
from daemon.rig import Rig, geometry_from_motor_config
from daemon.schedule import Pose
from daemon.sim.dxl_emulator import EmulatorProcess
from daemon.sim.dxl_faults import Fault
from recordings.convert import capture_to_messages
from recordings.schemas import TOPIC_JOINT_STATES
from recordings.types import CameraIntrinsics, Capture, CaptureStatus

INTR = CameraIntrinsics(width=4, height=3, fx=5.0, fy=5.0, ppx=2.0, ppy=1.5)


class StubCamera:
    def __init__(self) -> None:
        self.open = False

    def connect(self) -> None:
        self.open = True

    def capture(self) -> DepthFrame:
        assert self.open
        return DepthFrame(np.full((3, 4), 500, np.uint16), INTR,
                          np.array([[0.0, 0.0, 0.5]], np.float32), 1)

    def close(self) -> None:
        self.open = False

    def __enter__(self) -> StubCamera:
        self.connect()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class FailingBus:
    """Moves fail with ``error``; positions answer unless ``silent``."""

    def __init__(self, error: Exception) -> None:
        self.error = error
        self.pos = (2048, 2048)
        self.silent = False
        self.open = False
        self.fail_next = False

    def connect(self) -> None:
        self.open = True

    def apply_settings(self) -> None:
        pass

    def move(self, yaw_ticks: int, pitch_ticks: int) -> MoveResult:
        if not self.open:
            raise BusClosedError("not connected")
        if self.fail_next:
            self.pos = (self.pos[0] + 300, self.pos[1] - 100)  # somewhere on the way
            raise self.error
        self.pos = (yaw_ticks + 1, pitch_ticks - 1)
        return MoveResult(yaw_ticks, pitch_ticks, *self.pos, 0.5, True)

    def read_positions(self) -> tuple[int, int]:
        if self.silent:
            raise MotorCommError("no status packet after 4 attempts")
        return self.pos

    def park(self) -> None:
        pass

    def torque_off(self) -> None:
        pass

    def close(self) -> None:
        self.open = False

    def __enter__(self) -> FailingBus:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def joint_positions(capture: Capture) -> list[float]:
    msgs = capture_to_messages(capture, geometry_from_motor_config(load_rig_config()), "s", INTR)
    joint = [m for m in msgs if m.topic == TOPIC_JOINT_STATES]
    assert len(joint) == 1
    return list(joint[0].message["position"])


def test_a_timed_out_move_records_the_read_back_pose_on_the_emulated_rig() -> None:
    cfg = load_rig_config().replace(move_timeout_s=0.4)
    geometry = geometry_from_motor_config(cfg)
    with EmulatorProcess(cfg, time_scale=20.0, noise_ticks=0) as emu:
        rig = Rig(DynamixelBus(cfg, port=emu.port), StubCamera())
        rig.connect()
        try:
            goal = Pose(3800, 2900)
            emu.inject(2, Fault.STALL, count=1, fraction=0.4)  # yaw stops 40 % of the way
            result = rig.view(goal)
            true_yaw = emu.positions()[2]
        finally:
            rig.close()
    capture = result.to_capture(7, "bunny")
    assert capture.status is CaptureStatus.FAILED and "MoveTimeoutError" in capture.failure_reason
    assert abs(capture.yaw_ticks - true_yaw) <= 2
    assert abs(capture.yaw_ticks - goal.yaw_ticks) > 500  # the goal would be ~1000 ticks off
    assert (capture.goal_yaw_ticks, capture.goal_pitch_ticks) == (3800, 2900)
    assert capture.move_duration_s >= 0.4  # the time it moved, not 0.0
    assert not capture.reached_tolerance
    yaw_rad, pitch_rad = joint_positions(capture)
    assert math.isclose(yaw_rad, geometry.yaw.angle_rad(capture.yaw_ticks))
    assert math.isclose(pitch_rad, geometry.pitch.angle_rad(capture.pitch_ticks))
    assert not math.isclose(yaw_rad, geometry.yaw.angle_rad(goal.yaw_ticks), abs_tol=0.5)


@pytest.mark.parametrize("error", [
    MotorCommError("sync read failed after 4 attempts"),
    MotorHardwareError.from_status(2, "yaw", 0x20, "again after a reboot"),
])
def test_other_motor_errors_record_the_positions_read_after_the_failure(
        error: Exception) -> None:
    bus = FailingBus(error)
    rig = Rig(bus, StubCamera())
    rig.connect()
    bus.fail_next = True
    result = rig.view(Pose(4000, 3000))
    capture = result.to_capture(3, "cup")
    assert (capture.yaw_ticks, capture.pitch_ticks) == (2348, 1948)  # read after the failure
    assert (capture.goal_yaw_ticks, capture.goal_pitch_ticks) == (4000, 3000)
    assert capture.move_duration_s >= 0.0 and not capture.reached_tolerance
    assert "[" not in capture.failure_reason  # a fresh reading needs no note


def test_a_silent_bus_records_the_last_reading_and_says_so() -> None:
    bus = FailingBus(MotorCommError("no status packet"))
    rig = Rig(bus, StubCamera())
    rig.connect()
    ok = rig.view(Pose(1000, 2000)).to_capture(0, "cup")
    assert ok.ok and (ok.yaw_ticks, ok.pitch_ticks) == (1001, 1999)
    bus.fail_next = True
    bus.silent = True
    failed = rig.view(Pose(4000, 3000)).to_capture(1, "cup")
    assert (failed.yaw_ticks, failed.pitch_ticks) == (1001, 1999)  # last read, not the goal
    assert "recorded ticks are the last read before it" in failed.failure_reason


def test_connect_reads_the_positions_so_a_first_failure_has_a_reading() -> None:
    bus = FailingBus(MotorCommError("no status packet"))
    bus.pos = (123, 1500)
    rig = Rig(bus, StubCamera())
    rig.connect()
    assert rig.last_read_back == (123, 1500)
    bus.fail_next = True
    bus.silent = True
    failed = rig.view(Pose(4000, 3000)).to_capture(0, "cup")
    assert (failed.yaw_ticks, failed.pitch_ticks) == (123, 1500)
