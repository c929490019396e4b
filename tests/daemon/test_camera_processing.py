"""The shared processing: rs.pointcloud + crop agree with an independent numpy
deprojection; the crop agrees with a brute-force reference; filter state per capture."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.camera.config import CameraConfig, FilterChainConfig, TemporalConfig
from daemon.camera.processing import (
    DepthProcessor,
    FilterChain,
    crop_to_box,
    intrinsics_from_rs,
    rs_intrinsics,
)
from daemon.sim.software_device import SoftwareDepthSensor
from recordings.rig import RigGeometry
from recordings.types import CameraIntrinsics

INTR = CameraIntrinsics(width=320, height=180, fx=230.0, fy=231.0, ppx=159.5, ppy=90.25,
                        depth_scale_m=0.001)
RIG = RigGeometry()


@pytest.fixture
def sensor() -> Iterator[SoftwareDepthSensor]:
    s = SoftwareDepthSensor(INTR, 30, "TEST-1", 0.001)
    s.open()
    yield s
    s.close()


def _frame(sensor: SoftwareDepthSensor, depth: np.ndarray) -> object:
    sensor.push(depth)
    frame = sensor.wait(1000)
    assert frame is not None
    return frame


def _random_depth(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    depth = rng.integers(480, 700, size=(INTR.height, INTR.width)).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.2] = 0
    return depth


def test_pointcloud_and_crop_agree_with_numpy_deprojection(sensor: SoftwareDepthSensor) -> None:
    depth = _random_depth(0)
    proc = DepthProcessor(CameraConfig(), RIG)
    got = proc.process([_frame(sensor, depth)], stamp_ns=123)
    # independent: pinhole deprojection of every valid pixel, then the crop by hand
    v, u = np.nonzero(depth)
    z = depth[v, u] * 0.001
    ref = np.stack([(u - INTR.ppx) / INTR.fx * z, (v - INTR.ppy) / INTR.fy * z, z], 1)
    c = RIG.object_centre_camera_m()
    ref = ref[np.all(np.abs(ref - c) <= 0.1, axis=1)]
    assert got.points_m.shape == ref.shape
    np.testing.assert_allclose(got.points_m, ref, atol=2e-6)
    np.testing.assert_array_equal(got.depth, depth)
    assert got.intrinsics == INTR
    assert got.stamp_ns == 123


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31), half=st.floats(0.01, 0.3),
       cx=st.floats(-0.2, 0.2), cz=st.floats(0.2, 1.0))
def test_crop_agrees_with_brute_force(seed: int, half: float, cx: float, cz: float) -> None:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.5, 1.5, size=(500, 3)).astype(np.float32)
    pts[rng.random(500) < 0.2] = 0.0  # invalid points are zeros
    centre = np.array([cx, 0.0, cz])
    got = crop_to_box(pts, centre, half)
    keep = [p for p in pts if p[2] > 0 and all(abs(float(p[i]) - centre[i]) <= half
                                               for i in range(3))]
    ref = np.array(keep, dtype=np.float32).reshape(-1, 3)
    np.testing.assert_array_equal(got, ref)
    assert got.dtype == np.float32 and got.flags.c_contiguous


def test_intrinsics_round_trip() -> None:
    intr = CameraIntrinsics(width=1280, height=720, fx=912.25, fy=911.5, ppx=641.0,
                            ppy=359.75, coeffs=(0.0, 0.0, 0.0, 0.0, 0.0), depth_scale_m=0.0001)
    assert intrinsics_from_rs(rs_intrinsics(intr), 0.0001) == intr


def test_temporal_state_does_not_leak_between_captures(sensor: SoftwareDepthSensor) -> None:
    chain = FilterChain(FilterChainConfig(temporal=TemporalConfig(enabled=True)))
    a, b = _random_depth(1), _random_depth(2)
    first = np.asanyarray(chain.process([_frame(sensor, a)]).get_data()).copy()
    chain.process([_frame(sensor, b)])  # another pose
    again = np.asanyarray(chain.process([_frame(sensor, a)]).get_data()).copy()
    np.testing.assert_array_equal(first, again)
    assert chain.stages == ["disparity_transform", "temporal_filter", "disparity_transform"]


def test_disparity_domain_can_be_switched_off() -> None:
    chain = FilterChain(FilterChainConfig(temporal=TemporalConfig(enabled=True),
                                          disparity_domain=False))
    assert chain.stages == ["temporal_filter"]
    assert FilterChain(FilterChainConfig()).stages == []
    with pytest.raises(ValueError, match="at least one"):
        FilterChain(FilterChainConfig()).process([])


def test_push_checks_the_frame_shape(sensor: SoftwareDepthSensor) -> None:
    with pytest.raises(ValueError, match=r"\(180, 320\) uint16"):
        sensor.push(np.zeros((10, 10), dtype=np.uint16))
