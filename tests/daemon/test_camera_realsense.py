"""The real D415 driver's rs.pipeline code, exercised by playing back a file recorded
from the software device (``enable_device_from_file``), and its missing-camera errors."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from daemon.camera.config import (
    CameraConfig,
    CaptureConfig,
    DecimationConfig,
    FilterChainConfig,
    HoleFillingConfig,
    SpatialConfig,
    TemporalConfig,
)
from daemon.camera.errors import (
    CameraNotFoundError,
    CameraStateError,
    DeviceLostError,
    FrameTimeoutError,
)
from daemon.camera.realsense import RealSenseCamera, list_serials
from daemon.errors import CameraError
from daemon.sim.camera import SimCamera
from daemon.sim.software_device import record_depth_file
from recordings.rig import RigGeometry

RIG = RigGeometry()
POSES = [(2048, 2048), (1024, 2300), (3000, 1800)]


def _capture_cfg(**kw: float) -> CaptureConfig:
    base: dict[str, float] = {"warmup_frames": 0, "settle_frames": 0, "frames_per_capture": 1,
                              "frame_timeout_ms": 150, "frame_retries": 1,
                              "reconnect_budget": 1, "reconnect_wait_s": 0.2}
    base.update(kw)
    return CaptureConfig(**base)  # type: ignore[arg-type]


def _cfg(**capture: float) -> CameraConfig:
    return dataclasses.replace(CameraConfig(), capture=_capture_cfg(**capture))


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list, object]:
    """Three simulated frames (perforated cube at three poses), recorded to .db3."""
    poses = iter(POSES)
    cam = SimCamera(_cfg(), RIG, "perforated_cube", lambda: next(poses), seed=5)
    with cam:
        frames = [cam.capture() for _ in POSES]
        intr = cam.intrinsics
    path = tmp_path_factory.mktemp("rec") / "sim_d415.db3"
    record_depth_file(path, [f.depth for f in frames], intr, serial="SIM-REC-1")
    return path, frames, intr


def test_playback_through_rs_pipeline_matches_the_sim_path(recording: tuple) -> None:
    path, frames, intr = recording
    with RealSenseCamera(_cfg(), RIG, playback_file=path) as cam:
        assert cam.is_playback
        assert cam.serial == "SIM-REC-1"
        assert cam.intrinsics == intr
        got = [cam.capture() for _ in frames]
    for played, simulated in zip(got, frames, strict=True):
        np.testing.assert_array_equal(played.depth, simulated.depth)
        # the same filter chain, rs.pointcloud and crop: the very same cloud
        np.testing.assert_array_equal(played.points_m, simulated.points_m)
        assert played.intrinsics.depth_scale_m == pytest.approx(0.001)
    assert cam.stats.captures == 3 and cam.stats.frame_timeouts == 0


def test_settle_and_warmup_frames_are_dropped(recording: tuple) -> None:
    path, frames, _ = recording
    cfg = _cfg(warmup_frames=1, settle_frames=1)
    with RealSenseCamera(cfg, RIG, playback_file=path) as cam:
        got = cam.capture()  # frame 0 is warm-up, frame 1 settle: this is frame 2
    np.testing.assert_array_equal(got.depth, frames[2].depth)
    assert cam.stats.frames == 3


def test_end_of_file_times_out_then_reconnect_replays(recording: tuple) -> None:
    path, frames, _ = recording
    with RealSenseCamera(_cfg(), RIG, playback_file=path) as cam:
        for _ in frames:
            cam.capture()
        again = cam.capture()  # no more frames: 2 timed-out waits, reconnect, frame 0
        assert cam.stats.frame_timeouts == 2
        assert cam.stats.reconnects == 1
        assert cam.stats.hardware_resets == 0  # a file has nothing to reset
    np.testing.assert_array_equal(again.depth, frames[0].depth)


def test_timeouts_beyond_the_budget_raise(recording: tuple) -> None:
    path, frames, _ = recording
    with RealSenseCamera(_cfg(reconnect_budget=0), RIG, playback_file=path) as cam:
        for _ in frames:
            cam.capture()
        with pytest.raises(FrameTimeoutError, match="150 ms") as info:
            cam.capture()
    assert info.value.timeouts == 2


def test_device_loss_is_detected(recording: tuple, monkeypatch: pytest.MonkeyPatch) -> None:
    path, frames, _ = recording
    with RealSenseCamera(_cfg(), RIG, playback_file=path) as cam:
        for _ in frames:
            cam.capture()
        monkeypatch.setattr(cam, "_device_present", lambda: False)
        with pytest.raises(DeviceLostError, match="SIM-REC-1"):
            cam.capture()
        assert cam.stats.device_losses >= 1


def test_filter_chain_in_the_recommended_order_on_playback(recording: tuple) -> None:
    path, frames, _ = recording
    chain = FilterChainConfig(decimation=DecimationConfig(enabled=True),
                              spatial=SpatialConfig(enabled=True),
                              temporal=TemporalConfig(enabled=True),
                              hole_filling=HoleFillingConfig(enabled=True))
    cfg = dataclasses.replace(_cfg(frames_per_capture=2), filters=chain)
    with RealSenseCamera(cfg, RIG, playback_file=path) as cam:
        assert cam._processor is not None
        assert cam._processor.chain.stages == [
            "decimation_filter", "disparity_transform", "spatial_filter", "temporal_filter",
            "disparity_transform", "hole_filling_filter"]
        got = cam.capture()
    assert got.depth.shape == (720, 1280)  # raw frame, raw intrinsics
    assert got.intrinsics.width == 1280
    assert 0.1 * len(frames[1].points_m) < len(got.points_m) < 0.6 * len(frames[1].points_m)
    centre = RIG.object_centre_camera_m()
    assert np.all(np.abs(got.points_m - centre) <= 0.1 + 1e-6)


def test_missing_recording_is_a_clear_error(tmp_path: Path) -> None:
    cam = RealSenseCamera(_cfg(), RIG, playback_file=tmp_path / "nope.db3")
    with pytest.raises(CameraNotFoundError, match=r"nope\.db3"):
        cam.connect()
    with pytest.raises(CameraStateError):
        cam.capture()


needs_no_camera = pytest.mark.skipif(bool(list_serials()), reason="a RealSense is attached")


@needs_no_camera
def test_missing_camera_message_lists_serials_and_gives_a_usb_hint() -> None:
    cam = RealSenseCamera(_cfg(), RIG)
    with pytest.raises(CameraNotFoundError) as info:
        cam.connect()
    msg = str(info.value)
    assert "serial numbers seen: none" in msg
    assert "USB 3" in msg and "8086:0ad3" in msg and "udev" in msg
    assert isinstance(info.value, CameraError)
    assert not cam.connected


@needs_no_camera
def test_asking_for_a_serial_names_it() -> None:
    with pytest.raises(CameraNotFoundError, match="'123456789'"):
        RealSenseCamera(_cfg(), RIG, serial="123456789").connect()


def test_serial_and_playback_are_exclusive(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="either"):
        RealSenseCamera(_cfg(), RIG, serial="1", playback_file=tmp_path / "x.db3")


def test_record_refuses_other_suffixes(tmp_path: Path, recording: tuple) -> None:
    _, frames, intr = recording
    with pytest.raises(ValueError, match=r"\.db3"):
        record_depth_file(tmp_path / "x.bag", [frames[0].depth], intr)
