"""ICP with its acceptance check, on simulated views of an asymmetric block."""

from __future__ import annotations

import numpy as np
import pytest

from trainer.actions import ActionGrid
from trainer.errors import ConfigError
from trainer.testing.rig import PinholeCamera, SyntheticRig, block_with_hole, pose_error, torus
from trainer.tur.registration import PreparedCloud, RegistrationConfig, prepare, register
from trainer.tur.transform import (
    camera_position_object_m,
    rotation_angle_deg,
    to_object_frame,
    translation_m,
)

GRID = ActionGrid()
CFG = RegistrationConfig()


@pytest.fixture(scope="module")
def block() -> SyntheticRig:
    return SyntheticRig(block_with_hole(), camera=PinholeCamera(stride=3))


def prepared_view(
    scene: SyntheticRig, action: int, rng: np.random.Generator, error: np.ndarray | None = None
) -> PreparedCloud:
    yaw, pitch = GRID.centre_ticks(action)
    pts = to_object_frame(scene.render(yaw, pitch, rng, error), scene.rig, yaw, pitch)
    return prepare(pts, CFG, camera_position_object_m(scene.rig, yaw, pitch))


@pytest.mark.parametrize(
    ("deg", "mm", "other"), [(3.0, 3.0, (4, 4)), (4.0, 2.0, (3, 5)), (2.0, 5.0, (4, 5))]
)
def test_icp_recovers_an_injected_pose_error(
    block: SyntheticRig, deg: float, mm: float, other: tuple[int, int]
) -> None:
    rng = np.random.default_rng(int(deg * 10 + mm))
    target = prepared_view(block, GRID.index(3, 4), rng)
    E = pose_error(deg, mm * 1e-3, rng)
    source = prepared_view(block, GRID.index(*other), rng, E)
    out = register(source, target, CFG)
    assert out.accepted, out.reason
    residual = out.transformation @ E  # identity for a perfect registration
    assert rotation_angle_deg(residual) < 0.5
    assert translation_m(residual) < 0.0005
    assert out.correction_deg == pytest.approx(deg, abs=0.6)
    assert out.fitness > 0.6 and out.inlier_rmse_m < 0.002


def test_pure_noise_is_rejected(block: SyntheticRig) -> None:
    rng = np.random.default_rng(5)
    target = prepared_view(block, GRID.index(3, 4), rng)
    h = block.rig.crop_half_extent_m
    noise = prepare(rng.uniform(-h, h, (len(target), 3)), CFG)
    out = register(noise, target, CFG)
    assert not out.accepted
    assert "fitness" in out.reason
    np.testing.assert_array_equal(out.transformation, np.eye(4))  # the fallback


def test_a_different_object_is_rejected(block: SyntheticRig) -> None:
    rng = np.random.default_rng(6)
    target = prepared_view(block, GRID.index(3, 4), rng)
    ring = SyntheticRig(torus(), camera=PinholeCamera(stride=3))
    out = register(prepared_view(ring, GRID.index(4, 4), rng), target, CFG)
    assert not out.accepted, out


def test_a_large_jump_is_rejected_and_init_is_the_fallback(block: SyntheticRig) -> None:
    rng = np.random.default_rng(7)
    target = prepared_view(block, GRID.index(3, 4), rng)
    source = prepared_view(block, GRID.index(4, 4), rng, pose_error(3.0, 0.003, rng))
    strict = RegistrationConfig(max_correction_deg=0.5, max_correction_m=0.0005)
    init = pose_error(0.1, 0.0001, rng)
    out = register(source, target, strict, init=init)
    assert not out.accepted and "correction" in out.reason
    np.testing.assert_array_equal(out.transformation, init)


def test_too_few_points_and_missing_normals() -> None:
    few = prepare(np.zeros((10, 3)), CFG)
    out = register(few, few, CFG)
    assert not out.accepted and "too few points" in out.reason
    from trainer.tur.registration import to_o3d

    pts = np.random.default_rng(0).normal(0, 0.02, (500, 3))
    with pytest.raises(ConfigError, match="normals"):
        register(prepare(pts, CFG), PreparedCloud(to_o3d(pts)), CFG)


def test_transformed_copy_rotates_normals(block: SyntheticRig) -> None:
    rng = np.random.default_rng(8)
    p = prepared_view(block, GRID.index(2, 2), rng)
    T = pose_error(30.0, 0.01, rng)
    q = p.transformed(T)
    np.testing.assert_allclose(
        np.asarray(q.pcd.normals), np.asarray(p.pcd.normals) @ T[:3, :3].T, atol=1e-9
    )
    np.testing.assert_allclose(q.points, p.points @ T[:3, :3].T + T[:3, 3], atol=1e-9)
    assert len(q) == len(p)


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="max_correspondence_m"):
        RegistrationConfig(max_correspondence_m=0)
    with pytest.raises(ConfigError, match="min_fitness"):
        RegistrationConfig(min_fitness=1.5)
    with pytest.raises(ConfigError, match="max_iterations"):
        RegistrationConfig(max_iterations=0)


def test_information_matrix_agrees_with_open3d(block: SyntheticRig) -> None:
    from trainer.tur.registration import information_matrix_open3d

    rng = np.random.default_rng(9)
    target = prepared_view(block, GRID.index(3, 4), rng)
    source = prepared_view(block, GRID.index(4, 4), rng, pose_error(2.0, 0.002, rng))
    out = register(source, target, CFG)
    assert out.accepted and out.information is not None
    ref = information_matrix_open3d(source, target, CFG.check_distance_m, out.transformation)
    np.testing.assert_allclose(out.information, ref, rtol=1e-3, atol=1e-6 * np.abs(ref).max())
    np.testing.assert_allclose(out.information, out.information.T)
    assert np.all(np.linalg.eigvalsh(out.information) > 0)


def test_points_on_the_yaw_axis_are_left_out_of_the_registration_cloud() -> None:
    from trainer.tur.registration import axis_mask

    rng = np.random.default_rng(10)
    body = rng.uniform(-0.05, 0.05, (2000, 3))
    rod = np.c_[rng.normal(0, 0.001, 300), rng.uniform(-0.1, -0.05, 300), rng.normal(0, 0.001, 300)]
    pts = np.concatenate([body, rod])
    keep = axis_mask(pts, "y", 0.005)
    assert not keep[2000:].any()  # the whole rod
    near = np.hypot(body[:, 0], body[:, 2]) <= 0.005
    np.testing.assert_array_equal(keep[:2000], ~near)
    no_voxel = RegistrationConfig(icp_voxel_m=None)
    assert len(prepare(pts, no_voxel, exclude_axis="y")) == int(keep.sum())
    assert len(prepare(pts, no_voxel)) == len(pts)
    off = RegistrationConfig(icp_voxel_m=None, exclude_axis_radius_m=None)
    assert len(prepare(pts, off, exclude_axis="y")) == len(pts)
    with pytest.raises(ConfigError, match="axis"):
        axis_mask(pts, "w", 0.005)


def test_acceptance_check_agrees_with_a_kd_tree_search(block: SyntheticRig) -> None:
    from trainer.tur.registration import check_alignment

    rng = np.random.default_rng(12)
    target = prepared_view(block, GRID.index(3, 4), rng)
    source = prepared_view(block, GRID.index(4, 5), rng, pose_error(3.0, 0.003, rng))
    out = register(source, target, CFG)
    fitness, matched = check_alignment(source, target, out.transformation, CFG.check_distance_m)
    assert out.fitness == pytest.approx(fitness, abs=2e-3)
    assert out.information is not None
    from trainer.tur.registration import information_from_points

    ref = information_from_points(target.points[matched])
    np.testing.assert_allclose(out.information, ref, rtol=5e-3)
