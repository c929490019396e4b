"""TUR, step 1: the kinematic transform of a camera-frame cloud into the object frame.

Everything comes from the :class:`recordings.rig.RigGeometry` recorded in the session's
files (``SessionMeta.rig``) and the read-back encoder ticks of the capture; the trainer
holds no rig constants. ``object_from_camera = object_from_rig(yaw, pitch) @
rig_from_camera``: see :mod:`recordings.rig` for the frames and angle conventions.

Unlike the paper's release, no per-cloud centroid is subtracted: that made the frame
depend on what each view happened to see (a view of one side of the object shifts its
centroid), whereas the recorded rig translation puts the object centre at the origin of
every view.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from recordings.rig import RigGeometry, transform_points


def kinematic_transform(
    rig: RigGeometry, yaw_ticks: float, pitch_ticks: float
) -> NDArray[np.float64]:
    """4x4 transform taking camera-frame points to the object frame at this pose."""
    return rig.object_from_camera(yaw_ticks, pitch_ticks)


def to_object_frame(
    points_camera_m: NDArray[np.floating[Any]],
    rig: RigGeometry,
    yaw_ticks: float,
    pitch_ticks: float,
) -> NDArray[np.float32]:
    """(N, 3) camera-frame cloud -> (N, 3) float32 object-frame cloud (kinematic only)."""
    T = kinematic_transform(rig, yaw_ticks, pitch_ticks)
    return apply(T, points_camera_m)


def apply(T: NDArray[np.float64], points: NDArray[np.floating[Any]]) -> NDArray[np.float32]:
    """Apply a 4x4 transform to an (N, 3) cloud (computed in float64, returned float32)."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"expected an (N, 3) cloud, got shape {pts.shape}")
    return transform_points(T, pts).astype(np.float32)


def camera_position_object_m(
    rig: RigGeometry, yaw_ticks: float, pitch_ticks: float
) -> NDArray[np.float64]:
    """The camera's optical centre in the object frame at this pose (for normals)."""
    return np.asarray(kinematic_transform(rig, yaw_ticks, pitch_ticks)[:3, 3])


def rotation_angle_deg(T: NDArray[np.float64]) -> float:
    """Rotation angle of the 3x3 part of a rigid transform, degrees."""
    c = (float(np.trace(T[:3, :3])) - 1.0) / 2.0
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def translation_m(T: NDArray[np.float64]) -> float:
    """Length of the translation of a rigid transform, metres."""
    return float(np.linalg.norm(T[:3, 3]))


def invert(T: NDArray[np.float64]) -> NDArray[np.float64]:
    """Inverse of a rigid 4x4 transform (exact for rotations, no general inverse)."""
    R = T[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out
