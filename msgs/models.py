"""The message kinds of bridgenav: one frozen pydantic model per kind, sharing a :class:`Header`.

Every model has a ``kind`` tag (a ``Literal``), so :data:`Message`, the union of all kinds, is
a discriminated union: a payload of the wrong kind fails with one clear error. Units are SI
and named in the fields (``_m``, ``_rad``, ``_mps``, ``_radps``, ``_ns``, ``_s``); the frame a
message lives in is its ``header.frame_id`` and each kind accepts only the frames that make
sense for it (a point cloud is in ``camera``, a velocity command in ``base_link``, plans and
the localised pose in ``map``, the odometry pose in ``odom``). The frames are REP-105's:
``map`` -> ``odom`` -> ``base_link`` -> ``camera``.

Arrays are numpy arrays (:class:`~bridgenav.msgs.arrays.ArraySpec`): read-only, C-contiguous,
little-endian; the codec carries them as raw buffers.
"""

from __future__ import annotations

import time
import zlib
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

from bridgenav.executive import Phase
from bridgenav.msgs.arrays import ArraySpec
from bridgenav.steel_map import NOT_STEEL
from bridgenav.structure_graph import Edge, StructureGraph, Vertex
from bridgenav.transform import Transform

__all__ = [
    "FRAME_IDS",
    "INT64_MAX",
    "SCHEMA_NAME",
    "SCHEMA_VERSION",
    "BarCoverageMsg",
    "BaseMsg",
    "ClusterMsg",
    "ControlProgressMsg",
    "ErrorEventMsg",
    "FrameId",
    "GraphEdgeMsg",
    "GraphVertexMsg",
    "Header",
    "LocalizationStatusMsg",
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
]

SCHEMA_NAME = "bridgenav"
#: The one schema version this build reads and writes. Bump it (and widen the Literal in
#: :class:`Header`) when a message changes incompatibly.
SCHEMA_VERSION = 1

FrameId = Literal["map", "odom", "base_link", "camera"]
FRAME_IDS: tuple[str, ...] = ("map", "odom", "base_link", "camera")

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Fraction = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]
# Integers stay within int64 (numpy, SQLite and Zenoh timestamps hold no more): pydantic
# alone would accept a 4000-digit one.
INT64_MAX = 2**63 - 1
NonNegInt = Annotated[int, Field(ge=0, le=INT64_MAX)]
Id = Annotated[int, Field(ge=0, le=INT64_MAX, description="a non-negative integer id")]
Name = Annotated[str, Field(pattern=r"^[A-Za-z][A-Za-z0-9_.-]{0,63}$")]

# NaN marks an invalid depth pixel, as depth cameras and organized PCD files give them:
# clouds carry them as they are, and preprocessing drops and counts them (Inf too).
Points3 = Annotated[NDArray[np.float32], ArraySpec("float32", (None, 3), finite=False)]
Polygon2 = Annotated[NDArray[np.float64], ArraySpec("float64", (None, 2), min_rows=3)]
Bytes1 = Annotated[NDArray[np.uint8], ArraySpec("uint8", (None,))]
Poses3 = Annotated[NDArray[np.float64], ArraySpec("float64", (None, 3), min_rows=1)]
Samples6 = Annotated[NDArray[np.float64], ArraySpec("float64", (None, 6), min_rows=1)]
Rotation3 = Annotated[NDArray[np.float64], ArraySpec("float64", (3, 3))]
Vector3 = Annotated[NDArray[np.float64], ArraySpec("float64", (3,))]


class _Frozen(BaseModel):
    """Frozen, strict-about-names base: a misspelt field is an error, not silently dropped."""

    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True)

    def __eq__(self, other: object) -> bool:
        # pydantic compares ``__dict__``; arrays need array_equal instead of ``==``.
        if type(self) is not type(other):
            return NotImplemented
        return _equal(self.__dict__, other.__dict__)  # type: ignore[union-attr]

    __hash__ = None  # type: ignore[assignment]  # arrays are not hashable


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            isinstance(a, np.ndarray)
            and isinstance(b, np.ndarray)
            and a.dtype == b.dtype
            and np.array_equal(a, b)
        )
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, tuple | list) and isinstance(b, tuple | list):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


class Header(_Frozen):
    """What every message starts with.

    Attributes
    ----------
    schema_name, schema_version : the wire schema this message follows.
    stamp_ns : wall-clock time (``time.time_ns()``) the content refers to (capture time for
        sensor data, creation time for plans).
    frame_id : the frame the message's coordinates are in.
    seq : the producer's sequence number on this key, increasing by one per message.
    """

    schema_name: Literal["bridgenav"] = SCHEMA_NAME
    schema_version: Literal[1] = SCHEMA_VERSION
    stamp_ns: NonNegInt
    frame_id: FrameId
    seq: NonNegInt = 0

    @classmethod
    def now(cls, frame_id: FrameId, *, seq: int = 0) -> Header:
        """A header stamped with the current wall-clock time."""
        return cls(stamp_ns=time.time_ns(), frame_id=frame_id, seq=seq)


class BaseMsg(_Frozen):
    """Base of the message kinds: a header in one of :attr:`allowed_frames` (public: the
    codec, the runner and the services type their generics with it).

    ``max_array_elements`` caps the elements of all of one message's arrays together (and
    each dimension): the codec refuses a bigger frame before it touches the buffers, and a
    consumer is never handed more than its kind can mean. A kind with large arrays sets its
    own.
    """

    allowed_frames: ClassVar[frozenset[str]] = frozenset(FRAME_IDS)
    max_array_elements: ClassVar[int] = 1_000_000
    header: Header

    @model_validator(mode="after")
    def _check_frame(self) -> BaseMsg:
        if self.header.frame_id not in self.allowed_frames:
            raise ValueError(
                f"header.frame_id {self.header.frame_id!r} is not valid for "
                f"{type(self).__name__}; expected one of {sorted(self.allowed_frames)}"
            )
        return self


# ---------------------------------------------------------------------------------------
# Shared pieces
# ---------------------------------------------------------------------------------------


class Pose2DMsg(_Frozen):
    """A planar pose (metres, radians); the frame is the enclosing message's."""

    x_m: FiniteFloat
    y_m: FiniteFloat
    yaw_rad: FiniteFloat

    def as_array(self) -> NDArray[np.float64]:
        """(3,) ``[x_m, y_m, yaw_rad]``."""
        return np.array([self.x_m, self.y_m, self.yaw_rad], dtype=np.float64)


class RigidTransformMsg(_Frozen):
    """A rigid transform ``p_out = rotation @ p_in + translation_m`` (see :class:`Transform`)."""

    rotation: Rotation3
    translation_m: Vector3

    @model_validator(mode="after")
    def _check_rotation(self) -> RigidTransformMsg:
        (a, b, c), (d, e, f), (g, h, i) = self.rotation.tolist()  # 9 floats: plain Python
        worst = max(  # R R^T = I, written out: numpy costs more than it saves at 3 x 3
            abs(a * a + b * b + c * c - 1), abs(d * d + e * e + f * f - 1),
            abs(g * g + h * h + i * i - 1), abs(a * d + b * e + c * f),
            abs(a * g + b * h + c * i), abs(d * g + e * h + f * i),
        )
        det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
        if worst > 1e-6 or det < 0:
            raise ValueError("rotation is not a proper rotation matrix")
        return self

    @classmethod
    def from_transform(cls, t: Transform) -> RigidTransformMsg:
        return cls(rotation=t.rotation, translation_m=t.translation)

    def to_transform(self) -> Transform:
        return Transform(self.rotation, self.translation_m)


# ---------------------------------------------------------------------------------------
# Sensor and state
# ---------------------------------------------------------------------------------------


class PointCloudMsg(BaseMsg):
    """A depth-camera cloud with what a consumer needs to place it in ``odom`` (and ``map``).

    Attributes
    ----------
    points : (N, 3) float32, metres in ``camera`` (N may be 0; the consumer decides). NaN
        marks an invalid depth pixel and is carried as it is.
    robot_pose : the **odometry** pose ``odom <- base_link`` at capture time (the localizer
        corrects it into ``map``; ``odom`` and ``map`` coincide until odometry drifts).
    base_z_m : height in ``odom`` of the ``base_link`` origin (the steel top surface).
    camera_extrinsic : the camera mounting ``base_link <- camera``.
    view_xy : (K, 2) float64, K >= 3, optional: the camera's view footprint on the steel
        plane (the frustum within the depth range), a polygon in ``base_link`` x, y metres.
        Steel never returned inside it is observed empty; outside it, unknown. None when the
        producer cannot tell (then nothing is marked empty).
    """

    allowed_frames: ClassVar[frozenset[str]] = frozenset({"camera"})
    #: 4 M points (10x the simulated camera's 848 x 480) and the extrinsic's 12 numbers.
    max_array_elements: ClassVar[int] = 4_000_000 * 3 + 12
    kind: Literal["point_cloud"] = "point_cloud"
    points: Points3
    robot_pose: Pose2DMsg
    base_z_m: FiniteFloat = 0.0
    camera_extrinsic: RigidTransformMsg
    view_xy: Polygon2 | None = None

    def map_from_camera(self, map_from_odom: Pose2DMsg | None = None) -> Transform:
        """The transform ``map <- camera`` at capture time.

        ``map_from_odom`` is the localizer's ``T_map_odom`` (on ``state/localization``);
        None takes ``map`` = ``odom`` (no drift corrected yet).
        """
        p = self.robot_pose
        odom_base = Transform.from_pose2d(p.x_m, p.y_m, p.yaw_rad, z_m=self.base_z_m)
        out = odom_base @ self.camera_extrinsic.to_transform()
        if map_from_odom is not None:
            m = map_from_odom
            out = Transform.from_pose2d(m.x_m, m.y_m, m.yaw_rad) @ out
        return out


class RobotPoseMsg(BaseMsg):
    """The robot's planar pose and its body velocities: in ``map`` on ``state/pose`` and
    ``sim/truth_pose``, in ``odom`` on ``state/odom``."""

    allowed_frames: ClassVar[frozenset[str]] = frozenset({"map", "odom"})
    kind: Literal["robot_pose"] = "robot_pose"
    x_m: FiniteFloat
    y_m: FiniteFloat
    yaw_rad: FiniteFloat
    v_mps: FiniteFloat = 0.0
    omega_radps: FiniteFloat = 0.0

    @property
    def pose(self) -> Pose2DMsg:
        return Pose2DMsg(x_m=self.x_m, y_m=self.y_m, yaw_rad=self.yaw_rad)


class SteelMapMsg(BaseMsg):
    """The fused steel map in ``map`` (see :class:`bridgenav.steel_map.SteelMap`).

    A dense grid of ``rows`` x ``cols`` cells of ``resolution_m``; cell ``(r, c)`` covers
    ``x in origin_x_m + [c, c + 1) * resolution_m``, ``y in origin_y_m + [r, r + 1) *
    resolution_m``. ``cells_zlib`` is the zlib stream of the row-major uint8 states: 0
    unknown, 1 steel, 2 not steel. ``frames_fused`` counts the frames behind it.
    """

    allowed_frames: ClassVar[frozenset[str]] = frozenset({"map"})
    #: 64 M cells (a 160 m x 160 m bounding box at 2 cm), inflated at most this far.
    max_cells: ClassVar[int] = 64_000_000
    kind: Literal["steel_map"] = "steel_map"
    resolution_m: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)]
    origin_x_m: FiniteFloat
    origin_y_m: FiniteFloat
    rows: NonNegInt
    cols: NonNegInt
    cells_zlib: Bytes1
    frames_fused: NonNegInt = 0

    @model_validator(mode="after")
    def _check_cells(self) -> SteelMapMsg:
        states = self.states()
        if states.size and int(states.max()) > NOT_STEEL:
            raise ValueError("cells_zlib holds a state other than 0, 1, 2")
        return self

    def states(self) -> NDArray[np.uint8]:
        """(rows, cols) uint8 cell states, decompressed.

        Raises ``ValueError`` when the stream is corrupt or of the wrong size.
        """
        n = self.rows * self.cols
        if n > self.max_cells:
            raise ValueError(f"rows x cols = {n} cells; at most {self.max_cells}")
        # Never inflate more than rows x cols bytes: 1 MB of zlib can hold 1 GB of zeros.
        inflate = zlib.decompressobj()
        try:
            raw = inflate.decompress(self.cells_zlib.tobytes(), n)
        except zlib.error as err:
            raise ValueError(f"cells_zlib is not a zlib stream: {err}") from err
        if len(raw) != n or inflate.unconsumed_tail or not inflate.eof:
            more = "more than" if inflate.unconsumed_tail else f"{len(raw)}"
            raise ValueError(f"cells_zlib holds {more} cells; expected rows x cols = {n}")
        return np.frombuffer(raw, dtype=np.uint8).reshape(self.rows, self.cols)

    @staticmethod
    def compress(states: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """The ``cells_zlib`` array of a (rows, cols) uint8 state grid."""
        data = zlib.compress(np.ascontiguousarray(states, dtype=np.uint8).tobytes(), 6)
        return np.frombuffer(data, dtype=np.uint8)


class LocalizationStatusMsg(BaseMsg):
    """The localizer's state, in ``map``, published with every registered (or failed) frame
    and at 1 Hz.

    ``mode`` is ``registered`` while the last frame registered within ``max_age``, and
    ``dead_reckoning`` when the pose is odometry propagated from the last good registration
    (no frame yet, no plane, registration failed or rejected, far from the map).
    ``map_from_odom`` is ``T_map_odom``; ``information`` the eigenvalues of the last
    registration's information matrix (x, y in metres, yaw scaled by 1 m; small = poorly
    constrained) and ``constrained`` how many of the three directions were corrected.
    """

    allowed_frames: ClassVar[frozenset[str]] = frozenset({"map"})
    kind: Literal["localization_status"] = "localization_status"
    mode: Literal["registered", "dead_reckoning"]
    map_from_odom: Pose2DMsg
    frames_fused: NonNegInt = 0
    last_registration_ns: NonNegInt | None = None
    information: tuple[NonNegFloat, NonNegFloat, NonNegFloat] | None = None
    constrained: Annotated[int, Field(ge=0, le=3)] = 0
    message: Annotated[str, Field(max_length=2000)] = ""


# ---------------------------------------------------------------------------------------
# Perception
# ---------------------------------------------------------------------------------------


class ClusterMsg(_Frozen):
    """A segmented steel region: a bar or a junction, with its boundary in ``map``.

    ``polygon`` is (K, 2) float64 metres, K >= 3, not closed (the last vertex does not repeat
    the first).
    """

    id: Id
    kind: Literal["bar", "junction"]
    polygon: Polygon2


class GraphVertexMsg(_Frozen):
    """A structure-graph vertex (see :class:`bridgenav.structure_graph.Vertex`)."""

    id: Id
    x_m: FiniteFloat
    y_m: FiniteFloat
    kind: Literal["centre", "border", "end", "junction", "frontier"]


class GraphEdgeMsg(_Frozen):
    """A structure-graph edge ``u``-``v`` along cluster ``cluster`` (None if unknown)."""

    id: Id
    u: Id
    v: Id
    length_m: NonNegFloat
    cluster: Id | None = None


class StructureDiagnosticsMsg(_Frozen):
    """What a consumer needs to trust a structure: sizes, time, named scalar figures."""

    n_points: NonNegInt = 0
    duration_s: NonNegFloat = 0.0
    values: dict[Annotated[str, Field(pattern=r"^[A-Za-z_][A-Za-z0-9_.]{0,63}$")], FiniteFloat] = (
        Field(default_factory=dict, description="named scalars, e.g. chosen cluster count")
    )
    warnings: tuple[Annotated[str, Field(max_length=500)], ...] = ()


class StructureMsg(BaseMsg):
    """Perception's output: clusters with polygons and the structure graph, in ``map``."""

    allowed_frames: ClassVar[frozenset[str]] = frozenset({"map"})
    #: polygon vertices of all clusters, 2 numbers each.
    max_array_elements: ClassVar[int] = 2_000_000
    kind: Literal["structure"] = "structure"
    clusters: tuple[ClusterMsg, ...]
    vertices: tuple[GraphVertexMsg, ...]
    edges: tuple[GraphEdgeMsg, ...]
    diagnostics: StructureDiagnosticsMsg = StructureDiagnosticsMsg()

    @model_validator(mode="after")
    def _check_refs(self) -> StructureMsg:
        for what, items in (("cluster", self.clusters), ("vertex", self.vertices),
                            ("edge", self.edges)):
            ids = [x.id for x in items]
            if len(set(ids)) != len(ids):
                raise ValueError(f"duplicate {what} ids")
        vids = {v.id for v in self.vertices}
        cids = {c.id for c in self.clusters}
        for e in self.edges:
            if e.u not in vids or e.v not in vids:
                raise ValueError(f"edge {e.id} refers to an unknown vertex")
            if e.cluster is not None and e.cluster not in cids:
                raise ValueError(f"edge {e.id} refers to unknown cluster {e.cluster}")
        return self

    def to_graph(self) -> StructureGraph:
        """The :class:`~bridgenav.structure_graph.StructureGraph` of this message."""
        return StructureGraph(
            tuple(Vertex(v.id, v.x_m, v.y_m, v.kind) for v in self.vertices),
            tuple(Edge(e.id, e.u, e.v, e.length_m, e.cluster) for e in self.edges),
        )

    @staticmethod
    def graph_fields(graph: StructureGraph) -> dict[str, Any]:
        """``vertices`` and ``edges`` keyword arguments built from a graph."""
        return {
            "vertices": tuple(
                GraphVertexMsg(id=v.id, x_m=v.x_m, y_m=v.y_m, kind=v.kind) for v in graph.vertices
            ),
            "edges": tuple(
                GraphEdgeMsg(id=e.id, u=e.u, v=e.v, length_m=e.length_m, cluster=e.cluster)
                for e in graph.edges
            ),
        }


# ---------------------------------------------------------------------------------------
# Plans
# ---------------------------------------------------------------------------------------


class RouteMsg(BaseMsg):
    """The inspection route: a walk over the structure graph (vertex and edge ids).

    ``edge_walk[i]`` joins ``walk[i]`` and ``walk[i + 1]``; ``deadhead_m`` is the length
    travelled more than once. ``plan_id`` is the id of the goal it answers;
    ``structure_stamp_ns`` the ``header.stamp_ns`` of the structure it was planned on (so a
    consumer pairs the route with that structure, whatever order the two arrive in);
    ``face_xy`` the goal's point the path's end should face.
    """

    allowed_frames: ClassVar[frozenset[str]] = frozenset({"map"})
    kind: Literal["route"] = "route"
    plan_id: Id
    walk: tuple[Id, ...] = Field(min_length=1)
    edge_walk: tuple[Id, ...]
    length_m: NonNegFloat
    deadhead_m: NonNegFloat
    method: Name
    structure_stamp_ns: NonNegInt | None = None
    face_xy: tuple[FiniteFloat, FiniteFloat] | None = None

    @model_validator(mode="after")
    def _check_walk(self) -> RouteMsg:
        if len(self.edge_walk) != len(self.walk) - 1:
            raise ValueError(
                f"edge_walk has {len(self.edge_walk)} edges for a walk of {len(self.walk)} "
                f"vertices; expected {len(self.walk) - 1}"
            )
        if self.deadhead_m > self.length_m + 1e-9:
            raise ValueError("deadhead_m exceeds length_m")
        return self


class PathMsg(BaseMsg):
    """Footprint-safe poses along the route: (M, 3) float64 ``[x_m, y_m, yaw_rad]`` in ``map``.

    ``stops_short``: empty for a path along the whole route; else why it ends before the
    route's end (a whole-bridge route whose leg near the frontier failed: the robot drives as
    far as the planner got and the mission plans again from the next map).
    """

    allowed_frames: ClassVar[frozenset[str]] = frozenset({"map"})
    #: 200 000 poses: 2 km at the planner's 1 cm spacing.
    max_array_elements: ClassVar[int] = 200_000 * 3
    kind: Literal["path"] = "path"
    plan_id: Id
    poses: Poses3
    length_m: NonNegFloat
    stops_short: str = Field(default="", max_length=2000)


class TrajectoryMsg(BaseMsg):
    """A time-parameterised trajectory the controller follows.

    ``samples`` is (K, 6) float64 ``[t_s, x_m, y_m, yaw_rad, v_mps, omega_radps]`` with ``t_s``
    non-decreasing from 0, relative to ``start_ns`` (wall clock).
    """

    allowed_frames: ClassVar[frozenset[str]] = frozenset({"map"})
    #: 500 000 samples: 2.8 h at 50 Hz.
    max_array_elements: ClassVar[int] = 500_000 * 6
    kind: Literal["trajectory"] = "trajectory"
    plan_id: Id
    start_ns: NonNegInt
    samples: Samples6

    @model_validator(mode="after")
    def _check_time(self) -> TrajectoryMsg:
        t = self.samples[:, 0]
        if t[0] < 0 or (len(t) > 1 and bool(np.any(np.diff(t) < 0))):
            raise ValueError("trajectory times must start at >= 0 and never decrease")
        return self

    @property
    def duration_s(self) -> float:
        return float(self.samples[-1, 0])


class VelocityCommandMsg(BaseMsg):
    """A body-velocity command in ``base_link``; never to be applied after ``expires_ns``."""

    allowed_frames: ClassVar[frozenset[str]] = frozenset({"base_link"})
    kind: Literal["velocity_command"] = "velocity_command"
    v_mps: FiniteFloat
    omega_radps: FiniteFloat
    expires_ns: NonNegInt
    plan_id: Id | None = None

    @model_validator(mode="after")
    def _check_expiry(self) -> VelocityCommandMsg:
        if self.expires_ns < self.header.stamp_ns:
            raise ValueError("expires_ns is before header.stamp_ns")
        return self

    def is_fresh(self, now_ns: int) -> bool:
        """True while the command may still be applied."""
        return now_ns <= self.expires_ns


# ---------------------------------------------------------------------------------------
# Mission
# ---------------------------------------------------------------------------------------


class MissionGoalMsg(BaseMsg):
    """What the mission asks the planners for, in ``map``.

    ``start``/``end`` are a structure-graph vertex id or a pose (the nearest vertex is used);
    ``end`` may also name a policy: ``"farthest"`` (the vertex farthest from the start along
    the structure, where the next frame begins) or ``"start"`` (a closed tour).
    ``required_edges`` (None: every edge) restricts the route; ``inspected_bars`` lists
    cluster ids already inspected in earlier frames. ``request_frame`` asks the robot for a
    fresh cloud before planning (the route planner then waits for a structure stamped after
    the goal); ``frame_index`` numbers the frames of a multi-frame mission.
    ``structure_stamp_ns`` (whole-bridge mode) names the structure to plan on: the bridge
    graph the mission published on ``mission/bridge`` with that stamp; ``face_xy`` is where
    the path's end should look (the next frame's frontier): the camera looks forwards.
    """

    allowed_frames: ClassVar[frozenset[str]] = frozenset({"map"})
    kind: Literal["mission_goal"] = "mission_goal"
    goal_id: Id
    start: Id | Pose2DMsg
    end: Id | Pose2DMsg | Literal["farthest", "start"] = "farthest"
    required_edges: tuple[Id, ...] | None = None
    inspected_bars: tuple[Id, ...] = ()
    request_frame: bool = True
    frame_index: NonNegInt = 0
    structure_stamp_ns: NonNegInt | None = None
    face_xy: tuple[FiniteFloat, FiniteFloat] | None = None


#: The mission's phase on the wire: the executive's :class:`bridgenav.executive.Phase` itself
#: (one definition; the wire only names it).
MissionState = Phase


class BarCoverageMsg(_Frozen):
    """Inspection progress of one bar (cluster id), measured from the executed poses;
    ``unreachable`` says why the mission cannot reach what is left of it (empty: it can)."""

    bar_id: Id
    inspected: bool
    fraction: Fraction
    unreachable: Annotated[str, Field(max_length=500)] = ""


class MissionStatusMsg(BaseMsg):
    """The mission executive's report: state, overall progress in [0, 1], per-bar coverage."""

    allowed_frames: ClassVar[frozenset[str]] = frozenset({"map"})
    kind: Literal["mission_status"] = "mission_status"
    goal_id: Id | None = None
    state: MissionState
    progress: Fraction = 0.0
    coverage: tuple[BarCoverageMsg, ...] = ()
    message: Annotated[str, Field(max_length=2000)] = ""


class ControlProgressMsg(BaseMsg):
    """The motion controller's progress along the trajectory of plan ``plan_id``.

    ``state`` is ``tracking`` while commands flow, ``done`` once the end of the trajectory
    is reached and a zero command sent, ``aborted`` when tracking stopped early (``message``
    says why: no fresh pose, preempted by a new path, stopping). ``elapsed_s`` counts from
    the trajectory's ``start_ns``; the errors are the reference point's distance from the
    trajectory's reference, metres.
    """

    allowed_frames: ClassVar[frozenset[str]] = frozenset({"map"})
    kind: Literal["control_progress"] = "control_progress"
    plan_id: Id
    state: Literal["tracking", "done", "aborted"]
    elapsed_s: NonNegFloat
    duration_s: NonNegFloat
    max_error_m: NonNegFloat = 0.0
    final_error_m: NonNegFloat = 0.0
    message: Annotated[str, Field(max_length=2000)] = ""


# ---------------------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------------------


class ErrorEventMsg(BaseMsg):
    """A typed error a service published instead of dying (on ``…/events/<service>``).

    ``input_key`` is the key of the input that caused it, ``error_type`` the exception class
    name (``CodecError``, ``NoPathError``, …), ``input_seq`` its header's seq when known.
    """

    kind: Literal["error_event"] = "error_event"
    service: Name
    input_key: Annotated[str, Field(max_length=500)]
    error_type: Name
    message: Annotated[str, Field(max_length=2000)]
    input_seq: NonNegInt | None = None
