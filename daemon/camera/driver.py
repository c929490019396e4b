"""The lifecycle and recovery policy shared by the real and the simulated D415.

:class:`CameraDriver` implements :class:`daemon.camera.base.DepthCamera` once:
``connect()`` / ``capture()`` / ``close()``, the same preconditions
(:class:`CameraStateError`), frame-timeout retries, device-loss detection, reconnect
(with ``hardware_reset`` when the device is still on the bus) within a bounded budget,
then a typed error. Subclasses only say where frames come from (five small hooks).
"""

from __future__ import annotations

import logging
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Self

from daemon.camera.base import DepthFrame
from daemon.camera.config import CameraConfig
from daemon.camera.errors import CameraStateError, DeviceLostError, FrameTimeoutError
from daemon.camera.processing import DepthProcessor
from daemon.errors import CameraError
from recordings.rig import RigGeometry
from recordings.types import CameraIntrinsics

log = logging.getLogger(__name__)


@dataclass
class CameraStats:
    """Counters since construction (for status output, logs and tests)."""

    captures: int = 0
    frames: int = 0
    frame_timeouts: int = 0
    reconnects: int = 0
    hardware_resets: int = 0
    device_losses: int = 0


class _NoFramesError(Exception):
    """Internal: a frame wait failed ``timeouts`` times in a row."""

    def __init__(self, timeouts: int) -> None:
        super().__init__(timeouts)
        self.timeouts = timeouts


class CameraDriver(ABC):
    """Base of :class:`RealSenseCamera` and :class:`SimCamera` (not used directly)."""

    poll_interval_s: float = 0.25

    def __init__(self, config: CameraConfig, rig: RigGeometry) -> None:
        self.config = config
        self.rig = rig
        self.stats = CameraStats()
        self._state = "new"  # new -> connected -> closed
        self._source_open = False
        self._processor: DepthProcessor | None = None
        self._intrinsics: CameraIntrinsics | None = None

    # ------------------------------------------------------------------ hooks
    @abstractmethod
    def _open_source(self) -> None:
        """Open the frame source and set ``self._intrinsics`` (raise CameraError)."""

    @abstractmethod
    def _close_source(self) -> None:
        """Stop and release the frame source (must not raise)."""

    @abstractmethod
    def _wait_frame(self, timeout_ms: int) -> Any | None:
        """Next raw depth frame (``rs.depth_frame``), or None on a timeout."""

    @abstractmethod
    def _device_present(self) -> bool:
        """Is the device (still) there?"""

    @property
    @abstractmethod
    def serial(self) -> str:
        """Serial number of the camera in use (or the one asked for)."""

    def _reset_device(self) -> bool:
        """Reset a device that is present but not streaming; True if a reset was sent."""
        return False

    def _discard(self, n: int) -> None:
        """Drop ``n`` frames (warm-up, frames queued during the move)."""
        for _ in range(n):
            self._next_frame()

    def _begin_capture(self) -> None:  # noqa: B027 - an optional hook
        """Called at the start of every capture attempt."""

    # ------------------------------------------------------------- lifecycle
    @property
    def connected(self) -> bool:
        return self._state == "connected"

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """Intrinsics of the raw depth stream (after :meth:`connect`)."""
        if self._intrinsics is None:
            raise CameraStateError("camera intrinsics are known only after connect()")
        return self._intrinsics

    def connect(self) -> None:
        """Open the camera, apply settings, drop the warm-up frames (idempotent)."""
        if self._state == "closed":
            raise CameraStateError("camera was closed; create a new one to reconnect")
        if self._state == "connected":
            return
        self._processor = DepthProcessor(self.config, self.rig)
        self._open_source()
        self._source_open = True
        try:
            self._discard(self.config.capture.warmup_frames)
        except _NoFramesError as exc:
            self._close_quietly()
            raise FrameTimeoutError(exc.timeouts, self.config.capture.frame_timeout_ms,
                                    0) from None
        self._state = "connected"
        log.info("camera %s connected: %dx%d", self.serial, self.intrinsics.width,
                 self.intrinsics.height)

    def capture(self) -> DepthFrame:
        """One view: settle, grab ``frames_per_capture`` frames, filter, cloud, crop."""
        if self._state != "connected":
            raise CameraStateError(f"capture() needs a connected camera (state: {self._state})")
        cap = self.config.capture
        attempts = 0
        timeouts = 0
        while True:
            lost = False
            if self._source_open:
                try:
                    return self._capture_once()
                except _NoFramesError as exc:
                    timeouts += exc.timeouts
                    lost = not self._device_present()
            else:
                lost = not self._device_present()
            if lost:
                self.stats.device_losses += 1
            if attempts >= cap.reconnect_budget:
                if lost:
                    raise DeviceLostError(self.serial, attempts, cap.reconnect_wait_s)
                raise FrameTimeoutError(timeouts, cap.frame_timeout_ms, attempts)
            attempts += 1
            self._reconnect(lost)

    def close(self) -> None:
        """Stop streaming and release the camera (idempotent)."""
        if self._state == "connected" or self._source_open:
            self._close_quietly()
        self._state = "closed"

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -------------------------------------------------------------- internals
    def _capture_once(self) -> DepthFrame:
        assert self._processor is not None
        self._begin_capture()
        self._discard(self.config.capture.settle_frames)
        frames = [self._next_frame() for _ in range(self.config.capture.frames_per_capture)]
        frame = self._processor.process(frames, time.time_ns())
        self.stats.captures += 1
        return frame

    def _next_frame(self) -> Any:
        cap = self.config.capture
        for attempt in range(cap.frame_retries + 1):
            frame = self._wait_frame(cap.frame_timeout_ms)
            if frame is not None:
                self.stats.frames += 1
                return frame
            self.stats.frame_timeouts += 1
            log.warning("camera %s: no frame within %d ms (wait %d of %d)", self.serial,
                        cap.frame_timeout_ms, attempt + 1, cap.frame_retries + 1)
        raise _NoFramesError(cap.frame_retries + 1)

    def _close_quietly(self) -> None:
        try:
            self._close_source()
        except Exception:  # a dying device may throw on stop; the source is gone anyway
            log.debug("error while closing camera source", exc_info=True)
        self._source_open = False

    def _reconnect(self, lost: bool) -> None:
        cap = self.config.capture
        self.stats.reconnects += 1
        log.warning("camera %s %s; reconnecting", self.serial,
                    "lost" if lost else "not streaming")
        self._close_quietly()
        if not lost and self._reset_device():
            self.stats.hardware_resets += 1
        deadline = time.monotonic() + cap.reconnect_wait_s
        while not self._device_present():
            if time.monotonic() >= deadline:
                log.warning("camera %s did not come back within %g s", self.serial,
                            cap.reconnect_wait_s)
                return
            time.sleep(self.poll_interval_s)
        try:
            self._open_source()
            self._source_open = True
            self._discard(cap.warmup_frames)
        except (CameraError, _NoFramesError) as exc:
            log.warning("camera %s: reconnect failed: %s", self.serial, exc)
            self._close_quietly()
