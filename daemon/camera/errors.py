"""Typed camera errors, all under :class:`daemon.errors.CameraError`.

The real (:mod:`daemon.camera.realsense`) and simulated (:mod:`daemon.sim.camera`)
cameras raise exactly these, with messages a person can act on.
"""

from __future__ import annotations

from collections.abc import Sequence

from daemon.errors import CameraError

D415_USB_ID = "8086:0ad3"

USB_HINT = (
    "Check that the D415 is plugged into a USB 3 port with a USB 3 cable (on USB 2 the "
    f"1280x720 depth stream is unavailable and the camera may drop off the bus), that "
    f"`lsusb` lists {D415_USB_ID}, that the librealsense udev rules "
    "(99-realsense-libusb.rules) are installed so this user may open it, and that no "
    "other program (realsense-viewer, another daemon) holds the camera."
)


class CameraNotFoundError(CameraError):
    """No matching camera on the bus (or the recorded file to play back is missing)."""

    def __init__(self, serials_seen: Sequence[str], wanted: str | None = None,
                 detail: str = "") -> None:
        self.serials_seen = tuple(serials_seen)
        self.wanted = wanted
        seen = ", ".join(self.serials_seen) if self.serials_seen else "none"
        if detail:
            msg = detail
        elif wanted is None:
            msg = f"no Intel RealSense camera found (serial numbers seen: {seen}). {USB_HINT}"
        else:
            msg = (
                f"RealSense camera with serial number {wanted!r} not found "
                f"(serial numbers seen: {seen}). {USB_HINT}"
            )
        super().__init__(msg)


class FrameTimeoutError(CameraError):
    """Frames stopped arriving and the retry/reconnect budget is spent."""

    def __init__(self, timeouts: int, timeout_ms: int, reconnects: int) -> None:
        self.timeouts = timeouts
        self.timeout_ms = timeout_ms
        self.reconnects = reconnects
        super().__init__(
            f"no depth frame after {timeouts} waits of {timeout_ms} ms and {reconnects} "
            "reconnect(s); the camera is present but not streaming"
        )


class DeviceLostError(CameraError):
    """The camera disappeared from the bus and did not come back within the budget."""

    def __init__(self, serial: str, reconnects: int, wait_s: float) -> None:
        self.serial = serial
        self.reconnects = reconnects
        super().__init__(
            f"camera {serial} was lost and did not come back after {reconnects} reconnect "
            f"attempt(s) of {wait_s:g} s. {USB_HINT}"
        )


class CameraStateError(CameraError):
    """An operation was called in the wrong lifecycle state (e.g. capture before connect)."""


class CameraSetupError(CameraError):
    """The camera is there but refused the configured stream or settings."""
