"""Synthetic views of a mesh on the rig, for tests and benchmarks of TUR.

The trainer never imports the daemon (whose simulated camera renders the catalogue
objects); this is a small independent renderer: a pinhole camera casts rays (open3d
``RaycastingScene``) at a mesh placed by ``rig.camera_from_object(yaw, pitch)``, adds
Gaussian depth noise and crops to the rig's cube, like the recorded clouds.

A pose error ``E`` (a small rigid transform in the object frame) can be injected: the
object is rendered at ``camera_from_object(yaw, pitch) @ E`` while the recorded ticks
stay ``(yaw, pitch)``, so the kinematic transform places the view at ``E`` applied to
the true surface and a perfect registration applies ``E^-1``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from recordings.rig import RigGeometry, transform_points
from trainer.tur.transform import invert


@dataclass(frozen=True)
class PinholeCamera:
    """Depth camera model: the D415's 1280x720 depth stream by default."""

    width: int = 1280
    height: int = 720
    fx: float = 1005.0
    fy: float = 1005.0
    ppx: float = 640.0
    ppy: float = 360.0
    stride: int = 1  # cast every stride-th pixel (coarser, faster views)
    depth_noise_m: float = 0.0005  # std of Gaussian noise along z


def block_with_hole(size_m: float = 0.12) -> Any:
    """An asymmetric test object: a block with an off-centre through hole and a step
    (no rotational symmetry, so registration is well posed). Returns a trimesh mesh."""
    import trimesh.creation as tc

    s = size_m
    block = tc.box((s, 0.7 * s, 0.45 * s))
    hole = tc.cylinder(radius=0.14 * s, height=2 * s, sections=48)
    hole.apply_translation((0.18 * s, 0.05 * s, 0.0))
    step = tc.box((0.35 * s, 0.3 * s, 0.3 * s))
    step.apply_translation((-0.3 * s, -0.2 * s, 0.3 * s))
    return block.difference(hole).union(step)


def torus(major_m: float = 0.05, minor_m: float = 0.015) -> Any:
    """A torus (trimesh) centred at the origin, axis along z."""
    import trimesh.creation as tc

    return tc.torus(
        major_radius=major_m, minor_radius=minor_m, major_sections=96, minor_sections=48
    )


def pose_error(
    rotation_deg: float, translation_m: float, rng: np.random.Generator
) -> NDArray[np.float64]:
    """A rigid transform of exactly this rotation angle and translation length, random axes."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    a = math.radians(rotation_deg)
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K
    T[:3, 3] = translation_m * direction
    return T


class SyntheticRig:
    """Renders camera-frame views of one mesh (in the object frame) on a rig."""

    def __init__(
        self, mesh: Any, rig: RigGeometry | None = None, camera: PinholeCamera | None = None
    ) -> None:
        import open3d as o3d

        self.rig = rig or RigGeometry()
        self.camera = camera or PinholeCamera()
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(
            o3d.core.Tensor.from_numpy(np.asarray(mesh.vertices, dtype=np.float32)),
            o3d.core.Tensor.from_numpy(np.asarray(mesh.faces, dtype=np.uint32)),
        )
        self._pixel_dirs = self._crop_pixel_directions()

    def _crop_pixel_directions(self) -> NDArray[np.float32]:
        """Unit-z ray directions (camera frame) of the pixels that can see the crop cube."""
        cam = self.camera
        h = self.rig.crop_half_extent_m
        corners_rig = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)])
        corners_cam = transform_points(invert(self.rig.rig_from_camera()), corners_rig)
        u = cam.fx * corners_cam[:, 0] / corners_cam[:, 2] + cam.ppx
        v = cam.fy * corners_cam[:, 1] / corners_cam[:, 2] + cam.ppy
        u0, u1 = max(0, math.floor(u.min())), min(cam.width - 1, math.ceil(u.max()))
        v0, v1 = max(0, math.floor(v.min())), min(cam.height - 1, math.ceil(v.max()))
        us, vs = np.meshgrid(np.arange(u0, u1 + 1, cam.stride), np.arange(v0, v1 + 1, cam.stride))
        dirs = np.stack(
            [(us.ravel() - cam.ppx) / cam.fx, (vs.ravel() - cam.ppy) / cam.fy, np.ones(us.size)],
            axis=1,
        )
        return dirs.astype(np.float32)

    def render(
        self,
        yaw_ticks: float,
        pitch_ticks: float,
        rng: np.random.Generator,
        error: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float32]:
        """(N, 3) float32 camera-frame cloud of the mesh at this pose, cropped."""
        import open3d as o3d

        cam_from_obj = self.rig.camera_from_object(yaw_ticks, pitch_ticks)
        if error is not None:
            cam_from_obj = cam_from_obj @ error
        obj_from_cam = invert(cam_from_obj)
        R, t = obj_from_cam[:3, :3], obj_from_cam[:3, 3]
        dirs_obj = self._pixel_dirs.astype(np.float64) @ R.T
        rays = np.empty((len(dirs_obj), 6), dtype=np.float32)
        rays[:, :3] = t
        rays[:, 3:] = dirs_obj
        hit = self._scene.cast_rays(o3d.core.Tensor.from_numpy(rays))["t_hit"].numpy()
        ok = np.isfinite(hit)
        z = hit[ok].astype(np.float64)  # unit-z directions: t is the depth
        if self.camera.depth_noise_m > 0:
            z = z + rng.normal(0.0, self.camera.depth_noise_m, size=z.shape)
        pts = self._pixel_dirs[ok].astype(np.float64) * z[:, None]
        in_rig = transform_points(self.rig.rig_from_camera(), pts)
        keep = np.all(np.abs(in_rig) <= self.rig.crop_half_extent_m, axis=1)
        return pts[keep].astype(np.float32)


def simulate_views(
    scene: SyntheticRig,
    poses_ticks: Sequence[tuple[float, float]],
    rng: np.random.Generator,
    max_error_deg: float = 0.0,
    max_error_m: float = 0.0,
) -> tuple[list[Any], list[NDArray[np.float64]]]:
    """Views (``trainer.tur.multiview.ViewInput``, keys 0..n-1) at these poses, each with a
    random pose error up to the given rotation / translation; returns (views, errors)."""
    from trainer.tur.multiview import ViewInput

    views, errors = [], []
    for key, (yaw, pitch) in enumerate(poses_ticks):
        E = pose_error(rng.uniform(0, max_error_deg), rng.uniform(0, max_error_m), rng)
        views.append(ViewInput(key, scene.render(yaw, pitch, rng, E), yaw, pitch, scene.rig))
        errors.append(E)
    return views, errors


def write_session(
    session_dir: Path,
    scene: SyntheticRig,
    poses_ticks: Sequence[tuple[int, int]],
    rng: np.random.Generator,
    *,
    object_name: str = "block",
    max_error_deg: float = 0.0,
    max_error_m: float = 0.0,
    failed: Sequence[int] = (),
    captures_per_segment: int = 500,
) -> list[NDArray[np.float64]]:
    """Record simulated views as a real session (``recordings.writer``, no depth frames);
    capture i is at ``poses_ticks[i]`` (FAILED for i in ``failed``). Returns the injected
    pose errors."""
    import time

    from recordings.metadata import FORMAT_VERSION
    from recordings.segment import software_version
    from recordings.types import Capture, CaptureStatus, SessionMeta
    from recordings.writer import SessionWriter

    meta = SessionMeta(
        object_name=object_name,
        seed=0,
        planned_poses=len(poses_ticks),
        software_version=software_version(),
        format_version=FORMAT_VERSION,
        rig=scene.rig,
        session_id=session_dir.name,
    )
    errors = []
    now = time.time_ns()
    with SessionWriter(
        session_dir, meta, captures_per_segment=captures_per_segment, fsync=False
    ) as writer:
        for i, (yaw, pitch) in enumerate(poses_ticks):
            E = pose_error(rng.uniform(0, max_error_deg), rng.uniform(0, max_error_m), rng)
            errors.append(E)
            ok = i not in failed
            pts = scene.render(yaw, pitch, rng, E) if ok else np.zeros((0, 3), np.float32)
            writer.write_capture(
                Capture(
                    index=i,
                    object_name=object_name,
                    status=CaptureStatus.OK if ok else CaptureStatus.FAILED,
                    goal_yaw_ticks=int(yaw),
                    goal_pitch_ticks=int(pitch),
                    yaw_ticks=int(yaw),
                    pitch_ticks=int(pitch),
                    reached_tolerance=ok,
                    move_duration_s=1.0,
                    stamp_ns=now + i * 10**9,
                    points_m=pts,
                    failure_reason="" if ok else "synthetic failure",
                )
            )
    return errors
