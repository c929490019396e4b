"""Rig geometry and angle conventions: the single source of truth.

Both the daemon (which writes it into every session's metadata, and whose simulated
camera renders the object with it) and the trainer (which reads it back from the
files, never from constants) use this module.

Frames
------
* ``camera``: the RealSense optical frame (x right, y down, z forward), metres.
* ``rig``: origin at the object centre (the intersection of both motor axes), obtained
  from the camera frame by a rotation of pi about the camera Y axis and a translation
  ``camera_to_rig_translation_m`` (0.011, 0, 0.58): ``p_rig = R_y(pi) @ p_cam + t``.
  The object centre therefore sits at camera coordinates (0.011, 0, 0.58).
* ``object``: fixed to the object. The manipulator turns the object; a point seen in
  the rig frame at encoder pose (yaw, pitch) maps into the object frame by
  ``p_obj = R_y(yaw_sign * yaw) @ R_x(pitch_sign * pitch) @ p_rig``
  (pitch about X first, then yaw about Y; the original release's convention with
  yaw_sign = -1, pitch_sign = +1).

Angles
------
``angle_rad = (ticks - zero_ticks) * 2*pi / ticks_per_rev`` on both axes. With the
XL430's 4096 ticks per revolution and zero at 2048, tick 2048 is 0 rad and the pitch
limits 1024..3072 are -pi/2..pi/2.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

RIG_GEOMETRY_VERSION = 1


class RigGeometryError(ValueError):
    """Raised when rig geometry metadata is missing or malformed."""


def rot_x(angle_rad: float) -> NDArray[np.float64]:
    """3x3 rotation about X by ``angle_rad``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad: float) -> NDArray[np.float64]:
    """3x3 rotation about Y by ``angle_rad``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True)
class AxisConvention:
    """How one motor's encoder ticks map to an angle of the object."""

    name: str  # "yaw" or "pitch"
    motor_id: int
    rotation_axis: str  # "x" or "y", in the rig frame
    sign: int  # +1 or -1
    ticks_per_rev: int = 4096
    zero_ticks: int = 2048
    min_ticks: int = 0
    max_ticks: int = 4095

    def angle_rad(self, ticks: float) -> float:
        """Encoder ticks to the axis angle in radians (not yet signed)."""
        return (float(ticks) - self.zero_ticks) * 2.0 * math.pi / self.ticks_per_rev

    def ticks(self, angle_rad: float) -> int:
        """Axis angle in radians to the nearest encoder tick."""
        return round(angle_rad * self.ticks_per_rev / (2.0 * math.pi) + self.zero_ticks)


@dataclass(frozen=True)
class RigGeometry:
    """Geometry of the rig as recorded in every session's metadata."""

    yaw: AxisConvention = field(
        default_factory=lambda: AxisConvention("yaw", 2, "y", -1, min_ticks=0, max_ticks=4095)
    )
    pitch: AxisConvention = field(
        default_factory=lambda: AxisConvention(
            "pitch", 1, "x", +1, min_ticks=1024, max_ticks=3072
        )
    )
    camera_to_rig_rotation_axis: str = "y"
    camera_to_rig_rotation_rad: float = math.pi
    camera_to_rig_translation_m: tuple[float, float, float] = (0.011, 0.0, 0.58)
    crop_half_extent_m: float = 0.1
    version: int = RIG_GEOMETRY_VERSION

    # ----------------------------------------------------------------- transforms
    def rig_from_camera(self) -> NDArray[np.float64]:
        """4x4 homogeneous transform taking camera-frame points to the rig frame."""
        axis_rot = rot_y if self.camera_to_rig_rotation_axis == "y" else rot_x
        T = np.eye(4)
        T[:3, :3] = axis_rot(self.camera_to_rig_rotation_rad)
        T[:3, 3] = self.camera_to_rig_translation_m
        return T

    def object_from_rig(self, yaw_ticks: float, pitch_ticks: float) -> NDArray[np.float64]:
        """4x4 transform taking rig-frame points to the object frame at this pose."""
        R = self._axis_rot(self.yaw, yaw_ticks) @ self._axis_rot(self.pitch, pitch_ticks)
        T = np.eye(4)
        T[:3, :3] = R
        return T

    def object_from_camera(self, yaw_ticks: float, pitch_ticks: float) -> NDArray[np.float64]:
        """4x4 transform taking camera-frame points to the object frame at this pose."""
        return self.object_from_rig(yaw_ticks, pitch_ticks) @ self.rig_from_camera()

    def camera_from_object(self, yaw_ticks: float, pitch_ticks: float) -> NDArray[np.float64]:
        """Inverse of :meth:`object_from_camera` (used to render the object)."""
        T = np.linalg.inv(self.object_from_camera(yaw_ticks, pitch_ticks))
        return np.asarray(T, dtype=np.float64)

    def object_centre_camera_m(self) -> NDArray[np.float64]:
        """Object centre (rig origin) in camera coordinates, metres."""
        return np.asarray(np.linalg.inv(self.rig_from_camera())[:3, 3], dtype=np.float64)

    @staticmethod
    def _axis_rot(axis: AxisConvention, ticks: float) -> NDArray[np.float64]:
        angle = axis.sign * axis.angle_rad(ticks)
        return rot_y(angle) if axis.rotation_axis == "y" else rot_x(angle)

    # ------------------------------------------------------------ serialisation
    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RigGeometry:
        try:
            return cls(
                yaw=AxisConvention(**data["yaw"]),
                pitch=AxisConvention(**data["pitch"]),
                camera_to_rig_rotation_axis=str(data["camera_to_rig_rotation_axis"]),
                camera_to_rig_rotation_rad=float(data["camera_to_rig_rotation_rad"]),
                camera_to_rig_translation_m=tuple(  # type: ignore[arg-type]
                    float(v) for v in data["camera_to_rig_translation_m"]
                ),
                crop_half_extent_m=float(data["crop_half_extent_m"]),
                version=int(data.get("version", RIG_GEOMETRY_VERSION)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise RigGeometryError(f"malformed rig geometry metadata: {exc!r}") from exc

    @classmethod
    def from_json(cls, text: str) -> RigGeometry:
        try:
            return cls.from_dict(json.loads(text))
        except json.JSONDecodeError as exc:
            raise RigGeometryError(f"rig geometry metadata is not JSON: {exc}") from exc


def transform_points(
    T: NDArray[np.float64], points: NDArray[np.floating[Any]]
) -> NDArray[np.float64]:
    """Apply a 4x4 homogeneous transform to an (N, 3) array."""
    pts = np.asarray(points, dtype=np.float64)
    return np.asarray(pts @ T[:3, :3].T + T[:3, 3])
