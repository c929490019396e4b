"""Capture <-> ROS 2 messages (as the nested dicts / decoded objects of mcap-ros2-support).

One capture becomes this group of messages, all with log time ``capture.stamp_ns`` and
MCAP sequence number ``capture.index`` (written in this order; the capture message last):

* ``/joint_states`` (always): joint names ``yaw``, ``pitch``; positions are the read-back
  axis angles ``AxisConvention.angle_rad(ticks)`` in radians (unsigned: the sign of the
  axis is applied by the transform, not here);
* ``/tf`` (OK captures): ``object -> rig`` (``RigGeometry.object_from_rig``) and
  ``rig -> camera_depth_optical_frame`` (``RigGeometry.rig_from_camera``), so the tree is
  rooted at the object and a viewer with display frame ``object`` shows every cloud in the
  object frame;
* ``/camera/depth/camera_info`` and ``/camera/depth/image_rect_raw`` (when there is a depth
  frame): 16UC1, little endian, units of ``depth_scale_m`` (stored in the capture message);
* ``/topo_nbv/cloud`` (OK captures): float32 x, y, z in the camera frame, metres;
* ``/topo_nbv/capture`` (always, last).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from recordings.errors import InvalidCaptureError
from recordings.rig import RigGeometry
from recordings.schemas import (
    DEPTH_ENCODING,
    FRAME_CAMERA,
    FRAME_OBJECT,
    FRAME_RIG,
    JOINT_PITCH,
    JOINT_YAW,
    POINT_FIELD_FLOAT32,
    STATUS_FAILED,
    STATUS_OK,
    TOPIC_CAMERA_INFO,
    TOPIC_CAPTURE,
    TOPIC_CLOUD,
    TOPIC_DEPTH,
    TOPIC_JOINT_STATES,
    TOPIC_TF,
    Topic,
)
from recordings.types import CameraIntrinsics, Capture, CaptureStatus

UINT32_MAX = 2**32 - 1
INT32_MAX = 2**31 - 1


# --------------------------------------------------------------------------- time
def ns_to_time(stamp_ns: int) -> dict[str, int]:
    """Nanoseconds since the epoch -> builtin_interfaces/Time."""
    if stamp_ns < 0:
        raise InvalidCaptureError(f"negative timestamp {stamp_ns} ns")
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    if sec > INT32_MAX:
        raise InvalidCaptureError(f"timestamp {stamp_ns} ns does not fit builtin_interfaces/Time")
    return {"sec": sec, "nanosec": nanosec}


def time_to_ns(t: Any) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


# --------------------------------------------------------------------- rotations
def matrix_to_quaternion(R: NDArray[np.float64]) -> tuple[float, float, float, float]:
    """Rotation matrix -> unit quaternion (x, y, z, w) with w >= 0 (Shepperd's method)."""
    m = np.asarray(R, dtype=np.float64)
    tr = float(m[0, 0] + m[1, 1] + m[2, 2])
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        w, x = 0.25 * s, (m[2, 1] - m[1, 2]) / s
        y, z = (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2.0
        w, x = (m[2, 1] - m[1, 2]) / s, 0.25 * s
        y, z = (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2.0
        w, x = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s
        y, z = 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2.0
        w, x = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s
        y, z = (m[1, 2] + m[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w], dtype=np.float64)
    q /= np.linalg.norm(q)
    if q[3] < 0:
        q = -q
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])


def quaternion_to_matrix(x: float, y: float, z: float, w: float) -> NDArray[np.float64]:
    """Unit quaternion (x, y, z, w) -> 3x3 rotation matrix."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _transform_stamped(
    T: NDArray[np.float64], parent: str, child: str, stamp: dict[str, int]
) -> dict[str, Any]:
    qx, qy, qz, qw = matrix_to_quaternion(T[:3, :3])
    return {
        "header": {"stamp": stamp, "frame_id": parent},
        "child_frame_id": child,
        "transform": {
            "translation": {"x": float(T[0, 3]), "y": float(T[1, 3]), "z": float(T[2, 3])},
            "rotation": {"x": qx, "y": qy, "z": qz, "w": qw},
        },
    }


def transform_from_msg(ts: Any) -> NDArray[np.float64]:
    """geometry_msgs/TransformStamped (decoded) -> 4x4 parent_from_child."""
    r = ts.transform.rotation
    t = ts.transform.translation
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(r.x, r.y, r.z, r.w)
    T[:3, 3] = (t.x, t.y, t.z)
    return T


# ------------------------------------------------------------------ validation
def _checked_points(capture: Capture) -> NDArray[np.float32]:
    pts = np.asarray(capture.points_m)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InvalidCaptureError(
            f"capture {capture.index}: points_m must have shape (N, 3), got {pts.shape}"
        )
    if not np.issubdtype(pts.dtype, np.floating):
        raise InvalidCaptureError(
            f"capture {capture.index}: points_m must be float, got {pts.dtype}"
        )
    if pts.shape[0] > UINT32_MAX // 12:
        raise InvalidCaptureError(f"capture {capture.index}: too many points ({pts.shape[0]})")
    return np.ascontiguousarray(pts, dtype="<f4")


def _checked_depth(capture: Capture) -> NDArray[np.uint16] | None:
    if capture.depth is None:
        return None
    depth = np.asarray(capture.depth)
    if depth.ndim != 2 or depth.dtype != np.uint16:
        raise InvalidCaptureError(
            f"capture {capture.index}: depth must be a 2-D uint16 array, "
            f"got shape {depth.shape} dtype {depth.dtype}"
        )
    return np.ascontiguousarray(depth, dtype="<u2")


# ---------------------------------------------------------------- encoding
@dataclass(frozen=True)
class EncodedMessage:
    """One message of a capture's group, as a nested dict ready for the CDR encoder."""

    topic: Topic
    message: dict[str, Any]


def camera_info_msg(intr: CameraIntrinsics, stamp: dict[str, int]) -> dict[str, Any]:
    k = [intr.fx, 0.0, intr.ppx, 0.0, intr.fy, intr.ppy, 0.0, 0.0, 1.0]
    p = [intr.fx, 0.0, intr.ppx, 0.0, 0.0, intr.fy, intr.ppy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return {
        "header": {"stamp": stamp, "frame_id": FRAME_CAMERA},
        "height": intr.height,
        "width": intr.width,
        "distortion_model": intr.distortion_model,
        "d": [float(c) for c in intr.coeffs],
        "k": k,
        "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "p": p,
        "binning_x": 0,
        "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
    }


def capture_to_messages(
    capture: Capture,
    rig: RigGeometry,
    session_id: str,
    default_intrinsics: CameraIntrinsics | None,
) -> list[EncodedMessage]:
    """The group of messages that records ``capture`` (capture message last).

    Raises :class:`InvalidCaptureError` (nothing written yet) on malformed input.
    """
    if not 0 <= capture.index <= UINT32_MAX:
        raise InvalidCaptureError(f"capture index {capture.index} outside 0..{UINT32_MAX}")
    for name in ("goal_yaw_ticks", "goal_pitch_ticks", "yaw_ticks", "pitch_ticks"):
        v = getattr(capture, name)
        if not -(2**31) <= int(v) <= INT32_MAX:
            raise InvalidCaptureError(f"capture {capture.index}: {name}={v} is not an int32")
    ok = capture.status is CaptureStatus.OK
    pts = _checked_points(capture)
    depth = _checked_depth(capture)
    if not ok and (pts.shape[0] > 0 or depth is not None):
        raise InvalidCaptureError(
            f"capture {capture.index} has status FAILED but carries a cloud or depth frame; "
            "failed captures are recorded without data"
        )
    intr = capture.intrinsics if capture.intrinsics is not None else default_intrinsics
    if depth is not None:
        if intr is None:
            raise InvalidCaptureError(
                f"capture {capture.index} has a depth frame but no intrinsics "
                "(set Capture.intrinsics or SessionMeta.intrinsics)"
            )
        if (intr.height, intr.width) != depth.shape:
            raise InvalidCaptureError(
                f"capture {capture.index}: depth is {depth.shape[1]}x{depth.shape[0]} but "
                f"intrinsics are {intr.width}x{intr.height}"
            )
    stamp = ns_to_time(capture.stamp_ns)
    header_cam = {"stamp": stamp, "frame_id": FRAME_CAMERA}
    yaw_rad = rig.yaw.angle_rad(capture.yaw_ticks)
    pitch_rad = rig.pitch.angle_rad(capture.pitch_ticks)

    out: list[EncodedMessage] = [
        EncodedMessage(
            TOPIC_JOINT_STATES,
            {
                "header": {"stamp": stamp, "frame_id": ""},
                "name": [JOINT_YAW, JOINT_PITCH],
                "position": [yaw_rad, pitch_rad],
                "velocity": [],
                "effort": [],
            },
        )
    ]
    if ok:
        T_obj_rig = rig.object_from_rig(capture.yaw_ticks, capture.pitch_ticks)
        T_rig_cam = rig.rig_from_camera()
        out.append(
            EncodedMessage(
                TOPIC_TF,
                {
                    "transforms": [
                        _transform_stamped(T_obj_rig, FRAME_OBJECT, FRAME_RIG, stamp),
                        _transform_stamped(T_rig_cam, FRAME_RIG, FRAME_CAMERA, stamp),
                    ]
                },
            )
        )
    if intr is not None and (depth is not None or capture.intrinsics is not None):
        out.append(EncodedMessage(TOPIC_CAMERA_INFO, camera_info_msg(intr, stamp)))
    if depth is not None:
        h, w = depth.shape
        out.append(
            EncodedMessage(
                TOPIC_DEPTH,
                {
                    "header": header_cam,
                    "height": h,
                    "width": w,
                    "encoding": DEPTH_ENCODING,
                    "is_bigendian": 0,
                    "step": 2 * w,
                    "data": depth.tobytes(),
                },
            )
        )
    if ok:
        n = int(pts.shape[0])
        out.append(
            EncodedMessage(
                TOPIC_CLOUD,
                {
                    "header": header_cam,
                    "height": 1,
                    "width": n,
                    "fields": [
                        {"name": axis, "offset": 4 * i, "datatype": POINT_FIELD_FLOAT32,
                         "count": 1}
                        for i, axis in enumerate("xyz")
                    ],
                    "is_bigendian": False,
                    "point_step": 12,
                    "row_step": 12 * n,
                    "data": pts.tobytes(),
                    "is_dense": bool(np.isfinite(pts).all()),
                },
            )
        )
    depth_scale = intr.depth_scale_m if intr is not None else 0.0
    out.append(
        EncodedMessage(
            TOPIC_CAPTURE,
            {
                "header": header_cam,
                "index": int(capture.index),
                "object_name": capture.object_name,
                "session_id": session_id,
                "status": STATUS_OK if ok else STATUS_FAILED,
                "failure_reason": capture.failure_reason,
                "goal_yaw_ticks": int(capture.goal_yaw_ticks),
                "goal_pitch_ticks": int(capture.goal_pitch_ticks),
                "yaw_ticks": int(capture.yaw_ticks),
                "pitch_ticks": int(capture.pitch_ticks),
                "yaw_rad": yaw_rad,
                "pitch_rad": pitch_rad,
                "reached_tolerance": bool(capture.reached_tolerance),
                "move_started": ns_to_time(capture.move_started_ns),
                "move_duration_s": float(capture.move_duration_s),
                "point_count": int(pts.shape[0]) if ok else 0,
                "has_depth": depth is not None,
                "depth_scale_m": float(depth_scale),
            },
        )
    )
    return out


def required_topics(capture_msg: Any) -> set[str]:
    """Topics a complete group must hold, given its decoded capture message."""
    req = {TOPIC_JOINT_STATES.name, TOPIC_CAPTURE.name}
    if int(capture_msg.status) == STATUS_OK:
        req |= {TOPIC_TF.name, TOPIC_CLOUD.name}
    if bool(capture_msg.has_depth):
        req |= {TOPIC_DEPTH.name, TOPIC_CAMERA_INFO.name}
    return req


# ---------------------------------------------------------------- decoding
def points_from_msg(msg: Any) -> NDArray[np.float32]:
    """sensor_msgs/PointCloud2 (decoded) with float32 x, y, z -> (N, 3) float32."""
    n = int(msg.width) * int(msg.height)
    offsets: dict[str, int] = {}
    for f in msg.fields:
        if f.name in ("x", "y", "z"):
            if int(f.datatype) != POINT_FIELD_FLOAT32 or int(f.count) != 1:
                raise ValueError(f"PointCloud2 field {f.name} is not a single float32")
            offsets[f.name] = int(f.offset)
    if set(offsets) != {"x", "y", "z"}:
        raise ValueError(f"PointCloud2 lacks x/y/z fields (has {sorted(offsets)})")
    step = int(msg.point_step)
    data = bytes(msg.data)
    if len(data) < n * step:
        raise ValueError(f"PointCloud2 data holds {len(data)} bytes, expected {n * step}")
    order = ">" if msg.is_bigendian else "<"
    if step == 12 and (offsets["x"], offsets["y"], offsets["z"]) == (0, 4, 8):
        flat = np.frombuffer(data, dtype=f"{order}f4", count=3 * n)
        return np.array(flat.reshape(n, 3), dtype=np.float32)
    dtype = np.dtype(
        {"names": ["x", "y", "z"], "formats": [f"{order}f4"] * 3,
         "offsets": [offsets["x"], offsets["y"], offsets["z"]], "itemsize": step}
    )
    rec = np.frombuffer(data, dtype=dtype, count=n)
    return np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float32)


def depth_from_msg(msg: Any) -> NDArray[np.uint16]:
    """sensor_msgs/Image 16UC1 (decoded) -> (H, W) uint16."""
    if msg.encoding not in (DEPTH_ENCODING, "mono16"):
        raise ValueError(f"depth image encoding is {msg.encoding!r}, expected {DEPTH_ENCODING}")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = bytes(msg.data)
    if step < 2 * w or len(data) < h * step:
        raise ValueError(f"depth image data too short for {w}x{h} (step {step})")
    order = ">" if msg.is_bigendian else "<"
    rows = np.frombuffer(data, dtype=np.uint8, count=h * step).reshape(h, step)[:, : 2 * w]
    return np.ascontiguousarray(rows).view(f"{order}u2").astype(np.uint16).reshape(h, w)


def intrinsics_from_msg(msg: Any, depth_scale_m: float) -> CameraIntrinsics:
    k = list(msg.k)
    return CameraIntrinsics(
        width=int(msg.width),
        height=int(msg.height),
        fx=float(k[0]),
        fy=float(k[4]),
        ppx=float(k[2]),
        ppy=float(k[5]),
        distortion_model=str(msg.distortion_model),
        coeffs=tuple(float(c) for c in msg.d),
        depth_scale_m=float(depth_scale_m),
    )


def capture_from_messages(
    capture_msg: Any,
    cloud_msg: Any | None,
    depth_msg: Any | None,
    camera_info_msg: Any | None,
) -> Capture:
    """Rebuild a :class:`Capture` from its decoded messages (depth optional)."""
    ok = int(capture_msg.status) == STATUS_OK
    points = points_from_msg(cloud_msg) if cloud_msg is not None else np.zeros((0, 3), np.float32)
    if ok and cloud_msg is not None and int(capture_msg.point_count) != points.shape[0]:
        raise ValueError(f"capture {int(capture_msg.index)}: the capture message states "
                         f"{int(capture_msg.point_count)} points, its cloud holds "
                         f"{points.shape[0]}")
    depth = depth_from_msg(depth_msg) if depth_msg is not None else None
    intr = (
        intrinsics_from_msg(camera_info_msg, float(capture_msg.depth_scale_m))
        if camera_info_msg is not None
        else None
    )
    return Capture(
        index=int(capture_msg.index),
        object_name=str(capture_msg.object_name),
        status=CaptureStatus.OK if ok else CaptureStatus.FAILED,
        goal_yaw_ticks=int(capture_msg.goal_yaw_ticks),
        goal_pitch_ticks=int(capture_msg.goal_pitch_ticks),
        yaw_ticks=int(capture_msg.yaw_ticks),
        pitch_ticks=int(capture_msg.pitch_ticks),
        reached_tolerance=bool(capture_msg.reached_tolerance),
        move_duration_s=float(capture_msg.move_duration_s),
        stamp_ns=time_to_ns(capture_msg.header.stamp),
        points_m=points,
        depth=depth,
        intrinsics=intr,
        failure_reason=str(capture_msg.failure_reason),
        move_started_ns=time_to_ns(capture_msg.move_started),
    )
