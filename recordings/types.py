"""Typed records of the recording format (the daemon <-> trainer contract).

These are the objects the writer takes and the reader yields. Units are in the
names: ``_m`` metres, ``_ticks`` encoder ticks, ``_ns`` nanoseconds since the Unix
epoch, ``_s`` seconds.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from recordings.rig import RigGeometry


class CaptureStatus(enum.Enum):
    """Outcome of one planned pose."""

    OK = "ok"
    FAILED = "failed"  # recorded, not silently skipped: the pose failed after retries


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of the depth stream (as in sensor_msgs/CameraInfo)."""

    width: int
    height: int
    fx: float
    fy: float
    ppx: float
    ppy: float
    distortion_model: str = "plumb_bob"
    coeffs: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    depth_scale_m: float = 0.001  # metres per z16 unit


@dataclass(frozen=True)
class SessionMeta:
    """Session-level metadata: everything the trainer needs besides the captures."""

    object_name: str
    seed: int
    planned_poses: int
    software_version: str
    format_version: int
    rig: RigGeometry = field(default_factory=RigGeometry)
    intrinsics: CameraIntrinsics | None = None
    schedule: str = "uniform"  # pose schedule name ("uniform" or "stratified")
    session_id: str = ""
    started_ns: int = 0
    extra: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Capture:
    """One planned pose: its move, and (if OK) its depth frame and cropped cloud."""

    index: int
    object_name: str
    status: CaptureStatus
    goal_yaw_ticks: int
    goal_pitch_ticks: int
    yaw_ticks: int  # read back after the move (this is the pose to use)
    pitch_ticks: int
    reached_tolerance: bool
    move_duration_s: float
    stamp_ns: int
    points_m: NDArray[np.float32]  # (N, 3) float32, camera frame, cropped; (0, 3) if failed
    depth: NDArray[np.uint16] | None = None  # (H, W) z16, raw depth frame
    intrinsics: CameraIntrinsics | None = None
    failure_reason: str = ""
    move_started_ns: int = 0

    @property
    def ok(self) -> bool:
        return self.status is CaptureStatus.OK
