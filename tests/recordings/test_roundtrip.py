"""Write -> read round trips of every message type, segments, resume and writer checks."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from scipy.spatial.transform import Rotation

from recordings.convert import matrix_to_quaternion, quaternion_to_matrix
from recordings.errors import InvalidCaptureError, WriterError
from recordings.layout import list_segments
from recordings.metadata import FORMAT_VERSION
from recordings.reader import open_session, read_file
from recordings.rig import RigGeometry
from recordings.synthetic import demo_intrinsics, demo_meta, make_demo_capture
from recordings.types import CameraIntrinsics, CaptureStatus
from recordings.writer import SessionWriter
from tests.recordings.conftest import ATTACHMENTS, assert_same_capture, demo_captures, write_session


def test_round_trip_every_field(session_dir: Path) -> None:
    caps = demo_captures(5, failed=(2,))
    # one OK capture without depth frame (cloud only)
    caps[3] = dataclasses.replace(caps[3], depth=None, intrinsics=None)
    meta = write_session(session_dir, caps)
    reader = open_session(session_dir)
    assert reader.meta == meta
    assert reader.meta.format_version == FORMAT_VERSION
    assert reader.meta.session_id == "s1"  # filled in from the directory name
    assert reader.attachments() == ATTACHMENTS
    back = list(reader.captures(load_depth=True))
    assert [c.index for c in back] == [0, 1, 2, 3, 4]
    for a, b in zip(caps, back, strict=True):
        assert_same_capture(a, b)
    assert back[2].status is CaptureStatus.FAILED
    assert back[2].failure_reason
    assert back[2].points_m.shape == (0, 3) and back[2].depth is None
    assert back[2].intrinsics is None
    assert back[0].intrinsics == caps[0].intrinsics
    assert back[3].depth is None and back[3].intrinsics is None
    # depth is only decoded on request
    assert all(c.depth is None for c in reader.captures())
    rep = reader.report
    assert rep.ok and rep.captures == 5 and rep.segments[0].failed == 1


def test_session_intrinsics_used_when_capture_has_none(session_dir: Path) -> None:
    caps = [dataclasses.replace(c, intrinsics=None) for c in demo_captures(2)]
    meta = write_session(session_dir, caps)
    back = list(open_session(session_dir).captures(load_depth=True))
    assert all(c.intrinsics == meta.intrinsics for c in back)


def test_ros_messages_carry_rig_conventions(session_dir: Path) -> None:
    """JointState radians, TF transforms and CameraInfo as documented in FORMAT.md."""
    caps = demo_captures(3)
    meta = write_session(session_dir, caps)
    rig = meta.rig
    from mcap_ros2.decoder import DecoderFactory

    with list_segments(session_dir)[0].open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        seen: set[str] = set()
        for _, channel, message, msg in reader.iter_decoded_messages():
            cap = caps[message.sequence]
            assert message.log_time == cap.stamp_ns
            seen.add(channel.topic)
            if channel.topic == "/joint_states":
                assert list(msg.name) == ["yaw", "pitch"]
                assert msg.position[0] == pytest.approx(rig.yaw.angle_rad(cap.yaw_ticks))
                assert msg.position[1] == pytest.approx(rig.pitch.angle_rad(cap.pitch_ticks))
                assert msg.position[1] == pytest.approx(
                    (cap.pitch_ticks - 2048) * 2 * math.pi / 4096)
            elif channel.topic == "/tf":
                t_obj_rig, t_rig_cam = msg.transforms
                assert (t_obj_rig.header.frame_id, t_obj_rig.child_frame_id) == ("object", "rig")
                assert (t_rig_cam.header.frame_id, t_rig_cam.child_frame_id) == (
                    "rig", "camera_depth_optical_frame")
                from recordings.convert import transform_from_msg

                chain = transform_from_msg(t_obj_rig) @ transform_from_msg(t_rig_cam)
                np.testing.assert_allclose(
                    chain, rig.object_from_camera(cap.yaw_ticks, cap.pitch_ticks), atol=1e-12)
            elif channel.topic == "/camera/depth/camera_info":
                intr = cap.intrinsics
                assert intr is not None
                assert (msg.width, msg.height) == (intr.width, intr.height)
                assert list(msg.k) == pytest.approx(
                    [intr.fx, 0, intr.ppx, 0, intr.fy, intr.ppy, 0, 0, 1])
                assert msg.header.frame_id == "camera_depth_optical_frame"
            elif channel.topic == "/camera/depth/image_rect_raw":
                assert msg.encoding == "16UC1" and msg.step == 2 * msg.width
            elif channel.topic == "/topo_nbv/cloud":
                assert [f.name for f in msg.fields] == ["x", "y", "z"]
                assert msg.point_step == 12 and msg.width == cap.points_m.shape[0]
                assert msg.header.frame_id == "camera_depth_optical_frame"
            elif channel.topic == "/topo_nbv/capture":
                assert msg.index == cap.index and msg.session_id == "s1"
                assert msg.yaw_ticks == cap.yaw_ticks
                assert msg.goal_pitch_ticks == cap.goal_pitch_ticks
        assert seen == {"/joint_states", "/tf", "/camera/depth/camera_info",
                        "/camera/depth/image_rect_raw", "/topo_nbv/cloud", "/topo_nbv/capture"}
        summary = reader.get_summary()
        assert summary is not None
        # one chunk per capture
        assert len(summary.chunk_indexes) == 3
        assert {m.name for m in reader.iter_metadata()} == {
            "topo_nbv.session", "topo_nbv.rig", "topo_nbv.segment"}
        rig_meta = next(m for m in reader.iter_metadata() if m.name == "topo_nbv.rig")
        assert RigGeometry.from_json(rig_meta.metadata["rig_geometry"]) == rig
        assert rig_meta.metadata["yaw_motor_id"] == "2"


def test_quaternion_agrees_with_scipy() -> None:
    rng = np.random.default_rng(3)
    rig = RigGeometry()
    mats = [rig.rig_from_camera()[:3, :3], np.diag([1.0, -1.0, -1.0]), np.eye(3)]
    mats += list(Rotation.random(50, random_state=4).as_matrix())
    mats += [rig.object_from_rig(int(rng.integers(0, 4096)), int(rng.integers(1024, 3073)))[:3, :3]
             for _ in range(20)]
    for R in mats:
        q = matrix_to_quaternion(R)
        ref = Rotation.from_matrix(R).as_quat()  # (x, y, z, w)
        ref = -ref if ref[3] < 0 else ref
        np.testing.assert_allclose(np.abs(q), np.abs(ref), atol=1e-9)
        np.testing.assert_allclose(quaternion_to_matrix(*q), R, atol=1e-9)


def test_segments_rotate_and_resume_continues(session_dir: Path) -> None:
    caps = demo_captures(7)
    write_session(session_dir, caps[:5], captures_per_segment=2)
    assert [p.name for p in list_segments(session_dir)] == [
        "segment-00000.mcap", "segment-00001.mcap", "segment-00002.mcap"]
    before = {p: p.read_bytes() for p in list_segments(session_dir)}
    # resume: a new writer never touches existing files, continues at the next number
    meta = open_session(session_dir).meta
    with SessionWriter(session_dir, meta, captures_per_segment=2, fsync=False) as w:
        assert w.resumed and w.segment_path is not None
        assert w.segment_path.name == "segment-00003.mcap"
        for c in caps[5:]:
            w.write_capture(c)
    assert all(p.read_bytes() == data for p, data in before.items())
    back = list(open_session(session_dir).captures())
    assert [c.index for c in back] == list(range(7))
    for a, b in zip(caps, back, strict=True):
        assert_same_capture(a, b, depth=False)
    # per-segment reading
    assert [c.index for c in read_file(list_segments(session_dir)[1])] == [2, 3]


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_other_compressions(session_dir: Path, compression: str) -> None:
    caps = demo_captures(2)
    write_session(session_dir, caps, compression=compression)
    back = list(open_session(session_dir, validate_crcs=True).captures(load_depth=True))
    for a, b in zip(caps, back, strict=True):
        assert_same_capture(a, b)
    with list_segments(session_dir)[0].open("rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        expected = "" if compression == "none" else compression
        assert {c.compression for c in summary.chunk_indexes} == {expected}


def test_invalid_capture_rejected_writer_stays_usable(session_dir: Path) -> None:
    caps = demo_captures(3)
    meta = demo_meta(planned_poses=3)
    with SessionWriter(session_dir, meta, fsync=False) as w:
        w.write_capture(caps[0])
        bad = [
            dataclasses.replace(caps[1], points_m=np.zeros((5, 2), np.float32)),
            dataclasses.replace(caps[1], depth=np.zeros((4, 4), np.float32)),
            dataclasses.replace(caps[1], status=CaptureStatus.FAILED),  # failed but has data
            dataclasses.replace(caps[1], index=-1),
            dataclasses.replace(caps[1], intrinsics=demo_intrinsics(32, 24)),  # size mismatch
        ]
        for b in bad:
            with pytest.raises(InvalidCaptureError):
                w.write_capture(b)
        w.write_capture(caps[1])
        w.write_capture(caps[2])
    back = list(open_session(session_dir).captures())
    assert [c.index for c in back] == [0, 1, 2]
    assert open_session(session_dir).report.ok


def test_depth_without_any_intrinsics_rejected(session_dir: Path) -> None:
    meta = dataclasses.replace(demo_meta(), intrinsics=None)
    cap = dataclasses.replace(demo_captures(1)[0], intrinsics=None)
    with SessionWriter(session_dir, meta, fsync=False) as w, pytest.raises(
            InvalidCaptureError, match="intrinsics"):
        w.write_capture(cap)


def test_writer_refuses_wrong_version_and_foreign_session(session_dir: Path) -> None:
    with pytest.raises(WriterError, match="format version"):
        SessionWriter(session_dir, dataclasses.replace(demo_meta(), format_version=99))
    write_session(session_dir, demo_captures(1))
    other = demo_meta("other_object")
    with pytest.raises(WriterError, match="refusing"):
        SessionWriter(session_dir, other)
    with pytest.raises(WriterError, match="compression"):
        SessionWriter(session_dir, demo_meta(), compression="gzip")


def test_non_default_rig_and_intrinsics_round_trip(session_dir: Path) -> None:
    from recordings.rig import AxisConvention

    rig = RigGeometry(
        yaw=AxisConvention("yaw", 7, "y", +1, ticks_per_rev=4096, zero_ticks=0),
        camera_to_rig_translation_m=(0.0, 0.01, 0.5),
    )
    intr = CameraIntrinsics(16, 12, 10.5, 11.25, 7.5, 5.5, "brown_conrady",
                            (0.1, -0.2, 0.001, 0.0, 0.03), 0.00025)
    meta = demo_meta(rig=rig, intrinsics=intr, planned_poses=1)
    meta = dataclasses.replace(meta, extra={"note": "bench rig"}, schedule="stratified")
    cap = make_demo_capture(0, np.random.default_rng(0), rig=rig, intrinsics=intr)
    out = write_session(session_dir, [cap], meta=meta)
    r = open_session(session_dir)
    assert r.meta == out and r.meta.rig == rig and r.meta.extra == {"note": "bench rig"}
    (back,) = r.captures(load_depth=True)
    assert back.intrinsics == intr
    assert_same_capture(cap, back)
