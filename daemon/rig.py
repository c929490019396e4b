"""Rig control: connect, move, capture one view. No sampling loop here.

:class:`Rig` owns a :class:`~daemon.motors.base.MotorBus` and a
:class:`~daemon.camera.base.DepthCamera` and offers one operation per physical action:
:meth:`Rig.connect` (open both devices, apply and verify the firmware settings, check
that the camera delivers a frame), :meth:`Rig.view` (move to a goal, settle, grab a
frame, with the camera retry/reconnect policy) and :meth:`Rig.park` / :meth:`Rig.close`.
The capture loop (:mod:`daemon.session.loop`) drives it index by index; a live next-best-view
loop can drive the same object one requested view at a time.

Fault policy of one view:

* motors: the driver applies its own recovery policy (retries, reboot of a motor in
  hardware error, timeouts); a :class:`~daemon.errors.MotorError` that still escapes
  fails the view.
* camera: the camera driver retries frame timeouts and reconnects the device within its
  own budget (``[capture]`` of the camera config). When a grab still fails, the rig
  retries it ``grab_attempts`` times, then closes the camera and opens a fresh one
  (built by ``camera_factory``; without one the same object is reconnected), up to
  ``camera_reconnects`` times; a lost device is replaced at once. When the budget is
  spent the view fails.

A failed view is returned as a :class:`ViewResult` with ``failure`` set (never raised),
so the caller records it. Only errors of the rig as a whole (connect, settings) raise.

Where a failed move left the axes: a FAILED capture records ticks that were read from the
encoders, never the goal. A move timeout carries the driver's last poll (read-back ticks
and the real duration); after any other motor error the rig reads the positions once
more; when the bus does not answer either, the last positions read before the failure
(the previous move, or connect) are recorded and the failure reason says so
(:attr:`ViewResult.read_back_note`).
"""

from __future__ import annotations

import dataclasses
import inspect
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType

import numpy as np

from daemon.camera.base import DepthCamera, DepthFrame
from daemon.camera.errors import CameraStateError, DeviceLostError
from daemon.errors import CameraError, DaemonError, MotorError
from daemon.motors.base import MotorBus, MoveResult
from daemon.motors.config import MotorRigConfig
from daemon.motors.errors import MoveTimeoutError
from daemon.schedule import Pose
from recordings.rig import RigGeometry
from recordings.types import CameraIntrinsics, Capture, CaptureStatus

log = logging.getLogger(__name__)


class RigError(DaemonError):
    """The rig as a whole cannot be used (connect or settings failed)."""


@dataclass(frozen=True)
class RigPolicy:
    """Timing and retry budget of one view."""

    settle_s: float = 0.0  # wait after a move before grabbing (vibration of the rod)
    grab_attempts: int = 1  # grabs per camera connection (each with the driver's retries)
    camera_reconnects: int = 1  # fresh camera connections per view before the view fails

    def __post_init__(self) -> None:
        if self.settle_s < 0:
            raise ValueError(f"settle_s must be >= 0, got {self.settle_s}")
        if self.grab_attempts < 1:
            raise ValueError(f"grab_attempts must be >= 1, got {self.grab_attempts}")
        if self.camera_reconnects < 0:
            raise ValueError(f"camera_reconnects must be >= 0, got {self.camera_reconnects}")


@dataclass(frozen=True)
class ViewTiming:
    """Where the time of one view went (seconds)."""

    move_s: float = 0.0
    settle_s: float = 0.0
    grab_s: float = 0.0  # includes retries and reconnects


@dataclass(frozen=True)
class ViewResult:
    """Outcome of one view: the move, and the frame unless the view failed."""

    goal: Pose
    move: MoveResult | None
    frame: DepthFrame | None
    move_started_ns: int
    timing: ViewTiming
    failure: str = ""
    grab_retries: int = 0
    camera_reconnects: int = 0
    aborted: bool = False  # cut short by Rig.abort(): not a fault of the pose
    #: (yaw, pitch) ticks read from the encoders after a move that raised (``move`` None).
    read_back: tuple[int, int] | None = None
    #: How ``read_back`` was obtained when it is not a fresh reading (goes into the reason).
    read_back_note: str = ""

    @property
    def ok(self) -> bool:
        return self.frame is not None and not self.failure

    def recorded_ticks(self) -> tuple[int, int]:
        """The (yaw, pitch) ticks a record of this view carries: the move's read-back,
        else the positions read after the failure. Never the goal: a view without either
        is a programming error (the rig always has a reading after connect)."""
        if self.move is not None:
            return self.move.yaw_ticks, self.move.pitch_ticks
        if self.read_back is not None:
            return self.read_back
        raise RigError(f"view of ({self.goal.yaw_ticks}, {self.goal.pitch_ticks}) has no "
                       "read-back position to record")

    def to_capture(self, index: int, object_name: str) -> Capture:
        """The record of this view for the recording (OK or FAILED)."""
        move = self.move
        if self.ok and self.frame is not None and move is not None:
            return Capture(
                index=index,
                object_name=object_name,
                status=CaptureStatus.OK,
                goal_yaw_ticks=self.goal.yaw_ticks,
                goal_pitch_ticks=self.goal.pitch_ticks,
                yaw_ticks=move.yaw_ticks,
                pitch_ticks=move.pitch_ticks,
                reached_tolerance=move.reached_tolerance,
                move_duration_s=move.duration_s,
                stamp_ns=self.frame.stamp_ns,
                points_m=self.frame.points_m,
                depth=self.frame.depth,
                intrinsics=self.frame.intrinsics,
                move_started_ns=self.move_started_ns,
            )
        yaw_ticks, pitch_ticks = self.recorded_ticks()
        reason = self.failure or "unknown failure"
        if self.read_back_note:
            reason = f"{reason} [{self.read_back_note}]"
        return Capture(
            index=index,
            object_name=object_name,
            status=CaptureStatus.FAILED,
            goal_yaw_ticks=self.goal.yaw_ticks,
            goal_pitch_ticks=self.goal.pitch_ticks,
            yaw_ticks=yaw_ticks,
            pitch_ticks=pitch_ticks,
            reached_tolerance=move.reached_tolerance if move is not None else False,
            move_duration_s=move.duration_s if move is not None else self.timing.move_s,
            stamp_ns=time.time_ns(),
            points_m=np.zeros((0, 3), dtype=np.float32),
            failure_reason=reason,
            move_started_ns=self.move_started_ns,
        )


def geometry_from_motor_config(config: MotorRigConfig,
                               base: RigGeometry | None = None) -> RigGeometry:
    """The rig geometry with the motor IDs and position limits of the motor config (the
    schedule samples within these limits; they go into the session metadata)."""
    base = base or RigGeometry()
    return dataclasses.replace(
        base,
        yaw=dataclasses.replace(base.yaw, motor_id=config.yaw.motor_id,
                                min_ticks=config.yaw.min_position_ticks,
                                max_ticks=config.yaw.max_position_ticks),
        pitch=dataclasses.replace(base.pitch, motor_id=config.pitch.motor_id,
                                  min_ticks=config.pitch.min_position_ticks,
                                  max_ticks=config.pitch.max_position_ticks),
    )


def describe(exc: BaseException) -> str:
    """``TypeName: message`` for logs and failure reasons."""
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class Rig:
    """The two-axis manipulator and the depth camera, used one view at a time."""

    def __init__(
        self,
        bus: MotorBus,
        camera: DepthCamera,
        policy: RigPolicy | None = None,
        *,
        camera_factory: Callable[[], DepthCamera] | None = None,
        heartbeat: Callable[[], object] | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.bus = bus
        self.camera = camera
        self.policy = policy or RigPolicy()
        self._camera_factory = camera_factory
        self._heartbeat = heartbeat
        self._sleep = sleep
        self._motors_open = False
        self._camera_open = False
        self._connected = False
        self._aborting = False
        self.intrinsics: CameraIntrinsics | None = None
        #: The last (yaw, pitch) read from the encoders (connect, every move).
        self.last_read_back: tuple[int, int] | None = None

    # ---------------------------------------------------------------- lifecycle
    def connect(self) -> CameraIntrinsics:
        """Open the motors (apply and verify the settings) and the camera; grab one
        test frame so a dead camera is found before the first pose. Returns the depth
        stream's intrinsics. Raises :class:`RigError` naming the device that failed."""
        self._aborting = False
        try:
            self.bus.connect()
            self._motors_open = True
            self.bus.apply_settings()
            self.last_read_back = self.bus.read_positions()
        except MotorError as exc:
            raise RigError(f"motor bus: {describe(exc)}") from exc
        self._beat()
        try:
            self.camera.connect()
            self._camera_open = True
        except CameraError as exc:
            raise RigError(f"camera: {describe(exc)}") from exc
        self._beat()
        frame, failure, _, _ = self._grab()
        if frame is None:
            raise RigError(f"camera delivers no frame: {failure}")
        self.intrinsics = frame.intrinsics
        self._connected = True
        return frame.intrinsics

    def park(self) -> None:
        """Move to the park pose (errors are logged, not raised: used on the way out)."""
        if not self._motors_open:
            return
        try:
            self.bus.park()
        except MotorError as exc:
            log.warning("event=park_failed error=%r", describe(exc))

    def torque_off(self) -> None:
        if not self._motors_open:
            return
        try:
            self.bus.torque_off()
        except MotorError as exc:
            log.warning("event=torque_off_failed error=%r", describe(exc))

    def close(self, *, park: bool = True) -> None:
        """Park (unless ``park=False``, the fast abort path), torque off, close both
        devices. Idempotent; errors are logged so that both devices get closed.

        A bus whose ``close`` takes ``park=`` (:class:`DynamixelBus`) does it all in one
        call; a bare :class:`MotorBus` ``close()`` always parks."""
        self._connected = False
        if self._camera_open:
            self._camera_open = False
            try:
                self.camera.close()
            except CameraError as exc:
                log.warning("event=camera_close_failed error=%r", describe(exc))
        if self._motors_open:
            self._motors_open = False
            try:
                if "park" in inspect.signature(self.bus.close).parameters:
                    self.bus.close(park=park)  # type: ignore[call-arg]
                else:
                    self.bus.close()
            except MotorError as exc:
                log.warning("event=motor_close_failed error=%r", describe(exc))

    def __enter__(self) -> Rig:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def abort(self) -> None:
        """Cut the view in flight short: the driver aborts the move (if it supports
        ``abort()``), no further grab is tried. Safe to call from a signal handler; later
        views are refused until :meth:`connect` is called again."""
        self._aborting = True
        bus_abort = getattr(self.bus, "abort", None)
        if callable(bus_abort):
            bus_abort()

    @property
    def aborting(self) -> bool:
        return self._aborting

    # ---------------------------------------------------------------- one view
    def move(self, goal: Pose) -> MoveResult:
        """Move both axes to ``goal`` (raises MotorError after the driver's policy)."""
        return self.bus.move(goal.yaw_ticks, goal.pitch_ticks)

    def view(self, goal: Pose) -> ViewResult:
        """Move to ``goal``, settle, grab one frame. Never raises for device faults."""
        if not self._connected:
            raise RigError("rig is not connected: call connect() first")
        if self._aborting:
            return ViewResult(goal, None, None, time.time_ns(), ViewTiming(),
                              failure="aborted before the move", aborted=True,
                              read_back=self.last_read_back)
        move_started_ns = time.time_ns()
        t0 = time.perf_counter()
        try:
            move = self.move(goal)
        except MotorError as exc:
            reason = f"move to ({goal.yaw_ticks}, {goal.pitch_ticks}): {describe(exc)}"
            if self._aborting:
                return ViewResult(goal, None, None, move_started_ns,
                                  ViewTiming(move_s=time.perf_counter() - t0),
                                  failure=f"aborted: {reason}", aborted=True,
                                  read_back=self.last_read_back,
                                  read_back_note="aborted mid-move: recorded ticks are the "
                                                 "last read before the move")
            log.warning("event=move_failed yaw=%d pitch=%d error=%r",
                        goal.yaw_ticks, goal.pitch_ticks, describe(exc))
            elapsed = ViewTiming(move_s=time.perf_counter() - t0)
            if isinstance(exc, MoveTimeoutError):
                # the driver's last poll: where the axes were when it gave up
                self.last_read_back = (exc.result.yaw_ticks, exc.result.pitch_ticks)
                return ViewResult(goal, exc.result, None, move_started_ns, elapsed,
                                  failure=reason)
            read_back, note = self._read_back_after_failure()
            return ViewResult(goal, None, None, move_started_ns, elapsed, failure=reason,
                              read_back=read_back, read_back_note=note)
        self.last_read_back = (move.yaw_ticks, move.pitch_ticks)
        t1 = time.perf_counter()
        self._beat()
        if self._aborting:
            return ViewResult(goal, move, None, move_started_ns, ViewTiming(move_s=t1 - t0),
                              failure="aborted after the move", aborted=True)
        if self.policy.settle_s > 0:
            self._sleep(self.policy.settle_s)
        t2 = time.perf_counter()
        frame, failure, retries, reconnects = self._grab()
        t3 = time.perf_counter()
        timing = ViewTiming(move_s=t1 - t0, settle_s=t2 - t1, grab_s=t3 - t2)
        return ViewResult(goal, move, frame, move_started_ns, timing, failure=failure,
                          grab_retries=retries, camera_reconnects=reconnects,
                          aborted=frame is None and self._aborting)

    # ---------------------------------------------------------------- internals
    def _read_back_after_failure(self) -> tuple[tuple[int, int] | None, str]:
        """Positions after a move that raised: read once more; if the bus is silent, the
        last positions read before the failure, with a note saying so."""
        try:
            self.last_read_back = self.bus.read_positions()
            return self.last_read_back, ""
        except MotorError as exc:
            log.warning("event=read_back_failed error=%r", describe(exc))
            if self.last_read_back is None:
                return None, f"no position could be read back: {describe(exc)}"
            return self.last_read_back, (
                "positions not readable after the failure "
                f"({describe(exc)}); recorded ticks are the last read before it")

    def _beat(self) -> None:
        if self._heartbeat is not None:
            self._heartbeat()

    def _grab(self) -> tuple[DepthFrame | None, str, int, int]:
        """One frame with the retry/reconnect budget: (frame, failure, retries, reconnects)."""
        retries = 0
        reconnects = 0
        last = ""
        for connection in range(self.policy.camera_reconnects + 1):
            if self._aborting:
                break
            if connection > 0 or not self._camera_open:
                reconnects += 1
                log.warning("event=camera_reconnect attempt=%d last_error=%r", connection, last)
                try:
                    self.camera.close()
                except CameraError as exc:
                    log.debug("event=camera_close_failed error=%r", describe(exc))
                self._camera_open = False
                try:
                    if self._camera_factory is not None:
                        self.camera = self._camera_factory()
                    self.camera.connect()
                    self._camera_open = True
                except CameraError as exc:
                    last = f"reconnect: {describe(exc)}"
                    self._beat()
                    continue
            for attempt in range(self.policy.grab_attempts):
                if self._aborting:
                    break
                try:
                    frame = self.camera.capture()
                except CameraError as exc:
                    last = describe(exc)
                    self._beat()
                    if attempt + 1 < self.policy.grab_attempts:
                        retries += 1
                    log.info("event=grab_failed attempt=%d error=%r", attempt + 1, last)
                    if isinstance(exc, DeviceLostError | CameraStateError):
                        break  # a lost device will not come back without a reconnect
                    continue
                return frame, "", retries, reconnects
        if self._aborting:
            return None, f"aborted while grabbing (last error: {last or 'none'})", retries, \
                reconnects
        budget = (f"{self.policy.grab_attempts} grabs x "
                  f"{self.policy.camera_reconnects + 1} connections")
        return None, f"camera: {last} (after {budget})", retries, reconnects
