"""ROS 2 message definitions, topics and frame names of the recording format.

The definitions are the standard ROS 2 interfaces (``ros2msg`` text, comments dropped)
in the concatenated form rosbag2 writes into MCAP schema records: the type itself, then
each dependency after a ``====`` separator line and a ``MSG: pkg/Name`` line. They are
checked field by field against the rosbags type store in the tests.
"""

from __future__ import annotations

from dataclasses import dataclass

_SEP = "=" * 80

_TIME = """int32 sec
uint32 nanosec"""

_HEADER = """builtin_interfaces/Time stamp
string frame_id"""

_POINT_FIELD = """uint8 INT8=1
uint8 UINT8=2
uint8 INT16=3
uint8 UINT16=4
uint8 INT32=5
uint8 UINT32=6
uint8 FLOAT32=7
uint8 FLOAT64=8
string name
uint32 offset
uint8 datatype
uint32 count"""

_POINT_CLOUD2 = """std_msgs/Header header
uint32 height
uint32 width
PointField[] fields
bool is_bigendian
uint32 point_step
uint32 row_step
uint8[] data
bool is_dense"""

_IMAGE = """std_msgs/Header header
uint32 height
uint32 width
string encoding
uint8 is_bigendian
uint32 step
uint8[] data"""

_ROI = """uint32 x_offset
uint32 y_offset
uint32 height
uint32 width
bool do_rectify"""

_CAMERA_INFO = """std_msgs/Header header
uint32 height
uint32 width
string distortion_model
float64[] d
float64[9] k
float64[9] r
float64[12] p
uint32 binning_x
uint32 binning_y
RegionOfInterest roi"""

_JOINT_STATE = """std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort"""

_VECTOR3 = """float64 x
float64 y
float64 z"""

_QUATERNION = """float64 x 0
float64 y 0
float64 z 0
float64 w 1"""

_TRANSFORM = """Vector3 translation
Quaternion rotation"""

_TRANSFORM_STAMPED = """std_msgs/Header header
string child_frame_id
Transform transform"""

_TF_MESSAGE = """geometry_msgs/TransformStamped[] transforms"""

# The project's own message: one per capture, written last in the capture's group.
_CAPTURE = """uint8 STATUS_OK=0
uint8 STATUS_FAILED=1
std_msgs/Header header
uint32 index
string object_name
string session_id
uint8 status
string failure_reason
int32 goal_yaw_ticks
int32 goal_pitch_ticks
int32 yaw_ticks
int32 pitch_ticks
float64 yaw_rad
float64 pitch_rad
bool reached_tolerance
builtin_interfaces/Time move_started
float64 move_duration_s
uint32 point_count
bool has_depth
float64 depth_scale_m"""


def _concat(main: str, *deps: tuple[str, str]) -> str:
    parts = [main]
    for name, text in deps:
        parts.append(f"{_SEP}\nMSG: {name}\n{text}")
    return "\n".join(parts) + "\n"


_DEP_TIME = ("builtin_interfaces/Time", _TIME)
_DEP_HEADER = ("std_msgs/Header", _HEADER)


@dataclass(frozen=True)
class RosSchema:
    """A ROS 2 message type as stored in an MCAP Schema record (encoding ``ros2msg``)."""

    name: str
    text: str


POINT_CLOUD2 = RosSchema(
    "sensor_msgs/msg/PointCloud2",
    _concat(_POINT_CLOUD2, _DEP_HEADER, _DEP_TIME, ("sensor_msgs/PointField", _POINT_FIELD)),
)
IMAGE = RosSchema("sensor_msgs/msg/Image", _concat(_IMAGE, _DEP_HEADER, _DEP_TIME))
CAMERA_INFO = RosSchema(
    "sensor_msgs/msg/CameraInfo",
    _concat(_CAMERA_INFO, _DEP_HEADER, _DEP_TIME, ("sensor_msgs/RegionOfInterest", _ROI)),
)
JOINT_STATE = RosSchema(
    "sensor_msgs/msg/JointState", _concat(_JOINT_STATE, _DEP_HEADER, _DEP_TIME)
)
TF_MESSAGE = RosSchema(
    "tf2_msgs/msg/TFMessage",
    _concat(
        _TF_MESSAGE,
        ("geometry_msgs/TransformStamped", _TRANSFORM_STAMPED),
        _DEP_HEADER,
        _DEP_TIME,
        ("geometry_msgs/Transform", _TRANSFORM),
        ("geometry_msgs/Vector3", _VECTOR3),
        ("geometry_msgs/Quaternion", _QUATERNION),
    ),
)
CAPTURE = RosSchema("topo_nbv_msgs/msg/Capture", _concat(_CAPTURE, _DEP_HEADER, _DEP_TIME))

ALL_SCHEMAS: tuple[RosSchema, ...] = (
    POINT_CLOUD2,
    IMAGE,
    CAMERA_INFO,
    JOINT_STATE,
    TF_MESSAGE,
    CAPTURE,
)

# Capture.status values (constants of topo_nbv_msgs/msg/Capture)
STATUS_OK = 0
STATUS_FAILED = 1
# sensor_msgs/PointField.FLOAT32
POINT_FIELD_FLOAT32 = 7


@dataclass(frozen=True)
class Topic:
    """A channel of the format: topic name and the ROS 2 type on it."""

    name: str
    schema: RosSchema


TOPIC_CLOUD = Topic("/topo_nbv/cloud", POINT_CLOUD2)
TOPIC_DEPTH = Topic("/camera/depth/image_rect_raw", IMAGE)
TOPIC_CAMERA_INFO = Topic("/camera/depth/camera_info", CAMERA_INFO)
TOPIC_JOINT_STATES = Topic("/joint_states", JOINT_STATE)
TOPIC_TF = Topic("/tf", TF_MESSAGE)
TOPIC_CAPTURE = Topic("/topo_nbv/capture", CAPTURE)

# Order in which a capture's messages are written; the capture message is always last.
TOPICS_IN_WRITE_ORDER: tuple[Topic, ...] = (
    TOPIC_JOINT_STATES,
    TOPIC_TF,
    TOPIC_CAMERA_INFO,
    TOPIC_DEPTH,
    TOPIC_CLOUD,
    TOPIC_CAPTURE,
)
TOPICS_BY_NAME: dict[str, Topic] = {t.name: t for t in TOPICS_IN_WRITE_ORDER}

# Frames (tf tree: object -> rig -> camera_depth_optical_frame)
FRAME_CAMERA = "camera_depth_optical_frame"
FRAME_RIG = "rig"
FRAME_OBJECT = "object"

JOINT_YAW = "yaw"
JOINT_PITCH = "pitch"

DEPTH_ENCODING = "16UC1"
