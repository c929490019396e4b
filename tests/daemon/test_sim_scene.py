"""The simulated rig scene: transforms agree with RigGeometry, the ROI renderer agrees
with a brute-force full-frame ray cast, and the manipulator occludes what it should."""

from __future__ import annotations

import math

import numpy as np
import open3d as o3d
import pytest

from daemon.camera.config import CameraConfig, PoseErrorConfig
from daemon.sim.camera import sim_intrinsics
from daemon.sim.objects import mesh_arrays
from daemon.sim.scene import (
    Part,
    RigScene,
    arm_meshes,
    background_meshes,
    rotation_from_vector,
    sample_pose_error,
    stand_meshes,
)
from recordings.rig import RigGeometry, transform_points

RIG = RigGeometry()
INTR = sim_intrinsics(CameraConfig())
ROD_FRONT = 0.0025  # the rod's radius: its front surface is this much nearer


def _box_mesh(half: float) -> tuple[np.ndarray, np.ndarray]:
    from daemon.sim.scene import _box

    return _box((-half, -half, -half), (half, half, half))


@pytest.fixture(scope="module")
def cube_scene() -> RigScene:
    return RigScene(RIG, _box_mesh(0.03), INTR)


def _pixel_of(point_cam: np.ndarray) -> tuple[int, int]:
    u = point_cam[0] / point_cam[2] * INTR.fx + INTR.ppx
    v = point_cam[1] / point_cam[2] * INTR.fy + INTR.ppy
    return round(v), round(u)


def test_transforms_agree_with_rig_geometry(cube_scene: RigScene) -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        yaw, pitch = int(rng.integers(0, 4096)), int(rng.integers(1024, 3073))
        np.testing.assert_allclose(cube_scene.camera_from_object(yaw, pitch),
                                   RIG.camera_from_object(yaw, pitch), atol=1e-12)
        np.testing.assert_allclose(cube_scene.camera_from_object(yaw, pitch, np.eye(4)),
                                   RIG.camera_from_object(yaw, pitch), atol=1e-12)
        # the arm turns with the pitch only: the yaw axis (arm -y) is the object's -y
        up_obj = RIG.object_from_camera(yaw, pitch)[:3, :3] @ (
            cube_scene.camera_from_arm(pitch)[:3, :3] @ np.array([0.0, -1.0, 0.0]))
        np.testing.assert_allclose(up_obj, [0.0, -1.0, 0.0], atol=1e-12)


def test_pose_error_sits_between_arm_and_object(cube_scene: RigScene) -> None:
    err = np.eye(4)
    err[:3, :3] = rotation_from_vector(np.array([0.0, 0.0, 0.01]))
    err[:3, 3] = (0.001, 0.0, 0.0)
    a = cube_scene.camera_from_object(2048, 2048, err)
    # at the neutral pose arm == rig == object frame: the error acts in the rig frame
    expected = np.linalg.inv(RIG.rig_from_camera()) @ err
    np.testing.assert_allclose(a, expected, atol=1e-12)


def test_plane_depth_is_exact_z(cube_scene: RigScene) -> None:
    """t_hit of the unnormalised (x, y, 1) rays is the depth z, as rs.pointcloud needs."""
    r = cube_scene.render(2048, 2048)
    obj = r.part == Part.OBJECT
    # front face of the 6 cm cube at the neutral pose: z = 0.58 - 0.03
    assert obj.sum() > 5000
    np.testing.assert_allclose(r.depth_m[obj], 0.55, atol=2e-6)
    np.testing.assert_allclose(r.cos_incidence[obj], 1 / np.linalg.norm(
        cube_scene.rays.dirs[obj], axis=1), atol=1e-5)


def _brute_force_depth(scene: RigScene, yaw: int, pitch: int) -> np.ndarray:
    """Every part transformed into the camera frame, one scene, every pixel cast."""
    rig_cam = np.asarray(np.linalg.inv(RIG.rig_from_camera()), dtype=np.float64)
    parts = [(m, scene.camera_from_arm(pitch)) for m in arm_meshes(scene.rod_bottom_y_m)]
    parts += [(m, rig_cam) for m in stand_meshes()]
    parts += [(background_meshes(), rig_cam)]
    parts += [(_box_mesh(0.03), scene.camera_from_object(yaw, pitch))]
    rc = o3d.t.geometry.RaycastingScene()
    for (v, f), T in parts:
        vc = transform_points(T, v).astype(np.float32)
        rc.add_triangles(o3d.core.Tensor.from_numpy(vc),
                         o3d.core.Tensor.from_numpy(f.astype(np.uint32)))
    dirs = scene.rays.dirs.reshape(-1, 3)
    rays = np.concatenate([np.zeros_like(dirs), dirs], axis=1).astype(np.float32)
    t = rc.cast_rays(o3d.core.Tensor.from_numpy(rays))["t_hit"].numpy()
    return t.reshape(INTR.height, INTR.width)


@pytest.mark.parametrize(("yaw", "pitch"), [(2048, 2048), (700, 2900), (3500, 1300)])
def test_roi_renderer_agrees_with_brute_force(cube_scene: RigScene, yaw: int,
                                              pitch: int) -> None:
    fast = cube_scene.render(yaw, pitch).depth_m
    ref = _brute_force_depth(cube_scene, yaw, pitch)
    same = (np.isinf(fast) & np.isinf(ref)) | np.isclose(fast, ref, atol=1e-5)
    assert np.mean(~same) < 1e-4  # at most a few triangle-edge ties


@pytest.mark.parametrize(("yaw", "pitch"), [(1000, 2500), (2048, 3072), (3000, 1024)])
def test_outside_the_dynamic_box_the_render_is_static(cube_scene: RigScene, yaw: int,
                                                       pitch: int) -> None:
    r = cube_scene.render(yaw, pitch)
    static = cube_scene.static_render()
    v0, v1, u0, u1 = r.dynamic_box
    assert 0 < v0 < v1 < INTR.height and 0 < u0 < u1 < INTR.width
    outside = np.ones(r.depth_m.shape, dtype=bool)
    outside[v0:v1, u0:u1] = False
    np.testing.assert_array_equal(r.depth_m[outside], static.depth_m[outside])
    box = r.part[v0:v1, u0:u1]
    assert (box == Part.OBJECT).any() and (box == Part.ARM).any()


def test_rod_is_seen_above_the_object_at_neutral_pitch(cube_scene: RigScene) -> None:
    r = cube_scene.render(2048, 2048)
    centre = RIG.object_centre_camera_m()
    # 5 cm above the centre (2 cm above the cube's top), on the yaw axis: the rod
    v, u = _pixel_of(centre + np.array([0.0, -0.05, -ROD_FRONT]))
    assert r.part[v, u] == Part.ARM
    assert r.depth_m[v, u] == pytest.approx(0.58 - 0.0025, abs=3e-4)
    # it is 5 mm wide: 8 pixels at 0.58 m; 1 cm to the side there is background
    v2, u2 = _pixel_of(centre + np.array([0.01, -0.05, 0.0]))
    assert r.part[v2, u2] == Part.BACKGROUND
    # nothing of the arm in front of the object: every object pixel is the cube's face
    no_rig = RigScene(RIG, _box_mesh(0.03), INTR, rig_occluders=False)
    np.testing.assert_array_equal(no_rig.render(2048, 2048).part == Part.OBJECT,
                                  r.part == Part.OBJECT)



def test_arm_hides_the_object_when_pitched_towards_the_camera() -> None:
    with_rig = RigScene(RIG, _box_mesh(0.03), INTR)
    bare = RigScene(RIG, _box_mesh(0.03), INTR, rig_occluders=False, background=False)
    centre_px = _pixel_of(RIG.object_centre_camera_m())
    # pitch 3072: the rod points at the camera, the yaw motor and the yoke plate are
    # between the camera and the object
    full, alone = with_rig.render(2048, 3072), bare.render(2048, 3072)
    silhouette = alone.part == Part.OBJECT
    hidden = silhouette & (full.part == Part.ARM)
    assert full.part[centre_px] == Part.ARM
    assert hidden.sum() > 0.3 * silhouette.sum()
    assert full.depth_m[centre_px] < 0.58 - 0.1  # the yaw motor, ~0.43 m away
    # pitch 1024: the rod points away; the object hides the arm, never the reverse
    full, alone = with_rig.render(2048, 1024), bare.render(2048, 1024)
    silhouette = alone.part == Part.OBJECT
    np.testing.assert_array_equal(full.part[silhouette], Part.OBJECT)
    # yaw does not move the occluders: only the object turns
    a, b = with_rig.render(0, 3072), with_rig.render(1500, 3072)
    np.testing.assert_array_equal(a.part == Part.ARM, b.part == Part.ARM)


def test_pose_error_statistics_and_seed() -> None:
    cfg = PoseErrorConfig(rotation_std_deg=0.3, translation_std_m=0.0005)
    rng = np.random.default_rng(7)
    errs = [sample_pose_error(rng, cfg) for _ in range(3000)]
    t = np.array([e[:3, 3] for e in errs])
    angles = np.array([math.degrees(math.acos(np.clip((np.trace(e[:3, :3]) - 1) / 2, -1, 1)))
                       for e in errs])
    assert t.std(axis=0) == pytest.approx([0.0005] * 3, rel=0.1)
    # the angle of a 3-D Gaussian rotation vector is Maxwell distributed: RMS = sqrt(3) sigma
    assert math.sqrt(np.mean(angles**2)) == pytest.approx(math.sqrt(3) * 0.3, rel=0.1)
    for e in errs[:5]:
        np.testing.assert_allclose(e[:3, :3] @ e[:3, :3].T, np.eye(3), atol=1e-12)
    again = sample_pose_error(np.random.default_rng(7), cfg)
    np.testing.assert_array_equal(again, errs[0])


def test_catalogue_object_renders_inside_the_crop_box() -> None:
    scene = RigScene(RIG, mesh_arrays("gear"), INTR)
    r = scene.render(2048, 2048)
    v, u = np.nonzero(r.part == Part.OBJECT)
    z = r.depth_m[v, u]
    x = (u - INTR.ppx) / INTR.fx * z
    y = (v - INTR.ppy) / INTR.fy * z
    c = RIG.object_centre_camera_m()
    assert np.abs(x - c[0]).max() < 0.05 and np.abs(y - c[1]).max() < 0.05
    assert z.min() > 0.58 - 0.01 and z.max() < 0.58 + 0.01  # gear 18 mm thick, facing us
