"""The simulated D415 end to end: render -> noise -> rs.software_device -> the shared
filter chain, rs.pointcloud and crop. Clouds are checked against the noise model and
the geometry (RigGeometry, the meshes), and the shared lifecycle / recovery policy is
exercised through fault injection."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import open3d as o3d
import pytest

from daemon.camera.config import (
    CameraConfig,
    CaptureConfig,
    FilterChainConfig,
    PoseErrorConfig,
    SimConfig,
    SpatialConfig,
    TemporalConfig,
)
from daemon.camera.errors import CameraStateError, DeviceLostError, FrameTimeoutError
from daemon.errors import CameraError, ConfigError
from daemon.sim.camera import SimCamera, sim_intrinsics
from daemon.sim.d415_noise import D415NoiseModel
from daemon.sim.objects import UnknownObjectError, mesh_arrays
from daemon.sim.scene import _box
from recordings.rig import RigGeometry, transform_points

RIG = RigGeometry()
CENTRE = RIG.object_centre_camera_m()


def _config(*, occluders: bool = True, pose_error: bool = True, unit: float = 0.001,
            filters: FilterChainConfig | None = None, frames: int = 1,
            budget: int = 2) -> CameraConfig:
    base = CameraConfig()
    sim = dataclasses.replace(
        base.sim, rig_occluders=occluders,
        pose_error=base.sim.pose_error if pose_error else PoseErrorConfig(0.0, 0.0))
    return dataclasses.replace(
        base, sim=sim, device=dataclasses.replace(base.device, depth_units_m=unit),
        filters=filters or FilterChainConfig(),
        capture=CaptureConfig(frames_per_capture=frames, frame_retries=2,
                              reconnect_budget=budget, reconnect_wait_s=0.05))


class Pose:
    """A settable pose provider that counts its calls."""

    def __init__(self, yaw: int = 2048, pitch: int = 2048) -> None:
        self.yaw, self.pitch, self.calls = yaw, pitch, 0

    def __call__(self) -> tuple[int, int]:
        self.calls += 1
        return self.yaw, self.pitch


def _plane(z_obj: float, half: float = 0.15) -> tuple[np.ndarray, np.ndarray]:
    """A 1 mm thick square facing the camera at the neutral pose, front face at z_obj."""
    return _box((-half, -half, z_obj - 0.001), (half, half, z_obj))


def _cube(half: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    return _box((-half, -half, -half), (half, half, half))


def _grab(cam: SimCamera, yaw: int = 2048, pitch: int = 2048) -> np.ndarray:
    pose = cam._pose_provider
    assert isinstance(pose, Pose)
    pose.yaw, pose.pitch = yaw, pitch
    return cam.capture().points_m


def _plane_residual_std(points: np.ndarray) -> float:
    A = np.c_[points[:, 0], points[:, 1], np.ones(len(points))]
    coef, *_ = np.linalg.lstsq(A, points[:, 2], rcond=None)
    return float(np.std(points[:, 2] - A @ coef))


# ------------------------------------------------------------------- noise vs model
@pytest.mark.parametrize("unit", [0.001, 0.0001])
def test_plane_at_058_has_the_predicted_depth_std(unit: float) -> None:
    cfg = _config(occluders=False, pose_error=False, unit=unit)
    with SimCamera(cfg, RIG, "plane", Pose(), seed=3, mesh=_plane(0.0)) as cam:
        frame = cam.capture()
    pts = frame.points_m
    # the crop keeps the central 0.2 x 0.2 m of the plane: ~ (0.2 * 920 / 0.58)^2 pixels
    assert len(pts) == pytest.approx((0.2 * 920 / 0.579) ** 2, rel=0.05)
    assert np.abs(pts[:, 2] - 0.579).max() < 0.01
    model = D415NoiseModel(cfg.sim.noise, sim_intrinsics(cfg).fx)
    predicted = model.expected_std_m(0.579, unit)  # 0.61 mm (1 mm units), 0.53 mm (0.1 mm)
    assert _plane_residual_std(pts) == pytest.approx(predicted, rel=0.2)


def test_depth_noise_grows_with_z_squared() -> None:
    cfg = _config(occluders=False, pose_error=False, unit=0.0001)
    stds = {}
    for z_obj in (0.08, -0.08):  # planes at 0.50 m and 0.66 m from the camera
        with SimCamera(cfg, RIG, "plane", Pose(), seed=4, mesh=_plane(z_obj)) as cam:
            pts = cam.capture().points_m
        stds[round(0.58 - z_obj, 2)] = _plane_residual_std(pts)
    ratio = stds[0.66] / stds[0.50]
    assert ratio == pytest.approx((0.66 / 0.50) ** 2, rel=0.15)


def test_temporal_filter_over_frames_at_rest_reduces_noise() -> None:
    temporal = FilterChainConfig(temporal=TemporalConfig(enabled=True, smooth_alpha=0.3))
    single = _config(occluders=False, pose_error=False, unit=0.0001)
    multi = _config(occluders=False, pose_error=False, unit=0.0001, filters=temporal, frames=5)
    with SimCamera(single, RIG, "plane", Pose(), seed=5, mesh=_plane(0.0)) as cam:
        s1 = _plane_residual_std(cam.capture().points_m)
    with SimCamera(multi, RIG, "plane", Pose(), seed=5, mesh=_plane(0.0)) as cam:
        frame = cam.capture()
        s5 = _plane_residual_std(frame.points_m)
        assert cam.stats.frames == 5
    assert s5 < 0.8 * s1
    assert frame.depth.shape == (720, 1280)  # the raw frame is the unfiltered last one


def test_spatial_and_decimation_run_in_the_sim_path() -> None:
    chain = FilterChainConfig(spatial=SpatialConfig(enabled=True),
                              decimation=dataclasses.replace(
                                  FilterChainConfig().decimation, enabled=True))
    cfg = _config(occluders=False, pose_error=False, filters=chain)
    with SimCamera(cfg, RIG, "plane", Pose(), mesh=_plane(0.0)) as cam:
        pts = cam.capture().points_m
    # decimation by 2 keeps a quarter of the points
    assert len(pts) == pytest.approx((0.2 * 920 / 0.579) ** 2 / 4, rel=0.06)


# ------------------------------------------------------------------ geometry checks
def _visible_faces(yaw: int, pitch: int, half: float) -> set[tuple[int, int]]:
    """(axis, sign) of the cube faces whose outside the camera is on."""
    cam_obj = RIG.object_from_camera(yaw, pitch)[:3, 3]
    return {(a, s) for a in range(3) for s in (-1, 1) if s * cam_obj[a] > half}


def _face_of(points_obj: np.ndarray, half: float) -> list[tuple[int, int]]:
    """(axis, sign) of the face each point lies on, for points at least 4 mm from an
    edge (nearer ones are ambiguous under noise)."""
    a = np.sort(np.abs(points_obj), axis=1)
    clear = a[:, 1] < half - 0.004
    p = points_obj[clear]
    axis = np.argmax(np.abs(p), axis=1)
    sign = np.sign(p[np.arange(len(p)), axis]).astype(int)
    return list(zip(axis.tolist(), sign.tolist(), strict=True))


@pytest.mark.parametrize(("yaw", "pitch"), [(2048, 2048), (2560, 2048), (2560, 2300),
                                            (400, 1800)])
def test_cube_faces_are_where_they_should_be_after_the_crop(yaw: int, pitch: int) -> None:
    half = 0.03
    cfg = _config(occluders=True, pose_error=False)
    with SimCamera(cfg, RIG, "cube", Pose(), seed=1, mesh=_cube(half)) as cam:
        pts = _grab(cam, yaw, pitch)
    assert np.all(np.abs(pts - CENTRE) <= 0.1 + 1e-6)  # inside the crop box
    obj = transform_points(RIG.object_from_camera(yaw, pitch), pts)
    on_cube = np.all(np.abs(obj) < half + 0.003, axis=1) & (
        np.max(np.abs(obj), axis=1) > half - 0.003)
    rod = (np.hypot(obj[:, 0], obj[:, 2]) < 0.004) & (obj[:, 1] < -half)
    assert (on_cube | rod).mean() > 0.98  # the rest: flying pixels at the edges
    faces = _face_of(obj[on_cube], half)
    expected = _visible_faces(yaw, pitch, half)
    counts = {f: faces.count(f) for f in set(faces)}
    assert set(counts) <= expected | {(1, -1)}  # the rod stands on the top face
    for f in expected:
        assert counts.get(f, 0) > 0.05 * len(faces), (f, counts)
    if (yaw, pitch) == (2048, 2048):  # only the front face, at z = 0.55 m
        assert expected == {(2, 1)}
        front = pts[on_cube]
        assert np.median(front[:, 2]) == pytest.approx(0.55, abs=0.001)
        assert front[:, 0].min() == pytest.approx(CENTRE[0] - half, abs=0.003)
        assert front[:, 0].max() == pytest.approx(CENTRE[0] + half, abs=0.003)


def test_yaw_by_180_degrees_shows_the_opposite_side() -> None:
    cfg = _config(pose_error=False)
    with SimCamera(cfg, RIG, "bunny", Pose(), seed=2) as cam:
        front = transform_points(RIG.object_from_camera(2048, 2048), _grab(cam, 2048, 2048))
        back = transform_points(RIG.object_from_camera(0, 2048), _grab(cam, 0, 2048))
    on_body = lambda p: p[np.abs(p[:, 1]) < 0.04]  # noqa: E731 - below the rod
    front, back = on_body(front), on_body(back)
    assert np.median(front[:, 2]) > 0.01 and np.median(back[:, 2]) < -0.01
    # the two views see different surfaces: most points of one are far from the other
    tree = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor.from_numpy(
        back.astype(np.float32)))
    tree.knn_index()
    _, d2 = tree.knn_search(o3d.core.Tensor.from_numpy(front.astype(np.float32)), 1)
    assert np.median(np.sqrt(d2.numpy())) > 0.01


def test_the_rod_occludes_the_object_when_pitched_towards_the_camera() -> None:
    counts = {}
    for occluders in (False, True):
        cfg = _config(occluders=occluders, pose_error=False)
        with SimCamera(cfg, RIG, "cube", Pose(), seed=1, mesh=_cube()) as cam:
            counts[occluders] = {p: _grab(cam, 2048, p) for p in (1024, 2048, 3072)}
    for pitch in (1024, 2048):  # arm behind or above: the cube is fully seen
        n_bare = len(counts[False][pitch])
        on_cube = transform_points(RIG.object_from_camera(2048, pitch), counts[True][pitch])
        n_cube = np.sum(np.all(np.abs(on_cube) < 0.033, axis=1))
        assert n_cube == pytest.approx(n_bare, rel=0.02)
    full = counts[True][3072]
    obj = transform_points(RIG.object_from_camera(2048, 3072), full)
    n_cube = np.sum(np.all(np.abs(obj) < 0.033, axis=1))
    assert n_cube < 0.7 * len(counts[False][3072])
    # nothing of the cube is seen along the line of sight through its centre
    ray_dist = np.linalg.norm(np.cross(full, CENTRE / np.linalg.norm(CENTRE)), axis=1)
    assert not np.any((ray_dist < 0.004) & (full[:, 2] > 0.54))


def test_rod_points_stand_above_the_object_at_neutral_pitch() -> None:
    cfg = _config(pose_error=False)
    with SimCamera(cfg, RIG, "cube", Pose(), mesh=_cube()) as cam:
        pts = _grab(cam)
    above = pts[pts[:, 1] < CENTRE[1] - 0.033]  # y is down: above the cube's top
    assert len(above) > 100
    assert np.abs(above[:, 0] - CENTRE[0]).max() < 0.004  # a 5 mm rod
    assert np.median(above[:, 2]) == pytest.approx(0.58 - 0.0025, abs=0.001)
    assert above[:, 1].min() == pytest.approx(CENTRE[1] - 0.1, abs=0.002)  # to the crop top


@pytest.mark.parametrize("name", ["perforated_cube", "mug", "lattice"])
def test_object_frame_clouds_lie_on_the_mesh(name: str) -> None:
    """What the trainer does: map the cloud back with object_from_camera(pose)."""
    verts, faces = mesh_arrays(name)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor.from_numpy(np.ascontiguousarray(verts)),
                        o3d.core.Tensor.from_numpy(faces.astype(np.uint32)))
    rng = np.random.default_rng(9)
    with SimCamera(_config(), RIG, name, Pose(), seed=9) as cam:  # with pose error
        for _ in range(3):
            yaw, pitch = int(rng.integers(0, 4096)), int(rng.integers(1024, 3073))
            pts = transform_points(RIG.object_from_camera(yaw, pitch), _grab(cam, yaw, pitch))
            d = scene.compute_distance(o3d.core.Tensor.from_numpy(pts.astype(np.float32)))
            d = d.numpy()
            assert np.mean(d < 0.003) > 0.8  # the rest: rod, yaw motor, flying pixels
            assert np.median(d) < 0.001


# --------------------------------------------------------------- determinism, pose
def test_pose_provider_is_asked_at_every_capture_and_seed_reproduces() -> None:
    pose = Pose(1000, 2500)
    a = SimCamera(_config(), RIG, "gear", pose, seed=42)
    b = SimCamera(_config(), RIG, "gear", Pose(1000, 2500), seed=42)
    c = SimCamera(_config(), RIG, "gear", Pose(1000, 2500), seed=43)
    with a, b, c:
        fa = [a.capture() for _ in range(2)]
        fb = [b.capture() for _ in range(2)]
        fc = c.capture()
    assert pose.calls == 2
    for x, y in zip(fa, fb, strict=True):
        np.testing.assert_array_equal(x.depth, y.depth)
        np.testing.assert_array_equal(x.points_m, y.points_m)
    assert not np.array_equal(fa[0].depth, fa[1].depth)  # fresh noise and pose error
    assert not np.array_equal(fa[0].depth, fc.depth)
    assert a.last_pose is not None and a.last_pose.yaw_ticks == 1000
    assert not np.allclose(a.last_pose.pose_error, np.eye(4))


def test_pose_out_of_range_is_a_clear_error() -> None:
    with SimCamera(_config(), RIG, "gear", Pose(2048, 500)) as cam, \
            pytest.raises(ConfigError, match="pitch = 500"):
        cam.capture()
    # a few ticks of overshoot past a limit (as read back from a motor) are fine
    with SimCamera(_config(), RIG, "gear", Pose(4100, 3080)) as cam:
        assert cam.capture().points_m.size


def test_intrinsics_and_frame_layout() -> None:
    cfg = _config()
    small = dataclasses.replace(cfg, stream=dataclasses.replace(cfg.stream, width=640,
                                                                height=360))
    with SimCamera(small, RIG, "gear", Pose()) as cam:
        frame = cam.capture()
    intr = frame.intrinsics
    assert (intr.width, intr.height) == (640, 360)
    assert intr.fx == pytest.approx(460.0) and intr.ppx == pytest.approx(319.5)
    assert intr.depth_scale_m == pytest.approx(0.001)
    assert frame.depth.dtype == np.uint16 and frame.depth.shape == (360, 640)
    assert frame.points_m.dtype == np.float32 and frame.points_m.shape[1] == 3
    assert frame.stamp_ns > 1_600_000_000 * 10**9


# ----------------------------------------------------- lifecycle and recovery policy
def test_lifecycle_preconditions() -> None:
    cam = SimCamera(_config(), RIG, "gear", Pose())
    with pytest.raises(CameraStateError, match="connect"):
        cam.capture()
    with pytest.raises(CameraStateError):
        _ = cam.intrinsics
    cam.connect()
    cam.connect()  # idempotent
    assert cam.capture().points_m.size
    cam.close()
    cam.close()  # idempotent
    with pytest.raises(CameraStateError):
        cam.capture()
    with pytest.raises(CameraStateError, match="closed"):
        cam.connect()


def test_unknown_object_fails_at_construction() -> None:
    with pytest.raises(UnknownObjectError, match="bunny"):
        SimCamera(_config(), RIG, "teapot", Pose())


def test_frame_timeouts_are_retried() -> None:
    with SimCamera(_config(), RIG, "gear", Pose()) as cam:
        cam.inject_faults(frame_timeouts=2)  # retries = 2: the third wait succeeds
        assert cam.capture().points_m.size
        assert (cam.stats.frame_timeouts, cam.stats.reconnects) == (2, 0)


def test_persistent_timeouts_reconnect_then_succeed() -> None:
    with SimCamera(_config(), RIG, "gear", Pose()) as cam:
        cam.inject_faults(frame_timeouts=4)  # 3 waits fail -> reconnect -> 4th fails, ok
        assert cam.capture().points_m.size
        assert cam.stats.reconnects == 1
        assert cam.stats.frame_timeouts == 4


def test_timeouts_beyond_the_budget_raise_frame_timeout_error() -> None:
    with SimCamera(_config(budget=1), RIG, "gear", Pose()) as cam:
        cam.inject_faults(frame_timeouts=100)
        with pytest.raises(FrameTimeoutError, match="present but not streaming"):
            cam.capture()
        assert cam.stats.reconnects == 1
        cam._pending_timeouts = 0
        assert cam.capture().points_m.size  # recovers on the next capture


def test_device_lost_and_back_reconnects() -> None:
    with SimCamera(_config(), RIG, "gear", Pose()) as cam:
        cam.inject_faults(frame_timeouts=3, absent_checks=3)
        assert cam.capture().points_m.size
        assert cam.stats.device_losses == 1 and cam.stats.reconnects == 1


def test_device_gone_for_good_raises_device_lost_error() -> None:
    with SimCamera(_config(budget=2), RIG, "gear", Pose()) as cam:
        cam.inject_faults(unplug=True)
        with pytest.raises(DeviceLostError, match=cam.serial) as info:
            cam.capture()
        assert isinstance(info.value, CameraError)
        assert cam.stats.reconnects == 2
        cam.replug()
        assert cam.capture().points_m.size


def test_reported_noise_figures() -> None:
    """The numbers quoted in the docs (f = 920 px, B = 55 mm, 0.08 px)."""
    model = D415NoiseModel(SimConfig().noise, 920.0)
    assert 1000 * float(model.sigma_z_m(0.58)) == pytest.approx(0.532, abs=0.001)
    assert 1000 * model.expected_std_m(0.58, 0.001) == pytest.approx(0.606, abs=0.002)
    assert model.min_depth_m == pytest.approx(0.4016, abs=1e-3)
    assert math.isclose(SimConfig().noise.baseline_m, 0.055)


def test_both_cameras_implement_the_depth_camera_protocol() -> None:
    from daemon.camera.base import DepthCamera
    from daemon.camera.realsense import RealSenseCamera

    # checked statically by mypy (structural typing) and at run time here
    sim: DepthCamera = SimCamera(_config(), RIG, "gear", Pose())
    real: DepthCamera = RealSenseCamera(_config(), RIG)
    for cam in (sim, real):
        for name in ("connect", "capture", "close", "__enter__", "__exit__"):
            assert callable(getattr(cam, name))
    with sim as entered:
        assert entered is sim
