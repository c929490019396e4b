"""Shared fixtures: small synthetic sessions (64x48 depth, a few hundred points)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from recordings.synthetic import demo_intrinsics, demo_meta, make_demo_capture
from recordings.types import Capture, CaptureStatus, SessionMeta
from recordings.writer import SessionWriter

ATTACHMENTS = {"motors.toml": b"[yaw]\nid = 2\n", "camera.json": b'{"preset": "default"}'}


def demo_captures(n: int, seed: int = 1, failed: tuple[int, ...] = ()) -> list[Capture]:
    rng = np.random.default_rng(seed)
    intr = demo_intrinsics()
    return [
        make_demo_capture(
            i, rng, intrinsics=intr, n_points=200,
            status=CaptureStatus.FAILED if i in failed else CaptureStatus.OK,
        )
        for i in range(n)
    ]


def write_session(
    session_dir: Path, captures: list[Capture], meta: SessionMeta | None = None, **kw: object
) -> SessionMeta:
    meta = meta or demo_meta(planned_poses=len(captures), seed=1)
    with SessionWriter(session_dir, meta, fsync=False, attachments=ATTACHMENTS,
                       **kw) as w:  # type: ignore[arg-type]
        for c in captures:
            w.write_capture(c)
        return w.meta


def assert_same_capture(a: Capture, b: Capture, *, depth: bool = True) -> None:
    for name in ("index", "object_name", "status", "goal_yaw_ticks", "goal_pitch_ticks",
                 "yaw_ticks", "pitch_ticks", "reached_tolerance", "move_duration_s",
                 "stamp_ns", "failure_reason", "move_started_ns"):
        assert getattr(a, name) == getattr(b, name), name
    assert a.points_m.dtype == np.float32 and b.points_m.dtype == np.float32
    np.testing.assert_array_equal(a.points_m, b.points_m)
    if depth:
        if a.depth is None or b.depth is None:
            assert a.depth is None and b.depth is None
        else:
            np.testing.assert_array_equal(a.depth, b.depth)


@pytest.fixture
def session_dir(tmp_path: Path) -> Path:
    return tmp_path / "rec" / "demo" / "s1"
