"""Invariants of the rig geometry contract."""

from __future__ import annotations

import math

import numpy as np
import pytest

from recordings.rig import AxisConvention, RigGeometry, RigGeometryError, transform_points


def test_object_centre_in_camera_frame() -> None:
    rig = RigGeometry()
    np.testing.assert_allclose(rig.object_centre_camera_m(), [0.011, 0.0, 0.58], atol=1e-12)


def test_tick_angle_conventions() -> None:
    rig = RigGeometry()
    assert rig.yaw.angle_rad(2048) == 0.0
    assert rig.pitch.angle_rad(1024) == pytest.approx(-math.pi / 2)
    assert rig.pitch.angle_rad(3072) == pytest.approx(math.pi / 2)
    for t in (0, 1, 1024, 2048, 4095):
        assert rig.yaw.ticks(rig.yaw.angle_rad(t)) == t


def test_transforms_are_rigid_and_inverse() -> None:
    rig = RigGeometry()
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(50, 3))
    for yaw, pitch in [(0, 1024), (2048, 2048), (3000, 2900), (1234, 1500)]:
        T = rig.object_from_camera(yaw, pitch)
        R = T[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        back = transform_points(rig.camera_from_object(yaw, pitch), transform_points(T, pts))
        np.testing.assert_allclose(back, pts, atol=1e-12)


def test_yaw_full_turn_is_identity() -> None:
    rig = RigGeometry()
    np.testing.assert_allclose(
        rig.object_from_camera(0, 2000), rig.object_from_camera(4096, 2000), atol=1e-12
    )


def test_object_point_seen_from_two_poses_maps_back() -> None:
    rig = RigGeometry()
    p_obj = np.array([[0.03, -0.02, 0.05]])
    for pose in [(100, 1100), (2500, 2600)]:
        p_cam = transform_points(rig.camera_from_object(*pose), p_obj)
        np.testing.assert_allclose(transform_points(rig.object_from_camera(*pose), p_cam), p_obj,
                                   atol=1e-12)


def test_json_round_trip_and_errors() -> None:
    rig = RigGeometry(crop_half_extent_m=0.12)
    assert RigGeometry.from_json(rig.to_json()) == rig
    with pytest.raises(RigGeometryError, match="not JSON"):
        RigGeometry.from_json("{nope")
    with pytest.raises(RigGeometryError, match="malformed"):
        RigGeometry.from_json("{}")


def test_axis_convention_defaults() -> None:
    a = AxisConvention("yaw", 2, "y", -1)
    assert (a.ticks_per_rev, a.zero_ticks) == (4096, 2048)
