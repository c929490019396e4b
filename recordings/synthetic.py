"""Synthetic captures and sessions (tests, benchmarks, the interim ``make demo``).

Everything is drawn from the ``numpy.random.Generator`` passed in, so a seed reproduces
the data exactly. The scene is a sphere at the object centre seen by a pinhole camera in
front of a back wall; the cloud is the camera-facing half of the sphere, cropped as the
daemon would (camera frame, metres).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from recordings.layout import new_session_id, session_dir
from recordings.metadata import FORMAT_VERSION
from recordings.rig import RigGeometry
from recordings.segment import software_version
from recordings.types import CameraIntrinsics, Capture, CaptureStatus, SessionMeta
from recordings.writer import SessionWriter

SPHERE_RADIUS_M = 0.08
WALL_DISTANCE_M = 1.2


def demo_intrinsics(width: int = 64, height: int = 48) -> CameraIntrinsics:
    """D415-like intrinsics scaled to ``width`` x ``height`` (about 65 deg horizontal FOV)."""
    f = width / (2.0 * math.tan(math.radians(65.0) / 2.0))
    return CameraIntrinsics(width=width, height=height, fx=f, fy=f,
                            ppx=(width - 1) / 2.0, ppy=(height - 1) / 2.0)


def demo_meta(
    object_name: str = "demo",
    *,
    planned_poses: int = 20,
    seed: int = 0,
    intrinsics: CameraIntrinsics | None = None,
    rig: RigGeometry | None = None,
    session_id: str = "",
) -> SessionMeta:
    return SessionMeta(
        object_name=object_name,
        seed=seed,
        planned_poses=planned_poses,
        software_version=software_version(),
        format_version=FORMAT_VERSION,
        rig=rig or RigGeometry(),
        intrinsics=intrinsics or demo_intrinsics(),
        schedule="uniform",
        session_id=session_id,
    )


def demo_depth(
    intr: CameraIntrinsics, rig: RigGeometry, rng: np.random.Generator, noise_mm: float = 2.0
) -> NDArray[np.uint16]:
    """Depth frame (z16, depth_scale units) of the sphere in front of a wall, with noise."""
    centre = rig.object_centre_camera_m()
    v, u = np.mgrid[0 : intr.height, 0 : intr.width].astype(np.float64)
    dx = (u - intr.ppx) / intr.fx
    dy = (v - intr.ppy) / intr.fy
    # ray p = t * (dx, dy, 1); sphere |p - c| = r  ->  a t^2 - 2 b t + cc = 0
    a = dx * dx + dy * dy + 1.0
    b = dx * centre[0] + dy * centre[1] + centre[2]
    cc = float(centre @ centre) - SPHERE_RADIUS_M**2
    disc = b * b - a * cc
    z = np.full(a.shape, WALL_DISTANCE_M)
    hit = disc > 0
    z[hit] = (b[hit] - np.sqrt(disc[hit])) / a[hit]
    z = z + rng.normal(0.0, noise_mm * 1e-3, z.shape)
    depth = np.round(z / intr.depth_scale_m)
    depth[rng.random(z.shape) < 0.02] = 0  # invalid pixels, as a real sensor has
    return np.clip(depth, 0, 65535).astype(np.uint16)


def demo_points(n_points: int, rig: RigGeometry, rng: np.random.Generator) -> NDArray[np.float32]:
    """Points on the camera-facing half of the sphere, camera frame, metres."""
    d = rng.normal(size=(n_points, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[:, 2] = -np.abs(d[:, 2])  # facing the camera (towards -z from the centre)
    pts = rig.object_centre_camera_m() + SPHERE_RADIUS_M * d
    pts += rng.normal(0.0, 0.001, pts.shape)
    return pts.astype(np.float32)


def make_demo_capture(
    index: int,
    rng: np.random.Generator,
    *,
    object_name: str = "demo",
    rig: RigGeometry | None = None,
    intrinsics: CameraIntrinsics | None = None,
    n_points: int = 500,
    with_depth: bool = True,
    status: CaptureStatus = CaptureStatus.OK,
    stamp_ns: int | None = None,
) -> Capture:
    """One synthetic capture at a uniformly drawn pose (failed ones carry no data)."""
    rig = rig or RigGeometry()
    intr = intrinsics or demo_intrinsics()
    goal_yaw = int(rng.integers(rig.yaw.min_ticks, rig.yaw.max_ticks + 1))
    goal_pitch = int(rng.integers(rig.pitch.min_ticks, rig.pitch.max_ticks + 1))
    yaw = int(np.clip(goal_yaw + rng.integers(-3, 4), rig.yaw.min_ticks, rig.yaw.max_ticks))
    pitch = int(np.clip(goal_pitch + rng.integers(-3, 4), rig.pitch.min_ticks,
                        rig.pitch.max_ticks))
    move_s = float(rng.uniform(0.5, 3.0))
    stamp = stamp_ns if stamp_ns is not None else 1_700_000_000_000_000_000 + index * 10**9
    ok = status is CaptureStatus.OK
    return Capture(
        index=index,
        object_name=object_name,
        status=status,
        goal_yaw_ticks=goal_yaw,
        goal_pitch_ticks=goal_pitch,
        yaw_ticks=yaw,
        pitch_ticks=pitch,
        reached_tolerance=ok,
        move_duration_s=move_s,
        stamp_ns=stamp,
        points_m=demo_points(n_points, rig, rng) if ok else np.zeros((0, 3), np.float32),
        depth=demo_depth(intr, rig, rng) if ok and with_depth else None,
        intrinsics=intr if ok and with_depth else None,
        failure_reason="" if ok else "move timed out after 12 s (synthetic)",
        move_started_ns=stamp - int(move_s * 1e9),
    )


def write_demo_session(
    root: Path,
    object_name: str = "demo",
    *,
    n_captures: int = 20,
    seed: int = 0,
    width: int = 64,
    height: int = 48,
    n_points: int = 500,
    failed_every: int = 0,
    captures_per_segment: int = 500,
    session_id: str | None = None,
    fsync: bool = False,
    attachments: dict[str, bytes] | None = None,
) -> Path:
    """Write a synthetic session under ``root`` (layout ``root/object/session``); its dir.

    ``failed_every = k > 0`` records every k-th capture as FAILED.
    """
    rng = np.random.default_rng(seed)
    intr = demo_intrinsics(width, height)
    sid = session_id or new_session_id(suffix=f"{seed:04d}")
    meta = demo_meta(object_name, planned_poses=n_captures, seed=seed, intrinsics=intr,
                     session_id=sid)
    out = session_dir(Path(root), object_name, sid)
    now = time.time_ns()
    with SessionWriter(out, meta, captures_per_segment=captures_per_segment, fsync=fsync,
                       attachments=attachments) as w:
        for i in range(n_captures):
            failed = failed_every > 0 and i % failed_every == failed_every - 1
            w.write_capture(
                make_demo_capture(
                    i, rng, object_name=object_name, rig=meta.rig, intrinsics=intr,
                    n_points=n_points,
                    status=CaptureStatus.FAILED if failed else CaptureStatus.OK,
                    stamp_ns=now + i * 10**9,
                )
            )
    return out
