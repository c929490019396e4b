"""The trainer's transform against the daemon's simulated camera (tests may use both):
the simulated D415 renders with the inverse of ``rig.object_from_camera``, so the
kinematic transform puts the recorded points on the object's mesh, and registration
removes the simulated manipulator bending."""

from __future__ import annotations

import dataclasses

import numpy as np

from daemon.camera.config import CameraConfig, PoseErrorConfig
from daemon.sim.camera import SimCamera
from daemon.sim.objects import mesh_arrays
from recordings.rig import RigGeometry
from trainer.actions import ActionGrid
from trainer.tur.multiview import ViewInput, register_views
from trainer.tur.transform import invert, rotation_angle_deg, to_object_frame, translation_m

RIG = RigGeometry()
GRID = ActionGrid()
OBJECT = "bracket"


class Pose:
    def __init__(self) -> None:
        self.ticks = (2048, 2048)

    def __call__(self) -> tuple[int, int]:
        return self.ticks


def capture(cfg: CameraConfig, actions: list[int]) -> tuple[list[ViewInput], list[np.ndarray]]:
    """Views at the bucket centres and the true placement error of each (kinematic
    object frame <- true object frame)."""
    pose = Pose()
    views, truth = [], []
    with SimCamera(cfg, RIG, OBJECT, pose, seed=3) as cam:
        for k, a in enumerate(actions):
            pose.ticks = GRID.centre_ticks(a)
            frame = cam.capture()
            assert cam.last_pose is not None
            truth.append(RIG.object_from_camera(*pose.ticks) @ cam.last_pose.camera_from_object)
            views.append(ViewInput(k, frame.points_m, *pose.ticks, RIG))
    return views, truth


def test_kinematic_transform_puts_points_on_the_mesh() -> None:
    import open3d as o3d

    base = CameraConfig()
    sim = dataclasses.replace(base.sim, rig_occluders=False, pose_error=PoseErrorConfig(0.0, 0.0))
    views, _ = capture(
        dataclasses.replace(base, sim=sim), [GRID.index(2, 4), GRID.index(9, 2), GRID.index(15, 7)]
    )
    vertices, faces = mesh_arrays(OBJECT)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor.from_numpy(np.asarray(vertices, np.float32)),
        o3d.core.Tensor.from_numpy(np.asarray(faces, np.uint32)),
    )
    for v in views:
        obj = to_object_frame(v.points_camera_m, v.rig, v.yaw_ticks, v.pitch_ticks)
        d = scene.compute_distance(o3d.core.Tensor.from_numpy(obj)).numpy()
        assert len(obj) > 1000
        assert np.median(d) < 0.001 and np.percentile(d, 90) < 0.003


def test_registration_removes_the_simulated_bending() -> None:
    views, truth = capture(
        CameraConfig(), [GRID.index(y, p) for y in range(3) for p in range(3, 6)]
    )
    result = register_views(views)
    assert result.report.n_fallback == 0, result.report.rejected

    def worst(corrections: list[np.ndarray]) -> tuple[float, float]:
        r = t = 0.0
        for i in range(len(views)):
            for j in range(len(views)):
                D = (corrections[i] @ truth[i]) @ invert(corrections[j] @ truth[j])
                r, t = max(r, rotation_angle_deg(D)), max(t, translation_m(D))
        return r, t

    kin_rot, kin_trans = worst([np.eye(4)] * len(views))
    reg_rot, reg_trans = worst([v.correction for v in result.views])
    # the kinematic frame is right up to the simulated bending (0.3 deg, 0.5 mm sigma)
    assert kin_rot < 3.0 and kin_trans < 0.005
    assert reg_trans < 0.6 * kin_trans and reg_trans < 0.001
    # measured 0.42 deg; 0.87 deg when the rod (on the yaw axis, not bending with the
    # object) is left in the registration clouds (exclude_axis_radius_m=None)
    assert reg_rot < 0.65
