"""Depth frame -> filtered frame -> point cloud -> crop: shared by the real and the
simulated D415 (both hand librealsense depth frames to :class:`DepthProcessor`).

The cloud is computed by ``rs.pointcloud`` in the camera optical frame (metres), invalid
(zero-depth) points are dropped and the rest is cropped to an axis-aligned cube of
half-extent ``h`` around the object centre. Because the rig frame differs from the
camera frame only by a rotation of pi about Y and a translation, this cube is the same
as the original release's +-0.1 m cube in the rig frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daemon.camera.base import DepthFrame
from daemon.camera.config import CameraConfig, FilterChainConfig
from recordings.rig import RigGeometry
from recordings.types import CameraIntrinsics

# librealsense distortion model name -> sensor_msgs/CameraInfo name (as realsense-ros does)
_DISTORTION_TO_ROS = {
    "none": "plumb_bob",
    "brown_conrady": "plumb_bob",
    "modified_brown_conrady": "modified_brown_conrady",
    "inverse_brown_conrady": "inverse_brown_conrady",
    "ftheta": "equidistant",
    "kannala_brandt4": "equidistant",
}


def _f32(value: float) -> float:
    """librealsense keeps these as float32: the shortest decimal that round-trips
    (0.001, not 0.0010000000474974513), so equal settings compare equal."""
    return float(str(np.float32(value)))


def intrinsics_from_rs(intr: Any, depth_scale_m: float) -> CameraIntrinsics:
    """``rs.intrinsics`` (+ depth units) -> the recording format's intrinsics."""
    model = str(intr.model).split(".")[-1]
    return CameraIntrinsics(
        width=int(intr.width), height=int(intr.height), fx=_f32(intr.fx), fy=_f32(intr.fy),
        ppx=_f32(intr.ppx), ppy=_f32(intr.ppy),
        distortion_model=_DISTORTION_TO_ROS.get(model, model),
        coeffs=tuple(_f32(c) for c in intr.coeffs),
        depth_scale_m=_f32(depth_scale_m),
    )


def rs_intrinsics(ci: CameraIntrinsics) -> Any:
    """The recording format's intrinsics -> ``rs.intrinsics`` (for the software device)."""
    import pyrealsense2 as rs

    intr = rs.intrinsics()
    intr.width, intr.height = ci.width, ci.height
    intr.fx, intr.fy, intr.ppx, intr.ppy = ci.fx, ci.fy, ci.ppx, ci.ppy
    models = {"plumb_bob": rs.distortion.brown_conrady,
              "modified_brown_conrady": rs.distortion.modified_brown_conrady,
              "inverse_brown_conrady": rs.distortion.inverse_brown_conrady,
              "equidistant": rs.distortion.kannala_brandt4}
    intr.model = models.get(ci.distortion_model, rs.distortion.brown_conrady)
    intr.coeffs = [float(c) for c in ci.coeffs]
    return intr


def crop_to_box(points_m: NDArray[np.float32], centre_m: NDArray[np.float64],
                half_extent_m: float) -> NDArray[np.float32]:
    """Points (N, 3) with z > 0 and every coordinate within ``half_extent_m`` of
    ``centre_m`` (inclusive), as a new contiguous float32 array."""
    pts = np.asarray(points_m, dtype=np.float32).reshape(-1, 3)
    c = np.asarray(centre_m, dtype=np.float64).reshape(3)
    h = float(half_extent_m)
    z = pts[:, 2]
    zlo = max(c[2] - h, 0.0)
    keep = np.flatnonzero((z >= zlo) & (z <= c[2] + h) & (z > 0))
    sub = pts[keep]
    inside = (np.abs(sub[:, 0] - c[0]) <= h) & (np.abs(sub[:, 1] - c[1]) <= h)
    return np.ascontiguousarray(sub[inside], dtype=np.float32)


class FilterChain:
    """librealsense post-processing in the recommended order, each stage optional.

    The temporal filter is created anew for every :meth:`process` call, so its history
    only spans the frames of one capture (taken at rest) and never blends two poses.
    """

    def __init__(self, cfg: FilterChainConfig) -> None:
        import pyrealsense2 as rs

        self._cfg = cfg
        self._pre: list[Any] = []
        self._post: list[Any] = []
        if cfg.decimation.enabled:
            dec = rs.decimation_filter()
            dec.set_option(rs.option.filter_magnitude, float(cfg.decimation.magnitude))
            self._pre.append(dec)
        use_disparity = cfg.disparity_domain and (cfg.spatial.enabled or cfg.temporal.enabled)
        if use_disparity:
            self._pre.append(rs.disparity_transform(True))
        if cfg.spatial.enabled:
            sp = rs.spatial_filter()
            sp.set_option(rs.option.filter_magnitude, float(cfg.spatial.magnitude))
            sp.set_option(rs.option.filter_smooth_alpha, float(cfg.spatial.smooth_alpha))
            sp.set_option(rs.option.filter_smooth_delta, float(cfg.spatial.smooth_delta))
            sp.set_option(rs.option.holes_fill, float(cfg.spatial.holes_fill))
            self._pre.append(sp)
        if use_disparity:
            self._post.append(rs.disparity_transform(False))
        if cfg.hole_filling.enabled:
            hf = rs.hole_filling_filter()
            hf.set_option(rs.option.holes_fill, float(cfg.hole_filling.mode))
            self._post.append(hf)

    @property
    def stages(self) -> list[str]:
        """Names of the active stages, in order (for logs and tests)."""
        names = [type(f).__name__ for f in self._pre]
        if self._cfg.temporal.enabled:
            names.append("temporal_filter")
        return names + [type(f).__name__ for f in self._post]

    def _temporal(self) -> Any:
        import pyrealsense2 as rs

        t = self._cfg.temporal
        tf = rs.temporal_filter()
        tf.set_option(rs.option.filter_smooth_alpha, float(t.smooth_alpha))
        tf.set_option(rs.option.filter_smooth_delta, float(t.smooth_delta))
        tf.set_option(rs.option.holes_fill, float(t.persistence))
        return tf

    def process(self, frames: Sequence[Any]) -> Any:
        """Run every frame through the chain; return the last filtered frame."""
        if not frames:
            raise ValueError("FilterChain.process needs at least one frame")
        temporal = self._temporal() if self._cfg.temporal.enabled else None
        out: Any = None
        for frame in frames:
            f = frame
            for flt in self._pre:
                f = flt.process(f)
            if temporal is not None:
                f = temporal.process(f)
            for flt in self._post:
                f = flt.process(f)
            out = f
        return out


def pointcloud_vertices(pc: Any, frame: Any) -> NDArray[np.float32]:
    """All (H*W, 3) vertices of ``rs.pointcloud.calculate(frame)``, zeros where invalid."""
    points = pc.calculate(frame)
    return np.asanyarray(points.get_vertices()).view(np.float32).reshape(-1, 3)


class DepthProcessor:
    """Frames of one capture -> :class:`DepthFrame` (raw depth, intrinsics, cropped cloud)."""

    def __init__(self, config: CameraConfig, rig: RigGeometry) -> None:
        import pyrealsense2 as rs

        self.chain = FilterChain(config.filters)
        self.centre_m = rig.object_centre_camera_m()
        self.half_extent_m = config.crop_half_extent(rig.crop_half_extent_m)
        self._pc = rs.pointcloud()

    def cloud(self, frames: Sequence[Any]) -> NDArray[np.float32]:
        """Filtered, deprojected, cropped cloud of these frames (camera frame, metres)."""
        filtered = self.chain.process(frames)
        verts = pointcloud_vertices(self._pc, filtered)
        return crop_to_box(verts, self.centre_m, self.half_extent_m)

    def process(self, frames: Sequence[Any], stamp_ns: int) -> DepthFrame:
        """The DepthFrame of one capture; ``depth`` and ``intrinsics`` are those of the
        last raw (unfiltered) frame, ``points_m`` comes from the filtered frame."""
        raw = frames[-1].as_depth_frame()
        depth = np.array(np.asanyarray(raw.get_data()), dtype=np.uint16, copy=True)
        intr = raw.get_profile().as_video_stream_profile().get_intrinsics()
        intrinsics = intrinsics_from_rs(intr, raw.get_units())
        points = self.cloud(frames)
        return DepthFrame(depth=depth, intrinsics=intrinsics, points_m=points, stamp_ns=stamp_ns)
