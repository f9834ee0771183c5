"""bridgenav messages as Foxglove-schema messages, for recordings and the live view.

Foxglove cannot read bridgenav frames, so the recorder and ``bridgenav view`` publish, beside
the lossless bridgenav channels, the same content in Foxglove's own schemas (the protobuf
types of ``foxglove-sdk``, ``foxglove.messages``). Each output has ``encode()`` (protobuf
bytes) and its class has ``get_schema()`` (name ``foxglove.<Type>``, encoding ``protobuf``,
a ``FileDescriptorSet``). Topics, for robot id ``r``:

==================  =======================  ==========================================
topic               Foxglove schema          from
==================  =======================  ==========================================
``/r/cloud``        ``foxglove.PointCloud``  ``sensor/cloud``, placed by its capture pose
                                             (``odom``)
``/r/view``         ``foxglove.SceneUpdate`` ``sensor/cloud``: the camera's view footprint
``/r/pose``         ``foxglove.PoseInFrame`` ``state/pose`` (``map``)
``/r/odometry``     ``foxglove.Odometry``    ``state/pose``: executed v (``linear_velocity.x``)
                                             and omega (``angular_velocity.z``)
``/r/cmd_vel``      ``foxglove.Odometry``    ``control/cmd_vel``: commanded v and omega
``/r/path``         ``foxglove.PosesInFrame````plan/path``
``/r/trajectory``   ``foxglove.PosesInFrame````control/trajectory``
``/r/executed``     ``foxglove.PosesInFrame````state/pose`` accumulated (the executed path)
``/r/structure``    ``foxglove.SceneUpdate`` ``perception/structure``: outlines, graph,
                                             frontier vertices
``/r/bridge``       ``foxglove.SceneUpdate`` ``mission/bridge``: the bridge graph a whole-
                                             bridge mission plans on (as ``/r/structure``)
``/r/route``        ``foxglove.SceneUpdate`` ``plan/route`` drawn on its structure
``/r/steel_map``    ``foxglove.Grid``        ``map/steel``: uint8 field ``state`` (0 unknown,
                                             1 steel, 2 not steel)
``/r/log``          ``foxglove.Log``         ``events/*``, changes of mission status,
                                             control progress and localisation mode,
                                             liveliness changes
``/tf``             ``foxglove.FrameTransform`` ``map`` -> ``odom`` (``state/localization``),
                                             ``odom`` -> ``base_link`` (``state/odom``),
                                             ``base_link`` -> ``camera`` (cloud extrinsic)
==================  =======================  ==========================================

Until odometry and the localizer are on the wire (an older stack), ``odom`` is ``map``:
``state/pose`` then gives ``odom -> base_link`` and ``map -> odom`` is the identity.

The conversion functions are pure. :class:`FoxgloveConverter` holds what a conversion needs
from earlier messages (the structure a route was planned on, the executed poses, the last
mission state) and maps one received message to its Foxglove messages. No transport here.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import foxglove.messages as fg
import numpy as np
from numpy.typing import NDArray

from bridgenav.msgs import keys
from bridgenav.msgs.models import (
    BaseMsg,
    ControlProgressMsg,
    ErrorEventMsg,
    LocalizationStatusMsg,
    MissionStatusMsg,
    PathMsg,
    PointCloudMsg,
    RobotPoseMsg,
    RouteMsg,
    SteelMapMsg,
    StructureMsg,
    TrajectoryMsg,
    VelocityCommandMsg,
)
from bridgenav.transform import Transform

__all__ = [
    "CAPTURE_POSE_FRAME",
    "CHANNELS",
    "TF_TOPIC",
    "FoxgloveConverter",
    "FoxgloveOut",
    "frame_transform",
    "log",
    "odometry",
    "point_cloud",
    "pose_in_frame",
    "poses_in_frame",
    "quaternion",
    "route_scene",
    "steel_grid",
    "structure_scene",
    "timestamp",
    "view_scene",
]

TF_TOPIC = "/tf"
#: The frame of a cloud's ``robot_pose`` (the odometry pose it was captured from).
CAPTURE_POSE_FRAME = "odom"

#: Foxglove topic suffix (``/<robot>/<suffix>``; ``/tf`` is shared) -> Foxglove message type.
CHANNELS: dict[str, type] = {
    "cloud": fg.PointCloud,
    "pose": fg.PoseInFrame,
    "odometry": fg.Odometry,
    "cmd_vel": fg.Odometry,
    "path": fg.PosesInFrame,
    "trajectory": fg.PosesInFrame,
    "executed": fg.PosesInFrame,
    "structure": fg.SceneUpdate,
    "bridge": fg.SceneUpdate,
    "route": fg.SceneUpdate,
    "view": fg.SceneUpdate,
    "steel_map": fg.Grid,
    "log": fg.Log,
}

_COLOURS: dict[str, tuple[float, float, float, float]] = {
    "bar": (0.55, 0.60, 0.68, 1.0),
    "junction": (0.85, 0.55, 0.15, 1.0),
    "edge": (0.85, 0.10, 0.10, 1.0),
    "centre": (0.10, 0.10, 0.10, 1.0),
    "border": (0.20, 0.40, 0.90, 1.0),
    "end": (0.10, 0.65, 0.25, 1.0),
    "frontier": (0.95, 0.15, 0.85, 1.0),
    "route": (0.10, 0.75, 0.95, 1.0),
    "view": (0.95, 0.85, 0.10, 1.0),
    "start": (0.10, 0.80, 0.20, 1.0),
    "goal": (0.90, 0.10, 0.10, 1.0),
}
_VERTEX_M = 0.05
_LINE_M = 0.015
#: The executed path keeps a pose when the robot moved this far or turned this much since
#: the last kept one, and is published at most this often (clock of the pose stamps).
_EXECUTED_STEP_M, _EXECUTED_TURN_RAD, _EXECUTED_PERIOD_NS = 0.01, math.radians(2.0), 500_000_000


@dataclass(frozen=True, slots=True)
class FoxgloveOut:
    """One Foxglove message to log: its topic, the message and its time (ns, wall clock)."""

    topic: str
    message: Any
    stamp_ns: int

    @property
    def schema_name(self) -> str:
        return f"foxglove.{type(self.message).__name__}"


# ---------------------------------------------------------------------------------------
# Pure conversions
# ---------------------------------------------------------------------------------------


def timestamp(stamp_ns: int) -> fg.Timestamp:
    """A Foxglove timestamp of a wall-clock time in nanoseconds."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return fg.Timestamp(sec, nsec)


def quaternion(rotation: NDArray[np.float64]) -> fg.Quaternion:
    """The unit quaternion of a (3, 3) proper rotation matrix (Shepperd's method, stable for
    every angle: it divides by the largest of the four candidate terms)."""
    r = np.asarray(rotation, dtype=np.float64)
    trace = float(np.trace(r))
    diag = np.diag(r)
    k = int(np.argmax(np.r_[trace, diag]))
    if k == 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s
    else:
        i = k - 1
        j, m = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + r[i, i] - r[j, j] - r[m, m], 0.0))
        v = [0.0, 0.0, 0.0]
        v[i] = 0.25 * s
        v[j] = (r[j, i] + r[i, j]) / s
        v[m] = (r[m, i] + r[i, m]) / s
        q = v[0], v[1], v[2], (r[m, j] - r[j, m]) / s
    x, y, z, w = (float(c) for c in q)
    if w < 0:  # one of the two equal quaternions, always the same one
        x, y, z, w = -x, -y, -z, -w
    return fg.Quaternion(x=x, y=y, z=z, w=w)


def _yaw_quaternion(yaw_rad: float) -> fg.Quaternion:
    return fg.Quaternion(x=0.0, y=0.0, z=math.sin(yaw_rad / 2), w=math.cos(yaw_rad / 2))


def _pose2d(x_m: float, y_m: float, yaw_rad: float, z_m: float = 0.0) -> fg.Pose:
    return fg.Pose(position=fg.Vector3(x=float(x_m), y=float(y_m), z=float(z_m)),
                   orientation=_yaw_quaternion(float(yaw_rad)))


def _pose3d(t: Transform) -> fg.Pose:
    x, y, z = (float(c) for c in t.translation)
    return fg.Pose(position=fg.Vector3(x=x, y=y, z=z), orientation=quaternion(t.rotation))


def _colour(name: str) -> fg.Color:
    r, g, b, a = _COLOURS.get(name, (0.5, 0.5, 0.5, 1.0))
    return fg.Color(r=r, g=g, b=b, a=a)


def point_cloud(msg: PointCloudMsg, *, frame_id: str = CAPTURE_POSE_FRAME,
                max_points: int | None = None) -> fg.PointCloud:
    """The cloud as a ``foxglove.PointCloud``: float32 x, y, z (stride 12 bytes), the points'
    own values (camera frame, NaN kept), placed in ``frame_id`` (the frame of the message's
    robot pose, ``odom``) by the capture pose and the camera extrinsic, so it stays where it
    was seen however the robot moved since.

    ``max_points`` (None: all) keeps every k-th point, the smallest k that leaves at most
    that many: a view of the cloud, for a viewer that does not need every point (the
    recording keeps the cloud itself losslessly). O(N) for one copy of the buffer.
    """
    f32 = fg.PackedElementFieldNumericType.Float32
    fields = [fg.PackedElementField(name=n, offset=4 * i, type=f32) for i, n in enumerate("xyz")]
    points = msg.points
    if max_points is not None and len(points) > max_points:
        points = points[::-(-len(points) // max(max_points, 1))]
    points = np.ascontiguousarray(points, dtype="<f4")
    return fg.PointCloud(timestamp=timestamp(msg.header.stamp_ns), frame_id=frame_id,
                         pose=_pose3d(msg.map_from_camera()), point_stride=12, fields=fields,
                         data=points.tobytes())


def pose_in_frame(msg: RobotPoseMsg) -> fg.PoseInFrame:
    """The robot pose (``base_link`` in the message's frame) as a ``foxglove.PoseInFrame``."""
    return fg.PoseInFrame(timestamp=timestamp(msg.header.stamp_ns), frame_id=msg.header.frame_id,
                          pose=_pose2d(msg.x_m, msg.y_m, msg.yaw_rad))


def odometry(stamp_ns: int, frame_id: str, *, v_mps: float, omega_radps: float,
             pose: tuple[float, float, float] | None = None) -> fg.Odometry:
    """Body velocities (``base_link``: v along x, omega about z) as a ``foxglove.Odometry``,
    with the pose when known, so a plot panel can draw v and omega."""
    return fg.Odometry(
        timestamp=timestamp(stamp_ns), frame_id=frame_id, body_frame_id="base_link",
        pose=_pose2d(*pose) if pose is not None else fg.Pose(
            position=fg.Vector3(), orientation=fg.Quaternion(w=1.0)),
        linear_velocity=fg.Vector3(x=float(v_mps)),
        angular_velocity=fg.Vector3(z=float(omega_radps)),
    )


def poses_in_frame(poses: NDArray[np.float64], stamp_ns: int, frame_id: str = "map"
                   ) -> fg.PosesInFrame:
    """(M, 3) ``[x_m, y_m, yaw_rad]`` poses as a ``foxglove.PosesInFrame``. O(M)."""
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    return fg.PosesInFrame(timestamp=timestamp(stamp_ns), frame_id=frame_id,
                           poses=[_pose2d(x, y, yaw) for x, y, yaw in p.tolist()])


def _points3(xy: NDArray[np.float64], z_m: float = 0.0) -> list[fg.Point3]:
    return [fg.Point3(x=x, y=y, z=z_m) for x, y in np.asarray(xy, dtype=np.float64).tolist()]


def _sphere(x_m: float, y_m: float, colour: str, size_m: float = _VERTEX_M) -> fg.SpherePrimitive:
    return fg.SpherePrimitive(pose=_pose2d(x_m, y_m, 0.0),
                              size=fg.Vector3(x=size_m, y=size_m, z=size_m),
                              color=_colour(colour))


def structure_scene(msg: StructureMsg, *, entity_id: str = "structure") -> fg.SceneUpdate:
    """The structure as a ``foxglove.SceneUpdate`` in ``map`` (z = 0, the steel top):
    entity ``entity_id`` with each cluster's outline (a line loop coloured by bar or
    junction), the graph's edges (a line list), its vertices (spheres coloured by kind:
    centre, border, end, junction, frontier) and their ids (text). Replaces the previous
    one (same entity id). O(vertices + edges + polygon points)."""
    stamp = timestamp(msg.header.stamp_ns)
    loop = fg.LinePrimitiveLineType.LineLoop
    lines = [fg.LinePrimitive(type=loop, thickness=_LINE_M, color=_colour(c.kind),
                              points=_points3(c.polygon)) for c in msg.clusters]
    xy = {v.id: (v.x_m, v.y_m) for v in msg.vertices}
    if msg.edges:
        ends = np.array([(*xy[e.u], *xy[e.v]) for e in msg.edges], dtype=np.float64)
        lines.append(fg.LinePrimitive(type=fg.LinePrimitiveLineType.LineList,
                                      thickness=_LINE_M, color=_colour("edge"),
                                      points=_points3(ends.reshape(-1, 2))))
    spheres = [_sphere(v.x_m, v.y_m, v.kind) for v in msg.vertices]
    texts = [fg.TextPrimitive(pose=_pose2d(v.x_m, v.y_m, 0.0, 0.06), billboard=True,
                              font_size=12.0, scale_invariant=True, color=_colour("centre"),
                              text=str(v.id)) for v in msg.vertices]
    entity = fg.SceneEntity(timestamp=stamp, frame_id=msg.header.frame_id, id=entity_id,
                            lines=lines, spheres=spheres, texts=texts,
                            metadata=[fg.KeyValuePair(key="kinds", value=" ".join(
                                sorted({v.kind for v in msg.vertices})))])
    return fg.SceneUpdate(entities=[entity])


def route_scene(route: RouteMsg, structure: StructureMsg | None) -> fg.SceneUpdate:
    """The route as a ``foxglove.SceneUpdate`` (entity ``route``, ``map``): a line strip
    through its vertices, the start green and the end red. Without the structure it was
    planned on (vertex positions unknown) the update deletes the previous route instead."""
    stamp = timestamp(route.header.stamp_ns)
    xy = {} if structure is None else {v.id: (v.x_m, v.y_m) for v in structure.vertices}
    if not all(v in xy for v in route.walk):
        return fg.SceneUpdate(deletions=[fg.SceneEntityDeletion(
            timestamp=stamp, type=fg.SceneEntityDeletionType.MatchingId, id="route")])
    walk = np.array([xy[v] for v in route.walk], dtype=np.float64)
    entity = fg.SceneEntity(
        timestamp=stamp, frame_id=route.header.frame_id, id="route",
        lines=[fg.LinePrimitive(type=fg.LinePrimitiveLineType.LineStrip, thickness=2 * _LINE_M,
                                color=_colour("route"), points=_points3(walk, 0.01))],
        spheres=[_sphere(*walk[0], "start", 2 * _VERTEX_M), _sphere(*walk[-1], "goal",
                                                                      2 * _VERTEX_M)],
        metadata=[fg.KeyValuePair(key="method", value=route.method),
                  fg.KeyValuePair(key="length_m", value=f"{route.length_m:.3f}")],
    )
    return fg.SceneUpdate(entities=[entity])


def view_scene(msg: PointCloudMsg, *, frame_id: str = CAPTURE_POSE_FRAME) -> fg.SceneUpdate:
    """The camera's view footprint on the steel plane (``view_xy``, ``base_link``) as a line
    loop placed by the capture pose in ``frame_id`` (entity ``view``); deletes the previous
    footprint when the cloud has none."""
    stamp = timestamp(msg.header.stamp_ns)
    if msg.view_xy is None:
        return fg.SceneUpdate(deletions=[fg.SceneEntityDeletion(
            timestamp=stamp, type=fg.SceneEntityDeletionType.MatchingId, id="view")])
    p = msg.robot_pose
    outline = fg.LinePrimitive(type=fg.LinePrimitiveLineType.LineLoop, thickness=_LINE_M,
                               color=_colour("view"), pose=_pose2d(p.x_m, p.y_m, p.yaw_rad,
                                                                   msg.base_z_m),
                               points=_points3(msg.view_xy, 0.005))
    return fg.SceneUpdate(entities=[fg.SceneEntity(timestamp=stamp, frame_id=frame_id,
                                                   id="view", lines=[outline])])


def steel_grid(msg: SteelMapMsg) -> fg.Grid:
    """The steel map as a ``foxglove.Grid`` in ``map``: one uint8 field ``state`` per cell
    (0 unknown, 1 steel, 2 not steel), row ``r`` at ``y = origin_y_m + r * resolution_m``,
    column ``c`` at ``x = origin_x_m + c * resolution_m``. O(rows x cols) to decompress.

    Raises
    ------
    ValueError : the message's cell stream is corrupt (see ``SteelMapMsg.states``).
    """
    states = msg.states()
    res = float(msg.resolution_m)
    return fg.Grid(
        timestamp=timestamp(msg.header.stamp_ns), frame_id=msg.header.frame_id,
        pose=_pose2d(msg.origin_x_m, msg.origin_y_m, 0.0), column_count=int(msg.cols),
        cell_size=fg.Vector2(x=res, y=res), row_stride=int(msg.cols), cell_stride=1,
        fields=[fg.PackedElementField(name="state", offset=0,
                                      type=fg.PackedElementFieldNumericType.Uint8)],
        data=np.ascontiguousarray(states, dtype=np.uint8).tobytes(),
    )


def log(stamp_ns: int, level: str, name: str, message: str) -> fg.Log:
    """A ``foxglove.Log`` line; ``level`` is ``debug``, ``info``, ``warning``, ``error`` or
    ``fatal``."""
    return fg.Log(timestamp=timestamp(stamp_ns), level=getattr(fg.LogLevel, level.title()),
                  message=message, name=name)


def frame_transform(parent: str, child: str, t: Transform, stamp_ns: int) -> fg.FrameTransform:
    """``t`` (``parent <- child``: child coordinates into parent) as a
    ``foxglove.FrameTransform``."""
    x, y, z = (float(c) for c in t.translation)
    return fg.FrameTransform(timestamp=timestamp(stamp_ns), parent_frame_id=parent,
                             child_frame_id=child, translation=fg.Vector3(x=x, y=y, z=z),
                             rotation=quaternion(t.rotation))


# ---------------------------------------------------------------------------------------
# The stateful mapping of a message stream
# ---------------------------------------------------------------------------------------


class FoxgloveConverter:
    """Maps the messages of one robot, as they arrive, to Foxglove messages.

    It keeps what later conversions need: recent structures (a route is drawn on the one it
    was planned on), the executed poses (decimated), whether odometry and the localizer's
    ``T_map_odom`` are on the wire (else ``map -> odom`` comes from the poses), the last
    mission, control and localisation states (logged on change only).

    Parameters
    ----------
    robot_id : the robot whose keys are converted; others give nothing.
    cloud_max_points : clouds are shown with at most this many points (None: all); see
        :func:`point_cloud`.
    """

    def __init__(self, robot_id: str = keys.DEFAULT_ROBOT_ID, *,
                 cloud_max_points: int | None = None) -> None:
        self.robot_id = keys.validate_name(robot_id)
        self.cloud_max_points = cloud_max_points
        self.root = keys.robot_root(robot_id)
        self._structures: deque[StructureMsg] = deque(maxlen=8)
        self._executed: list[tuple[float, float, float]] = []
        self._executed_sent_ns = -1
        self._odom: RobotPoseMsg | None = None
        self._localized = False
        self._localization_mode: str | None = None
        self._status: tuple[str, str] | None = None
        self._control: tuple[int, str] | None = None

    def topic(self, suffix: str) -> str:
        """The Foxglove topic ``/<robot>/<suffix>`` (``suffix`` a key of :data:`CHANNELS`)."""
        return f"/{self.robot_id}/{suffix}"

    def channels(self) -> dict[str, type]:
        """Every Foxglove topic this converter can produce -> its message type."""
        return {self.topic(s): t for s, t in CHANNELS.items()} | {TF_TOPIC: fg.FrameTransform}

    def convert(self, key: str, msg: BaseMsg) -> list[FoxgloveOut]:
        """The Foxglove messages of ``msg``, received on Zenoh key ``key``."""
        prefix = self.root + "/"
        if not key.startswith(prefix):
            return []
        suffix = key[len(prefix):]
        stamp = msg.header.stamp_ns
        out: list[FoxgloveOut] = []

        def put(topic: str, message: Any) -> None:
            out.append(FoxgloveOut(topic, message, stamp))

        if isinstance(msg, PointCloudMsg):
            put(self.topic("cloud"), point_cloud(msg, frame_id=CAPTURE_POSE_FRAME,
                                                 max_points=self.cloud_max_points))
            put(self.topic("view"), view_scene(msg))
            base_cam = msg.camera_extrinsic.to_transform()
            put(TF_TOPIC, frame_transform("base_link", "camera", base_cam, stamp))
        elif isinstance(msg, RobotPoseMsg):
            out += self._pose(suffix, msg)
        elif isinstance(msg, VelocityCommandMsg):
            put(self.topic("cmd_vel"), odometry(stamp, "base_link", v_mps=msg.v_mps,
                                                omega_radps=msg.omega_radps))
        elif isinstance(msg, StructureMsg):
            self._structures.append(msg)
            which = "bridge" if suffix == "mission/bridge" else "structure"
            put(self.topic(which), structure_scene(msg, entity_id=which))
        elif isinstance(msg, RouteMsg):
            put(self.topic("route"), route_scene(msg, self._structure_of(msg)))
        elif isinstance(msg, PathMsg):
            put(self.topic("path"), poses_in_frame(msg.poses, stamp, msg.header.frame_id))
        elif isinstance(msg, TrajectoryMsg):
            put(self.topic("trajectory"), poses_in_frame(msg.samples[:, 1:4], stamp,
                                                         msg.header.frame_id))
        elif isinstance(msg, SteelMapMsg):
            put(self.topic("steel_map"), steel_grid(msg))
        elif isinstance(msg, LocalizationStatusMsg):
            self._localized = True
            m = msg.map_from_odom
            put(TF_TOPIC, frame_transform("map", "odom", Transform.from_pose2d(
                m.x_m, m.y_m, m.yaw_rad), stamp))
            if msg.mode != self._localization_mode:
                self._localization_mode = msg.mode
                put(self.topic("log"), log(
                    stamp, "info" if msg.mode == "registered" else "warning", "localizer",
                    f"{msg.mode} ({msg.frames_fused} frames fused)"
                    + (f" - {msg.message}" if msg.message else "")))
        elif isinstance(msg, ErrorEventMsg):
            put(self.topic("log"), log(stamp, "error", msg.service,
                                       f"{msg.error_type} on {msg.input_key}: {msg.message}"))
        elif isinstance(msg, MissionStatusMsg):
            state = (str(msg.state), msg.message)
            if state != self._status:
                self._status = state
                done = sum(b.inspected for b in msg.coverage)
                level = "error" if msg.state == "failed" else "info"
                put(self.topic("log"), log(stamp, level, "mission", (
                    f"{msg.state}: bars {done}/{len(msg.coverage)}, "
                    f"{100 * msg.progress:.0f}%" + (f" - {msg.message}" if msg.message else ""))))
        elif isinstance(msg, ControlProgressMsg):
            state = (msg.plan_id, msg.state)
            if state != self._control:
                self._control = state
                level = "warning" if msg.state == "aborted" else "info"
                put(self.topic("log"), log(stamp, level, "motion_controller", (
                    f"plan {msg.plan_id} {msg.state} at {msg.elapsed_s:.1f}/"
                    f"{msg.duration_s:.1f} s, max error {100 * msg.max_error_m:.1f} cm"
                    + (f" - {msg.message}" if msg.message else ""))))
        return out

    def liveliness(self, key: str, alive: bool, stamp_ns: int) -> list[FoxgloveOut]:
        """A log line for a liveliness token of this robot that appeared or vanished."""
        try:
            robot, process = keys.parse_health(key)
        except ValueError:
            return []
        if robot != self.robot_id:
            return []
        return [FoxgloveOut(self.topic("log"), log(
            stamp_ns, "info" if alive else "warning", process,
            f"{process} {'is alive' if alive else 'is gone'} ({key})"), stamp_ns)]

    # -- helpers -----------------------------------------------------------------------
    def _structure_of(self, route: RouteMsg) -> StructureMsg | None:
        for s in reversed(self._structures):
            if route.structure_stamp_ns is None or s.header.stamp_ns == route.structure_stamp_ns:
                return s
        return None

    def _pose(self, suffix: str, msg: RobotPoseMsg) -> list[FoxgloveOut]:
        stamp = msg.header.stamp_ns
        frame = msg.header.frame_id
        body = Transform.from_pose2d(msg.x_m, msg.y_m, msg.yaw_rad)
        if frame == "odom":
            self._odom = msg
            return [FoxgloveOut(TF_TOPIC, frame_transform("odom", "base_link", body, stamp),
                                stamp)]
        if suffix != "state/pose":  # another map pose (the simulator's truth): not the robot's
            return []
        out = [FoxgloveOut(self.topic("pose"), pose_in_frame(msg), stamp),
               FoxgloveOut(self.topic("odometry"), odometry(
                   stamp, frame, v_mps=msg.v_mps, omega_radps=msg.omega_radps,
                   pose=(msg.x_m, msg.y_m, msg.yaw_rad)), stamp)]
        if self._odom is None:  # no odometry on the wire: odom is map, the pose is odom's
            out.append(FoxgloveOut(TF_TOPIC, frame_transform(
                "map", "odom", Transform.identity(), stamp), stamp))
            out.append(FoxgloveOut(TF_TOPIC, frame_transform("odom", "base_link", body, stamp),
                                   stamp))
        elif not self._localized:  # map <- odom = (map <- base_link)(base_link <- odom)
            o = self._odom
            odom_body = Transform.from_pose2d(o.x_m, o.y_m, o.yaw_rad)
            out.append(FoxgloveOut(TF_TOPIC, frame_transform(
                "map", "odom", body @ odom_body.inverse(), stamp), stamp))
        out += self._executed_path(msg)
        return out

    def _executed_path(self, msg: RobotPoseMsg) -> list[FoxgloveOut]:
        pose = (msg.x_m, msg.y_m, msg.yaw_rad)
        if self._executed:
            x, y, yaw = self._executed[-1]
            turn = abs(math.remainder(pose[2] - yaw, math.tau))
            if math.hypot(pose[0] - x, pose[1] - y) < _EXECUTED_STEP_M and \
                    turn < _EXECUTED_TURN_RAD:
                return []
        self._executed.append(pose)
        stamp = msg.header.stamp_ns
        if self._executed_sent_ns >= 0 and stamp - self._executed_sent_ns < _EXECUTED_PERIOD_NS:
            return []
        self._executed_sent_ns = stamp
        return [FoxgloveOut(self.topic("executed"), poses_in_frame(
            np.asarray(self._executed), stamp, msg.header.frame_id), stamp)]

