"""TUR transform: camera frame -> object frame from the rig recorded in the files."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from recordings.rig import AxisConvention, RigGeometry, transform_points
from trainer.tur.transform import (
    apply,
    camera_position_object_m,
    invert,
    kinematic_transform,
    rotation_angle_deg,
    to_object_frame,
    translation_m,
)

# A rig unlike the default one: the trainer must take every number from it.
ODD_RIG = RigGeometry(
    yaw=AxisConvention("yaw", 2, "y", +1, ticks_per_rev=4096, zero_ticks=1000),
    pitch=AxisConvention("pitch", 1, "x", -1, min_ticks=1100, max_ticks=3000),
    camera_to_rig_translation_m=(0.02, -0.01, 0.55),
)


@pytest.mark.parametrize("rig", [RigGeometry(), ODD_RIG], ids=["default", "odd"])
def test_object_point_from_two_poses_agrees_within_encoder_resolution(rig: RigGeometry) -> None:
    rng = np.random.default_rng(3)
    tick_rad = 2 * math.pi / rig.yaw.ticks_per_rev
    q = np.array([[0.04, -0.03, 0.05]])  # a point on the object, object frame
    estimates = []
    for _ in range(12):
        # the true (continuous) pose; the encoder reports it rounded to whole ticks
        yaw_true = rng.uniform(rig.yaw.min_ticks, rig.yaw.max_ticks)
        pitch_true = rng.uniform(rig.pitch.min_ticks, rig.pitch.max_ticks)
        seen = transform_points(rig.camera_from_object(yaw_true, pitch_true), q)
        est = to_object_frame(seen, rig, round(yaw_true), round(pitch_true))
        estimates.append(est[0].astype(np.float64))
    # half a tick on each axis moves a point at radius |q| by at most |q| * tick/2 * sqrt(2)
    bound = float(np.linalg.norm(q)) * tick_rad / 2 * math.sqrt(2) + 1e-6
    for e in estimates:
        assert np.linalg.norm(e - q[0]) <= bound
    spread = max(np.linalg.norm(a - b) for a in estimates for b in estimates)
    assert spread <= 2 * bound
    assert spread > 0  # the poses really were different and rounded


def test_matches_the_original_release_convention_independently() -> None:
    """p_obj = R_y(-yaw) R_x(+pitch) (R_y(pi) p_cam + t), angle = (tick - 2048) 2 pi / 4096."""
    rig = RigGeometry()
    rng = np.random.default_rng(0)
    t = np.array([0.011, 0.0, 0.58])
    pts = rng.normal(0, 0.05, (50, 3)) + t
    for yaw, pitch in [(0, 1024), (2048, 2048), (4095, 3072), (1234, 2500)]:
        ya = (yaw - 2048) * 2 * math.pi / 4096
        pa = (pitch - 2048) * 2 * math.pi / 4096
        rig_pts = Rotation.from_euler("y", math.pi).apply(pts) + t
        expected = (Rotation.from_euler("y", -ya) * Rotation.from_euler("x", pa)).apply(rig_pts)
        got = to_object_frame(pts.astype(np.float32), rig, yaw, pitch)
        np.testing.assert_allclose(got, expected, atol=1e-6)


def test_transform_depends_on_the_recorded_rig() -> None:
    pts = np.array([[0.0, 0.0, 0.55]], dtype=np.float32)
    a = to_object_frame(pts, RigGeometry(), 1500, 2100)
    b = to_object_frame(pts, ODD_RIG, 1500, 2100)
    assert np.linalg.norm(a - b) > 0.01


def test_object_centre_maps_to_origin_and_camera_position() -> None:
    rig = ODD_RIG
    centre = rig.object_centre_camera_m()[None, :]
    for yaw, pitch in [(0, 1100), (3000, 2900)]:
        np.testing.assert_allclose(to_object_frame(centre, rig, yaw, pitch), 0.0, atol=1e-6)
        cam = camera_position_object_m(rig, yaw, pitch)
        assert np.linalg.norm(cam) == pytest.approx(np.linalg.norm(centre), rel=1e-9)


def test_helpers() -> None:
    T = kinematic_transform(RigGeometry(), 700, 1800)
    np.testing.assert_allclose(invert(T) @ T, np.eye(4), atol=1e-12)
    assert rotation_angle_deg(np.eye(4)) == 0.0
    R = np.eye(4)
    R[:3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    R[:3, 3] = [0.003, 0.004, 0.0]
    assert rotation_angle_deg(R) == pytest.approx(30.0)
    assert translation_m(R) == pytest.approx(0.005)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        apply(T, np.zeros((4, 2)))
