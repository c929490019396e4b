"""The discrete action space: yaw x pitch buckets over the motor ranges.

Buckets are defined by angle, so yaw wraps around: ticks 0 and 4096 (the same angle)
fall in the same bucket. Action index = ``n_pitch * yaw_bucket + pitch_bucket``
(yaw-major, as in the paper's release).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from recordings.poses import BucketGrid
from recordings.rig import AxisConvention, RigGeometry
from trainer.errors import ConfigError


@dataclass(frozen=True)
class ActionGrid:
    """``n_yaw`` x ``n_pitch`` buckets; yaw over the full turn, pitch over its limits."""

    n_yaw: int = 20
    n_pitch: int = 10
    rig: RigGeometry = field(default_factory=RigGeometry)

    def __post_init__(self) -> None:
        if self.n_yaw < 1 or self.n_pitch < 1:
            raise ConfigError(f"bucket counts must be >= 1, got n_yaw={self.n_yaw}, "
                              f"n_pitch={self.n_pitch}")

    @property
    def n_actions(self) -> int:
        return self.n_yaw * self.n_pitch

    @property
    def yaw_axis(self) -> AxisConvention:
        return self.rig.yaw

    @property
    def pitch_axis(self) -> AxisConvention:
        return self.rig.pitch

    # ------------------------------------------------------------- indices
    def index(self, yaw_bucket: int, pitch_bucket: int) -> int:
        return self.n_pitch * yaw_bucket + pitch_bucket

    def split(self, action: int) -> tuple[int, int]:
        """Action index -> (yaw_bucket, pitch_bucket)."""
        if not 0 <= action < self.n_actions:
            raise ConfigError(f"action {action} outside 0..{self.n_actions - 1}")
        return divmod(action, self.n_pitch)

    # ------------------------------------------------------------- buckets
    def _yaw_start_rad(self) -> float:
        return self.yaw_axis.angle_rad(self.yaw_axis.min_ticks)

    def _buckets(self) -> BucketGrid:
        """The shared bucket arithmetic (recordings.poses.BucketGrid)."""
        return BucketGrid.from_rig(self.rig, self.n_yaw, self.n_pitch)

    def yaw_bucket(self, yaw_ticks: float) -> int:
        """Bucket of a yaw reading, by angle (wraps around the full turn)."""
        return self._buckets().yaw_bucket(yaw_ticks)

    def pitch_bucket(self, pitch_ticks: float) -> int | None:
        """Bucket of a pitch reading within its limits; None outside them."""
        return self._buckets().pitch_bucket(pitch_ticks)

    def bucket_of(self, yaw_ticks: float, pitch_ticks: float) -> int | None:
        """Action index of a pose, or None when the pitch is outside its limits."""
        return self._buckets().bucket_of(yaw_ticks, pitch_ticks)

    def centre_angles_rad(self, action: int) -> tuple[float, float]:
        """(yaw, pitch) angle of a bucket's centre, radians (axis angle, unsigned)."""
        yi, pj = self.split(action)
        yaw = self._yaw_start_rad() + (yi + 0.5) * 2 * math.pi / self.n_yaw
        yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
        lo = self.pitch_axis.angle_rad(self.pitch_axis.min_ticks)
        hi = self.pitch_axis.angle_rad(self.pitch_axis.max_ticks)
        pitch = lo + (pj + 0.5) * (hi - lo) / self.n_pitch
        return yaw, pitch

    def centre_ticks(self, action: int) -> tuple[int, int]:
        """Motor ticks of a bucket's centre (yaw within 0..ticks_per_rev-1)."""
        yaw, pitch = self.centre_angles_rad(action)
        yt = self.yaw_axis.ticks(yaw) % self.yaw_axis.ticks_per_rev
        return yt, self.pitch_axis.ticks(pitch)

    # ------------------------------------------------------------- geometry
    def view_direction(self, yaw_ticks: float, pitch_ticks: float) -> NDArray[np.float64]:
        """Unit optical axis of the camera in the object frame at this pose."""
        T = self.rig.object_from_camera(yaw_ticks, pitch_ticks)
        d = T[:3, :3] @ np.array([0.0, 0.0, 1.0])
        return np.asarray(d / np.linalg.norm(d))

    def angular_difference_deg(self, a: int, b: int) -> float:
        """Angle between the viewing directions of two buckets' centres, degrees."""
        da = self.view_direction(*self.centre_ticks(a))
        db = self.view_direction(*self.centre_ticks(b))
        return math.degrees(math.acos(float(np.clip(da @ db, -1.0, 1.0))))
