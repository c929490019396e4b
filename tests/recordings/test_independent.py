"""Independent readers decode our files: mcap's own ROS 2 decoder and rosbags.

rosbags (0.11) reads a bare ``.mcap`` file directly (``rosbags.rosbag2.Reader(path)``),
no ``metadata.yaml`` needed; it requires the footer/summary, so it reads finalized
segments (a footerless one must go through ``nbv-rec recover`` first). The standard
types are decoded with rosbags' own ROS 2 Humble type store (not our schema text), the
project type from the schema embedded in the file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from recordings import schemas
from recordings.layout import list_segments
from tests.recordings.conftest import demo_captures, write_session


def _check_decoded(topic: str, msg: Any, cap: Any) -> None:
    """Field checks shared by both independent readers (attribute access on both)."""
    if topic == "/topo_nbv/cloud":
        pts = np.frombuffer(bytes(msg.data), "<f4").reshape(-1, 3)
        np.testing.assert_array_equal(pts, cap.points_m)
        assert msg.header.frame_id == "camera_depth_optical_frame"
    elif topic == "/camera/depth/image_rect_raw":
        depth = np.frombuffer(bytes(msg.data), "<u2").reshape(msg.height, msg.width)
        np.testing.assert_array_equal(depth, cap.depth)
        assert msg.encoding == "16UC1"
    elif topic == "/camera/depth/camera_info":
        assert float(msg.k[0]) == cap.intrinsics.fx
    elif topic == "/joint_states":
        assert list(msg.name) == ["yaw", "pitch"]
    elif topic == "/tf":
        assert [t.child_frame_id for t in msg.transforms] == ["rig", "camera_depth_optical_frame"]
    elif topic == "/topo_nbv/capture":
        assert msg.index == cap.index
        assert (msg.yaw_ticks, msg.pitch_ticks) == (cap.yaw_ticks, cap.pitch_ticks)
        assert (msg.goal_yaw_ticks, msg.goal_pitch_ticks) == (
            cap.goal_yaw_ticks, cap.goal_pitch_ticks)
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == cap.stamp_ns
        assert msg.object_name == cap.object_name
    else:
        raise AssertionError(f"unexpected topic {topic}")


def test_mcap_library_ros2_decoder_reads_everything(session_dir: Path) -> None:
    caps = demo_captures(4, failed=(1,))
    write_session(session_dir, caps, captures_per_segment=3)
    count = 0
    for seg in list_segments(session_dir):
        with seg.open("rb") as f:
            reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
            header = reader.get_header()
            assert header.profile == "ros2"
            assert header.library.startswith("topo-nbv/")
            for schema, channel, message, msg in reader.iter_decoded_messages():
                assert schema is not None and schema.encoding == "ros2msg"
                assert channel.message_encoding == "cdr"
                _check_decoded(channel.topic, msg, caps[message.sequence])
                count += 1
    # 3 OK captures x 6 messages + 1 failed x 2 (joint state + capture)
    assert count == 3 * 6 + 2


def test_rosbags_reads_segments_with_its_own_type_store(session_dir: Path) -> None:
    caps = demo_captures(3)
    write_session(session_dir, caps)
    (seg,) = list_segments(session_dir)
    store = get_typestore(Stores.ROS2_HUMBLE)
    with RosbagsReader(seg) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert set(conns) == {t.name for t in schemas.TOPICS_IN_WRITE_ORDER}
        assert conns["/topo_nbv/cloud"].msgtype == "sensor_msgs/msg/PointCloud2"
        cap_conn = conns["/topo_nbv/capture"]
        store.register(get_types_from_msg(cap_conn.msgdef.data, cap_conn.msgtype))
        seen = 0
        for conn, timestamp, raw in reader.messages():
            msg = store.deserialize_cdr(raw, conn.msgtype)
            cap = caps[[c.stamp_ns for c in caps].index(timestamp)]
            _check_decoded(conn.topic, msg, cap)
            seen += 1
    assert seen == 3 * 6


def test_schema_text_matches_rosbags_standard_definitions() -> None:
    """Our hand-written ros2msg texts equal ROS 2's definitions (rosbags' Humble store)."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    checked = 0
    for s in schemas.ALL_SCHEMAS:
        types = get_types_from_msg(s.text, s.name)
        for name, definition in types.items():
            if name.startswith("topo_nbv_msgs/"):
                continue
            assert definition == store.fielddefs[name], name
            checked += 1
    assert checked >= 15
