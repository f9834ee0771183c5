"""The wire contract of bridgenav: pydantic message types, the codec, key expressions.

>>> from bridgenav.msgs import Header, RobotPoseMsg, decode, encode, keys
>>> msg = RobotPoseMsg(header=Header(stamp_ns=0, frame_id="map"), x_m=0.0, y_m=0.0, yaw_rad=0.0)
>>> decode(encode(msg), RobotPoseMsg).x_m
0.0
>>> keys.pose("ara1")
'bridgenav/ara1/state/pose'

This package imports no transport: encoding and decoding work without Zenoh.
"""

from bridgenav.msgs import keys
from bridgenav.msgs.arrays import ArraySpec
from bridgenav.msgs.codec import (
    KINDS,
    MESSAGE_ADAPTER,
    CodecError,
    Message,
    decode,
    encode,
    peek_kind,
)
from bridgenav.msgs.models import (
    FRAME_IDS,
    SCHEMA_NAME,
    SCHEMA_VERSION,
    BarCoverageMsg,
    BaseMsg,
    ClusterMsg,
    ControlProgressMsg,
    ErrorEventMsg,
    FrameId,
    GraphEdgeMsg,
    GraphVertexMsg,
    Header,
    LocalizationStatusMsg,
    MissionGoalMsg,
    MissionState,
    MissionStatusMsg,
    PathMsg,
    PointCloudMsg,
    Pose2DMsg,
    RigidTransformMsg,
    RobotPoseMsg,
    RouteMsg,
    SteelMapMsg,
    StructureDiagnosticsMsg,
    StructureMsg,
    TrajectoryMsg,
    VelocityCommandMsg,
)

__all__ = [
    "FRAME_IDS",
    "KINDS",
    "MESSAGE_ADAPTER",
    "SCHEMA_NAME",
    "SCHEMA_VERSION",
    "ArraySpec",
    "BarCoverageMsg",
    "BaseMsg",
    "ClusterMsg",
    "CodecError",
    "ControlProgressMsg",
    "ErrorEventMsg",
    "FrameId",
    "GraphEdgeMsg",
    "GraphVertexMsg",
    "Header",
    "LocalizationStatusMsg",
    "Message",
    "MissionGoalMsg",
    "MissionState",
    "MissionStatusMsg",
    "PathMsg",
    "PointCloudMsg",
    "Pose2DMsg",
    "RigidTransformMsg",
    "RobotPoseMsg",
    "RouteMsg",
    "SteelMapMsg",
    "StructureDiagnosticsMsg",
    "StructureMsg",
    "TrajectoryMsg",
    "VelocityCommandMsg",
    "decode",
    "encode",
    "keys",
    "peek_kind",
]
