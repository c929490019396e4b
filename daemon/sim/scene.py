"""The simulated rig: the object on its rod, the manipulator's occluders, the backdrop,
rendered by open3d's ``RaycastingScene`` through the D415's pinhole intrinsics.

Geometry (rig frame of :mod:`recordings.rig`: origin at the object centre, x towards
the camera's left, y down, z towards the camera; metres)
----------------------------------------------------------------------------------
The kinematic chain follows the rig convention ``p_obj = R_yaw @ R_pitch @ p_rig``:
the pitch axis (rig X) is fixed, the yaw axis is carried by the pitch.

* Fixed to the rig ("stand"): the pitch motor (bottom motor of the chain, an XL430 body
  34 x 46.5 x 28.5 mm) at x = -0.156..-0.190 with its horn on the rig X axis, on a
  20 x 20 mm post down to a base plate on the table.
* Turned by the pitch only ("arm"): an aluminium yoke (3 mm plate, 25 mm wide) from the
  pitch horn up the side (x = -0.150) and across the top (y = -0.152) to the yaw motor
  (top motor), which hangs above the object with its horn 0.115 m above the object
  centre, and the 5 mm carbon-fibre rod from that horn down the yaw axis to the object.
  The rod and the horn turn with the yaw too, but they are round about the yaw axis, so
  they are modelled in the arm frame (the yoke and motor bodies do not turn with yaw).
* Turned by pitch and yaw ("object"): the catalogue mesh. The rod enters its top 3 mm
  where the yaw axis first meets the mesh (found by a ray down the axis).
* Background: a table 0.22 m below the object centre and a wall 1.2 m from the camera,
  both outside the crop box.

What occludes what: at the neutral pitch the rod is seen above the object (it enters
the crop box, as on the real rig: the original release kept rod points) and hides
nothing of the object; the yoke and motors stay outside the crop box. Pitching the top
towards the camera (pitch ticks > 2048) swings the rod, the yaw motor and the yoke's top
plate between the camera and the object: at pitch 3072 the rod points at the camera and
the motor and the yoke plate hide a band across the object's centre. Pitching away
(ticks < 2048) puts them behind the object, where the object hides them. Pose errors
(manipulator bending) move the object relative to the rod by a small random rigid
transform per capture.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from daemon.camera.config import PoseErrorConfig
from daemon.errors import ConfigError
from recordings.rig import RigGeometry
from recordings.types import CameraIntrinsics

ROD_RADIUS_M = 0.0025
ROD_INSERTION_M = 0.003
YAW_HORN_HEIGHT_M = 0.115  # yaw motor horn, above the object centre along the yaw axis
TABLE_Y_M = 0.22
WALL_Z_M = -0.62  # rig z of the wall: 1.2 m from the camera


class Part(enum.IntEnum):
    """What a pixel sees."""

    NONE = 0
    BACKGROUND = 1
    STAND = 2
    ARM = 3
    OBJECT = 4


@dataclass(frozen=True)
class Render:
    """A noise-free render: depth (z along the optical axis, inf where nothing is hit),
    |cos| of the incidence angle, and the part seen at each pixel."""

    depth_m: NDArray[np.float32]
    cos_incidence: NDArray[np.float32]
    part: NDArray[np.uint8]
    # (v0, v1, u0, u1): every pixel outside this rectangle equals the static render
    dynamic_box: tuple[int, int, int, int] = (0, 0, 0, 0)


Mesh = tuple[NDArray[np.float32], NDArray[np.int32]]


def _box(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> Mesh:
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array([[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)],
                 dtype=np.float32)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]],
                 dtype=np.int32)
    return v, f


def _cylinder(radius: float, a: float, b: float, axis: int, *, sections: int = 24,
              centre: tuple[float, float] = (0.0, 0.0)) -> Mesh:
    """Closed cylinder along coordinate ``axis`` from ``a`` to ``b``."""
    phi = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    ring = np.stack([centre[0] + radius * np.cos(phi), centre[1] + radius * np.sin(phi)], 1)
    others = [i for i in range(3) if i != axis]
    v = np.zeros((2 * sections + 2, 3), dtype=np.float32)
    for k, h in enumerate((a, b)):
        v[k * sections:(k + 1) * sections, axis] = h
        v[k * sections:(k + 1) * sections, others[0]] = ring[:, 0]
        v[k * sections:(k + 1) * sections, others[1]] = ring[:, 1]
    v[-2, axis], v[-1, axis] = a, b
    v[-2, others], v[-1, others] = centre, centre
    faces = []
    for i in range(sections):
        j = (i + 1) % sections
        faces += [[i, j, sections + j], [i, sections + j, sections + i],
                  [2 * sections, j, i], [2 * sections + 1, sections + i, sections + j]]
    return v, np.asarray(faces, dtype=np.int32)


def _merge(meshes: list[Mesh]) -> Mesh:
    verts, faces, offset = [], [], 0
    for v, f in meshes:
        verts.append(v)
        faces.append(f + offset)
        offset += len(v)
    return np.concatenate(verts).astype(np.float32), np.concatenate(faces).astype(np.int32)


def arm_meshes(rod_bottom_y_m: float) -> list[Mesh]:
    """Rod, yaw horn, yaw motor and the yoke's two plates, in the arm frame (the rig
    frame at pitch 0), one mesh per part."""
    h = YAW_HORN_HEIGHT_M
    return [
        _cylinder(ROD_RADIUS_M, -h, rod_bottom_y_m, axis=1, sections=16),
        _cylinder(0.011, -h - 0.003, -h, axis=1),
        _box((-0.01425, -h - 0.037, -0.035), (0.01425, -h - 0.003, 0.0115)),
        _box((-0.153, -h - 0.040, -0.0125), (0.02, -h - 0.037, 0.0125)),
        _box((-0.153, -h - 0.040, -0.0125), (-0.150, 0.0125, 0.0125)),
    ]


def stand_meshes() -> list[Mesh]:
    """Pitch horn, pitch motor, post and base plate, fixed in the rig frame."""
    return [
        _cylinder(0.011, -0.156, -0.153, axis=0),
        _box((-0.190, -0.0115, -0.01425), (-0.156, 0.035, 0.01425)),
        _box((-0.185, 0.035, -0.010), (-0.165, TABLE_Y_M - 0.008, 0.010)),
        _box((-0.25, TABLE_Y_M - 0.008, -0.06), (-0.10, TABLE_Y_M, 0.06)),
    ]


def background_meshes() -> Mesh:
    """Table top and wall (rig frame)."""
    return _merge([
        _box((-1.0, TABLE_Y_M, WALL_Z_M), (1.0, TABLE_Y_M + 0.02, 0.35)),
        _box((-1.5, -1.0, WALL_Z_M - 0.02), (1.5, TABLE_Y_M, WALL_Z_M)),
    ])


def rotation_from_vector(rotvec: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rodrigues: rotation matrix of the rotation vector ``rotvec`` (radians)."""
    theta = float(np.linalg.norm(rotvec))
    if theta < 1e-12:
        return np.eye(3)
    k = np.asarray(rotvec, dtype=np.float64) / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.asarray(np.eye(3) + math.sin(theta) * kx + (1 - math.cos(theta)) * kx @ kx)


def sample_pose_error(rng: np.random.Generator, cfg: PoseErrorConfig) -> NDArray[np.float64]:
    """A 4x4 random rigid transform: rotation vector and translation with per-axis
    standard deviations ``rotation_std_deg`` and ``translation_std_m``."""
    T = np.eye(4)
    T[:3, :3] = rotation_from_vector(rng.normal(0.0, math.radians(cfg.rotation_std_deg), 3))
    T[:3, 3] = rng.normal(0.0, cfg.translation_std_m, 3)
    return T


class PinholeRays:
    """Per-pixel ray directions (x, y, 1) of a pinhole camera, as rs.pointcloud
    deprojects: pixel (u, v) at integer coordinates, x = (u - ppx) / fx."""

    def __init__(self, intr: CameraIntrinsics) -> None:
        self.intr = intr
        u = (np.arange(intr.width, dtype=np.float32) - intr.ppx) / intr.fx
        v = (np.arange(intr.height, dtype=np.float32) - intr.ppy) / intr.fy
        d = np.empty((intr.height, intr.width, 3), dtype=np.float32)
        d[..., 0] = u[None, :]
        d[..., 1] = v[:, None]
        d[..., 2] = 1.0
        self.dirs = d
        self.norms = np.linalg.norm(d, axis=2)

    def roi(self, corners_cam: NDArray[np.float64], margin: int = 2) -> tuple[int, int, int, int]:
        """Pixel rectangle (v0, v1, u0, u1) covering points in front of the camera
        (the whole image if any corner is near or behind the camera)."""
        W, H = self.intr.width, self.intr.height
        z = corners_cam[:, 2]
        if np.any(z < 0.02):
            return 0, H, 0, W
        u = corners_cam[:, 0] / z * self.intr.fx + self.intr.ppx
        v = corners_cam[:, 1] / z * self.intr.fy + self.intr.ppy
        u0 = int(np.clip(math.floor(u.min()) - margin, 0, W))
        u1 = int(np.clip(math.ceil(u.max()) + margin + 1, 0, W))
        v0 = int(np.clip(math.floor(v.min()) - margin, 0, H))
        v1 = int(np.clip(math.ceil(v.max()) + margin + 1, 0, H))
        return v0, v1, u0, u1


class _Group:
    """One rigid set of triangles in its own RaycastingScene; rays are cast only in
    the pixel rectangle covering its convex hull."""

    def __init__(self, mesh: Mesh, part: Part) -> None:
        import open3d as o3d

        verts, faces = mesh
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(verts, dtype=np.float32)),
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(faces, dtype=np.uint32)))
        self.part = part
        pts = np.asarray(verts, dtype=np.float64)
        if len(pts) > 64:
            from scipy.spatial import ConvexHull

            pts = pts[ConvexHull(pts).vertices]
        self.hull = pts

    def roi(self, rays: PinholeRays,
            camera_from_group: NDArray[np.float64]) -> tuple[int, int, int, int]:
        hull = self.hull @ camera_from_group[:3, :3].T + camera_from_group[:3, 3]
        return rays.roi(hull)

    def cast(self, rays: PinholeRays, camera_from_group: NDArray[np.float64],
             depth: NDArray[np.float32], cos: NDArray[np.float32],
             part: NDArray[np.uint8]) -> tuple[int, int, int, int]:
        """Ray-cast this group, keep the nearer hits in (depth, cos, part); return the
        rectangle (v0, v1, u0, u1) cast."""
        import open3d as o3d

        v0, v1, u0, u1 = self.roi(rays, camera_from_group)
        if v1 <= v0 or u1 <= u0:
            return 0, 0, 0, 0
        group_from_camera = np.linalg.inv(camera_from_group)
        R = group_from_camera[:3, :3].astype(np.float32)
        h, w = v1 - v0, u1 - u0
        ray = np.empty((h * w, 6), dtype=np.float32)
        ray[:, :3] = group_from_camera[:3, 3]
        np.matmul(rays.dirs[v0:v1, u0:u1].reshape(-1, 3), R.T, out=ray[:, 3:])
        ans = self.scene.cast_rays(o3d.core.Tensor.from_numpy(ray))
        t = ans["t_hit"].numpy()
        d_view = depth[v0:v1, u0:u1].reshape(-1)
        nearer = np.flatnonzero(t < d_view)
        if nearer.size:
            n = ans["primitive_normals"].numpy()[nearer]
            local = ray[nearer, 3:]
            norms = rays.norms[v0:v1, u0:u1].reshape(-1)[nearer]
            c = np.abs(np.einsum("ij,ij->i", n, local)) / norms
            rr, cc = np.divmod(nearer, w)
            depth[v0 + rr, u0 + cc] = t[nearer]
            cos[v0 + rr, u0 + cc] = c
            part[v0 + rr, u0 + cc] = int(self.part)
        return v0, v1, u0, u1


def rod_attachment_y(mesh: Mesh) -> float:
    """Object-frame y where the rod ends: 3 mm inside the first surface met going down
    the yaw axis from above (for the mug: its inner bottom); 0 (the centre) if the axis
    misses the mesh."""
    import open3d as o3d

    verts, faces = mesh
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(verts, dtype=np.float32)),
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(faces, dtype=np.uint32)))
    start = -1.0
    ray = o3d.core.Tensor.from_numpy(np.array([[0.0, start, 0.0, 0.0, 1.0, 0.0]],
                                              dtype=np.float32))
    t = float(scene.cast_rays(ray)["t_hit"].numpy()[0])
    if not math.isfinite(t):
        return 0.0
    return start + t + ROD_INSERTION_M


class RigScene:
    """The object mesh on the rig, rendered at encoder poses through ``intrinsics``."""

    def __init__(self, rig: RigGeometry, object_mesh: Mesh, intrinsics: CameraIntrinsics,
                 *, rig_occluders: bool = True, background: bool = True) -> None:
        if rig.yaw.rotation_axis != "y" or rig.pitch.rotation_axis != "x":
            raise ConfigError("the simulated rig models a yaw axis along y and a pitch axis "
                              f"along x, not {rig.yaw.rotation_axis}/{rig.pitch.rotation_axis}")
        self.rig = rig
        self.rays = PinholeRays(intrinsics)
        self.rod_bottom_y_m = rod_attachment_y(object_mesh)
        self._object = _Group(object_mesh, Part.OBJECT)
        self._arm = ([_Group(m, Part.ARM) for m in arm_meshes(self.rod_bottom_y_m)]
                     if rig_occluders else [])
        H, W = intrinsics.height, intrinsics.width
        self._static_depth = np.full((H, W), np.inf, dtype=np.float32)
        self._static_cos = np.zeros((H, W), dtype=np.float32)
        self._static_part = np.zeros((H, W), dtype=np.uint8)
        camera_from_rig = np.asarray(np.linalg.inv(rig.rig_from_camera()), dtype=np.float64)
        statics = [(_merge(stand_meshes()), Part.STAND)] if rig_occluders else []
        if background:
            statics.append((background_meshes(), Part.BACKGROUND))
        for mesh, label in statics:
            _Group(mesh, label).cast(self.rays, camera_from_rig, self._static_depth,
                                     self._static_cos, self._static_part)
        for a in (self._static_depth, self._static_cos, self._static_part):
            a.setflags(write=False)

    def static_render(self) -> Render:
        """The parts that never move (stand, background): the same for every pose."""
        return Render(self._static_depth, self._static_cos, self._static_part)

    # ---------------------------------------------------------------- transforms
    def rig_from_arm(self, pitch_ticks: float) -> NDArray[np.float64]:
        """The pitch part of the chain (rig <- arm)."""
        return np.asarray(np.linalg.inv(self.rig.object_from_rig(self.rig.yaw.zero_ticks,
                                                                  pitch_ticks)))

    def camera_from_arm(self, pitch_ticks: float) -> NDArray[np.float64]:
        return np.asarray(np.linalg.inv(self.rig.rig_from_camera()) @ self.rig_from_arm(
            pitch_ticks))

    def camera_from_object(self, yaw_ticks: float, pitch_ticks: float,
                           pose_error: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """Where the object is: ``rig.camera_from_object`` with ``pose_error`` (a 4x4
        rigid transform) inserted between the arm and the object."""
        if pose_error is None:
            return self.rig.camera_from_object(yaw_ticks, pitch_ticks)
        arm_from_object = np.linalg.inv(self.rig.object_from_rig(yaw_ticks, pitch_ticks)
                                        @ self.rig_from_arm(pitch_ticks))
        return np.asarray(self.camera_from_arm(pitch_ticks) @ pose_error @ arm_from_object)

    # ------------------------------------------------------------------ render
    def render(self, yaw_ticks: float, pitch_ticks: float,
               pose_error: NDArray[np.float64] | None = None) -> Render:
        """Noise-free depth of the rig at this encoder pose."""
        depth = self._static_depth.copy()
        cos = self._static_cos.copy()
        part = self._static_part.copy()
        boxes = []
        camera_from_arm = self.camera_from_arm(pitch_ticks)
        for group in self._arm:
            boxes.append(group.cast(self.rays, camera_from_arm, depth, cos, part))
        boxes.append(self._object.cast(self.rays, self.camera_from_object(
            yaw_ticks, pitch_ticks, pose_error), depth, cos, part))
        boxes = [b for b in boxes if b[1] > b[0]]
        dyn = ((min(b[0] for b in boxes), max(b[1] for b in boxes),
                min(b[2] for b in boxes), max(b[3] for b in boxes)) if boxes else (0, 0, 0, 0))
        return Render(depth_m=depth, cos_incidence=cos, part=part, dynamic_box=dyn)

