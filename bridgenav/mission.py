"""The mission executive's logic: the bars of a frame, inspection progress, the state machine.

Pure: no transport, no clock of its own (every call is given the time), no I/O. The
``mission`` service (:mod:`bridgenav.services.mission`) feeds it the messages it receives and
publishes what it returns. Turning a goal into route arguments is :mod:`bridgenav.goal`'s job
(the ``route_planner`` service calls it); "bar" means what :mod:`bridgenav.coverage` says (a
cluster id; its centreline is the chain of graph edges of that cluster).

One frame of a mission goes through the phases of :class:`Phase` (the wire's
``MissionState`` is this enum)::

    IDLE --start--> WAITING_FOR_FRAME --structure--> PLANNING_ROUTE --route--> PLANNING_PATH
         --path--> EXECUTING --controller done, every bar inspected--> DONE
              (any deadline, a typed error of the stage, a bar missed) --> FAILED
    (any active phase) --a needed service lost--> PAUSED --all back: resume--> PLANNING_ROUTE
                                                         (or WAITING_FOR_FRAME, a fresh frame)
                       --not back in time, or lost again after max_replans--> FAILED

Each wait has a deadline (:class:`Deadlines`), so a missing service or a lost message ends in
FAILED with a reason, never in a wait for ever. Which process serves each stage is given to
the executive (:class:`Stages`, from the mission settings), never written here. The service
feeds the liveliness of the other processes (:meth:`MissionExecutive.on_service_lost` /
``on_service_back``): losing one that the goal in flight still needs (the stage's service
and those of later stages, and the robot) pauses the frame, since what that service would
have published (a trajectory, the controller's "done" or "aborted") can no longer arrive.
When every needed service is back, :meth:`MissionExecutive.resume` issues a new goal for the
same frame from the robot's current pose, with the bars already inspected from the executed
poses as ``inspected_bars`` (a fresh frame instead when a planner, which keeps the structure
only in memory, was restarted).

Progress is kept across frames in :class:`InspectionProgress`: the bars inspected so far as
centrelines in ``map``, so a next frame (a later issue: multi-frame inspection) can find
which of its bars are already done (:meth:`InspectionProgress.inspected_in`) and pass them
as the goal's ``inspected_bars``.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import networkx as nx
import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from bridgenav.coverage import (
    END_MARGIN_M,
    TOLERANCE_M,
    Segments,
    inspected_segments,
    segments_from_graph,
)
from bridgenav.errors import InvalidInputError
from bridgenav.goal import END_POLICIES, EndPolicy
from bridgenav.robot import as_poses
from bridgenav.structure_graph import StructureGraph

__all__ = [
    "MAX_REPLANS",
    "BarState",
    "Deadlines",
    "GoalRequest",
    "InspectionProgress",
    "MissionExecutive",
    "MissionReport",
    "Phase",
    "Stages",
    "bar_centrelines",
]

# ---------------------------------------------------------------------------------------
# Bars of a frame
# ---------------------------------------------------------------------------------------


def bar_centrelines(
    graph: StructureGraph, bars: Iterable[int]
) -> dict[int, NDArray[np.float64]]:
    """Each bar's centreline: the polyline of the graph edges along it, in ``map``.

    A perceived bar's edges run end -> centre -> border (or border -> centre -> border);
    chained in order they are the line the robot's reference point travels.

    Parameters
    ----------
    graph : StructureGraph
    bars : iterable of int
        Cluster ids of the bars.

    Returns
    -------
    dict bar id -> (K, 2) float64, read-only, K >= 2.

    Raises
    ------
    InvalidInputError
        A bar has no edge, or its edges do not form one simple path.

    Examples
    --------
    >>> from bridgenav.structure_graph import Edge, Vertex
    >>> g = StructureGraph((Vertex(0, 0, 0, "end"), Vertex(1, 1, 0, "centre"),
    ...                     Vertex(2, 2, 0, "border")), (Edge(0, 1, 0, 1, 7), Edge(1, 1, 2, 1, 7)))
    >>> bar_centrelines(g, [7])[7].tolist()
    [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]
    """
    out: dict[int, NDArray[np.float64]] = {}
    for bar in bars:
        edges = [e for e in graph.edges if e.cluster == bar]
        if not edges:
            raise InvalidInputError(f"bar {bar} has no edge in the graph")
        g = nx.Graph()
        g.add_edges_from((e.u, e.v) for e in edges)
        ends = sorted(v for v, d in g.degree() if d == 1)
        if len(ends) != 2 or g.number_of_edges() != len(edges) or not nx.is_connected(g):
            raise InvalidInputError(f"the edges of bar {bar} do not form one simple path")
        # Start at the free end, if any, so a polyline runs from its end inwards.
        kinds = {v: graph.vertex(v).kind for v in ends}
        first = next((v for v in ends if kinds[v] == "end"), ends[0])
        order = nx.shortest_path(g, first, ends[1] if first == ends[0] else ends[0])
        line = np.array([[graph.vertex(v).x_m, graph.vertex(v).y_m] for v in order],
                        dtype=np.float64)
        line.flags.writeable = False
        out[int(bar)] = line
    return out


# ---------------------------------------------------------------------------------------
# Progress across frames
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class InspectionProgress:
    """Bars inspected so far, kept in ``map`` so that any later frame can use them.

    Attributes
    ----------
    centrelines : tuple of (K, 2) float64
        Centrelines of the inspected bars (``map``, metres), read-only.
    frames : int
        Frames completed.
    """

    centrelines: tuple[NDArray[np.float64], ...] = ()
    frames: int = 0

    def __post_init__(self) -> None:
        for c in self.centrelines:
            c.flags.writeable = False

    def with_frame(self, inspected: Iterable[ArrayLike]) -> InspectionProgress:
        """A copy with one more frame and the given inspected centrelines added."""
        lines = tuple(np.array(c, dtype=np.float64).reshape(-1, 2) for c in inspected)
        return InspectionProgress(self.centrelines + lines, self.frames + 1)

    def inspected_in(
        self,
        bars: Mapping[int, ArrayLike],
        *,
        tolerance_m: float = TOLERANCE_M,
        min_fraction: float = 0.9,
    ) -> tuple[int, ...]:
        """Ids of ``bars`` (id -> (K, 2) centreline in ``map``) already inspected.

        A bar counts as inspected when at least ``min_fraction`` of its centreline (sampled
        every 2 cm) lies within ``tolerance_m`` of an inspected centreline.

        Raises
        ------
        InvalidInputError
            A centreline that is not (K >= 2, 2) finite, or bad thresholds.

        Examples
        --------
        >>> p = InspectionProgress().with_frame([[[0.0, 0.0], [2.0, 0.0]]])
        >>> p.inspected_in({4: [[0.5, 0.05], [1.5, 0.05]], 5: [[0.0, 1.0], [2.0, 1.0]]})
        (4,)
        """
        if not (tolerance_m > 0 and 0 < min_fraction <= 1):
            raise InvalidInputError(
                f"tolerance_m = {tolerance_m}, min_fraction = {min_fraction}; expected > 0 "
                "and in (0, 1]"
            )
        if not self.centrelines:
            return ()
        done = shapely.MultiLineString([shapely.LineString(c) for c in self.centrelines])
        shapely.prepare(done)
        out = []
        for bar, line in bars.items():
            pts = _sample_polyline(line, 0.02)
            near = shapely.distance(done, shapely.points(pts)) <= tolerance_m
            if near.mean() >= min_fraction:
                out.append(int(bar))
        return tuple(sorted(out))


def _sample_polyline(line: ArrayLike, step_m: float) -> NDArray[np.float64]:
    p = np.asarray(line, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 2 or not np.isfinite(p).all():
        raise InvalidInputError(f"a centreline must be a finite (K >= 2, 2) array, got {p.shape}")
    seg = np.hypot(*np.diff(p, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], max(2, math.ceil(s[-1] / step_m) + 1))
    return np.column_stack([np.interp(t, s, p[:, 0]), np.interp(t, s, p[:, 1])])


# ---------------------------------------------------------------------------------------
# The state machine
# ---------------------------------------------------------------------------------------


class Phase(enum.StrEnum):
    """Where a mission is. The one definition: the wire's ``MissionState`` is this enum."""

    IDLE = "idle"
    WAITING_FOR_FRAME = "waiting_for_frame"
    PLANNING_ROUTE = "planning_route"
    PLANNING_PATH = "planning_path"
    EXECUTING = "executing"
    PAUSED = "paused"
    DONE = "done"
    FAILED = "failed"
    STOPPED = "stopped"


_FINAL = frozenset({Phase.DONE, Phase.FAILED, Phase.STOPPED})
#: Re-plans of one frame after lost services before a further loss fails it.
MAX_REPLANS = 3


@dataclass(frozen=True, slots=True)
class Stages:
    """The process (its health/events name) that serves each stage of a frame.

    Attributes
    ----------
    robot : publishes the frame's cloud and the poses (the simulator or the driver).
    perception : cloud -> structure.
    route_planner : structure + goal -> route.
    path_planner : route -> path.
    motion_controller : path -> trajectory, tracking, "done" or "aborted".
    """

    robot: str = "sim_robot"
    perception: str = "perception"
    route_planner: str = "route_planner"
    path_planner: str = "path_planner"
    motion_controller: str = "motion_controller"

    def __post_init__(self) -> None:
        names = self.all
        if any(not isinstance(n, str) or not n for n in names) or len(set(names)) != len(names):
            raise InvalidInputError(f"stage services must be distinct names, got {names}")

    @property
    def all(self) -> tuple[str, ...]:
        """Every stage's service, in stage order (robot first)."""
        return (self.robot, self.perception, self.route_planner, self.path_planner,
                self.motion_controller)

    def of(self, phase: Phase) -> frozenset[str]:
        """The services whose typed errors fail ``phase`` (empty for a phase with none)."""
        return {
            Phase.WAITING_FOR_FRAME: frozenset({self.robot, self.perception}),
            Phase.PLANNING_ROUTE: frozenset({self.route_planner}),
            Phase.PLANNING_PATH: frozenset({self.path_planner}),
            Phase.EXECUTING: frozenset({self.motion_controller}),
        }.get(phase, frozenset())

    def needed(self, phase: Phase) -> frozenset[str]:
        """Services the goal in flight still needs in ``phase``: the stage's and every later
        stage's (they must be live to take what the stage will publish), and the robot."""
        later = {
            Phase.WAITING_FOR_FRAME: self.all[1:],
            Phase.PLANNING_ROUTE: self.all[2:],
            Phase.PLANNING_PATH: self.all[3:],
            Phase.EXECUTING: self.all[4:],
        }.get(phase, ())
        return frozenset({self.robot, *later}) if later else frozenset()

    @property
    def hold_structure(self) -> frozenset[str]:
        """Services that keep the frame's structure in memory only: once restarted, a
        re-plan needs a fresh frame."""
        return frozenset({self.route_planner, self.path_planner})


@dataclass(frozen=True, slots=True)
class Deadlines:
    """How long each wait of a frame may take, seconds.

    Attributes
    ----------
    frame_s : from the goal to the structure of the requested frame.
    route_s : from the structure to the route.
    path_s : from the route to the path.
    trajectory_s : from the path to the controller's trajectory.
    execution_factor, execution_slack_s : execution may take the trajectory's duration
        times the factor plus the slack.
    services_back_s : from the loss of a needed service to its return (PAUSED).
    """

    frame_s: float = 30.0
    route_s: float = 20.0
    path_s: float = 90.0
    trajectory_s: float = 20.0
    execution_factor: float = 1.5
    execution_slack_s: float = 20.0
    services_back_s: float = 30.0

    def __post_init__(self) -> None:
        for name in ("frame_s", "route_s", "path_s", "trajectory_s", "execution_factor",
                     "services_back_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidInputError(f"Deadlines.{name} = {value!r}; expected a finite > 0")
        if not (math.isfinite(self.execution_slack_s) and self.execution_slack_s >= 0):
            raise InvalidInputError(
                f"Deadlines.execution_slack_s = {self.execution_slack_s!r}; expected >= 0"
            )


@dataclass(frozen=True, slots=True)
class GoalRequest:
    """What the executive asks the planners for (the service turns it into a MissionGoal).

    Attributes
    ----------
    goal_id : int
    frame_index : int
    start_pose : (3,) float64, the robot's pose in ``map`` when the goal was made.
    end : the end policy.
    inspected_bars : cluster ids already inspected (see :class:`InspectionProgress`).
    request_frame : ask the robot for a fresh frame (False: plan on the frame's structure,
        after a pause).
    """

    goal_id: int
    frame_index: int
    start_pose: NDArray[np.float64]
    end: EndPolicy
    inspected_bars: tuple[int, ...] = ()
    request_frame: bool = True

    def __post_init__(self) -> None:
        self.start_pose.flags.writeable = False


@dataclass(frozen=True, slots=True)
class BarState:
    """Coverage of one bar: inspected or not, and the fraction of its centreline done."""

    bar_id: int
    inspected: bool
    fraction: float


@dataclass(frozen=True, slots=True)
class MissionReport:
    """A snapshot of the mission for ``mission/status``.

    Attributes
    ----------
    phase : Phase
    goal_id : the current goal, None before the first.
    frame_index : frame of the current goal.
    progress : inspected bars / bars of the frame (0 before a structure; 1 when done).
    bars : per-bar coverage, by bar id.
    message : what the executive is waiting for, or why it failed.
    """

    phase: Phase
    goal_id: int | None
    frame_index: int
    progress: float
    bars: tuple[BarState, ...]
    message: str


@dataclass(slots=True)
class _Frame:
    goal: GoalRequest
    goal_stamp_ns: int
    graph: StructureGraph | None = None
    bar_ids: tuple[int, ...] = ()
    segments: Segments | None = None
    edge_bar: NDArray[np.int64] = field(default_factory=lambda: np.empty(0, np.int64))
    structure_stamp_ns: int | None = None
    duration_s: float | None = None
    poses: list[NDArray[np.float64]] = field(default_factory=list)
    bars: tuple[BarState, ...] = ()
    replans: int = 0
    #: services lost at any time since this frame's structure arrived
    lost_since_structure: set[str] = field(default_factory=set)
    paused_in: Phase | None = None


class MissionExecutive:
    """The mission's state machine, one frame at a time (see the module docstring).

    Every input method takes ``now_s`` (a monotonic clock, seconds) and returns True when
    the report changed (the service then publishes a status). :meth:`tick` checks the
    deadlines and refreshes the coverage while executing.

    Parameters
    ----------
    deadlines : Deadlines
    end : EndPolicy
        Where routes end.
    progress : InspectionProgress, optional
        Bars inspected in earlier frames (persistent progress, a later issue).
    stages : Stages, optional
        The process serving each stage (default :class:`Stages`' names).
    tolerance_m, end_margin_m : float
        The inspection rule (DESIGN.md, :func:`bridgenav.coverage.inspected_segments`):
        every centreline point farther than ``end_margin_m`` from a free end within
        ``tolerance_m`` of the executed path.
    max_replans : int
        Re-plans of one frame after lost services; a needed service lost once more fails it.

    Examples
    --------
    >>> ex = MissionExecutive()
    >>> goal = ex.start(0.0, [0.0, 0.0, 0.0], goal_stamp_ns=10)
    >>> ex.report.phase, goal.goal_id
    (<Phase.WAITING_FOR_FRAME: 'waiting_for_frame'>, 0)
    >>> _ = ex.tick(31.0)
    >>> ex.report.phase, ex.report.message[:20]
    (<Phase.FAILED: 'failed'>, 'goal 0: no structure')
    """

    def __init__(
        self,
        deadlines: Deadlines | None = None,
        *,
        end: EndPolicy = "farthest",
        progress: InspectionProgress | None = None,
        stages: Stages | None = None,
        tolerance_m: float = TOLERANCE_M,
        end_margin_m: float = END_MARGIN_M,
        max_replans: int = MAX_REPLANS,
    ) -> None:
        if end not in END_POLICIES:
            raise InvalidInputError(f"end policy {end!r}; expected one of {list(END_POLICIES)}")
        if isinstance(max_replans, bool) or not isinstance(max_replans, int) or max_replans < 0:
            raise InvalidInputError(f"max_replans = {max_replans!r}; expected an int >= 0")
        self.max_replans = max_replans
        self._lost: set[str] = set()
        self.deadlines = deadlines if deadlines is not None else Deadlines()
        self.stages = stages if stages is not None else Stages()
        self.end: EndPolicy = end
        self.progress = progress if progress is not None else InspectionProgress()
        self.tolerance_m = tolerance_m
        self.end_margin_m = end_margin_m
        self.phase = Phase.IDLE
        self.message = "waiting for services"
        self._next_goal = 0
        self._frame: _Frame | None = None
        self._deadline_s = math.inf
        self._waiting_for = ""

    # -- reporting ---------------------------------------------------------------------
    @property
    def report(self) -> MissionReport:
        f = self._frame
        bars = f.bars if f is not None else ()
        if self.phase is Phase.DONE:
            progress = 1.0
        else:
            progress = sum(b.inspected for b in bars) / len(bars) if bars else 0.0
        return MissionReport(
            phase=self.phase,
            goal_id=None if f is None else f.goal.goal_id,
            frame_index=self.progress.frames if f is None else f.goal.frame_index,
            progress=progress,
            bars=bars,
            message=self.message,
        )

    @property
    def finished(self) -> bool:
        return self.phase in _FINAL

    @property
    def executed_poses(self) -> NDArray[np.float64]:
        """(M, 3) poses recorded in the current frame (while executing and while paused)."""
        f = self._frame
        if f is None or not f.poses:
            return np.empty((0, 3))
        return np.vstack(f.poses)

    # -- transitions -------------------------------------------------------------------
    def _enter(self, phase: Phase, now_s: float, wait_s: float, message: str) -> bool:
        self.phase = phase
        self.message = message
        self._deadline_s = now_s + wait_s
        self._waiting_for = message
        return True

    def fail(self, reason: str) -> bool:
        """End the mission as FAILED with ``reason`` (no effect once finished)."""
        if self.finished:
            return False
        self.phase = Phase.FAILED
        self.message = reason
        self._deadline_s = math.inf
        return True

    def stop(self, reason: str = "stopped") -> bool:
        """End the mission as STOPPED (the service is shutting down)."""
        if self.finished:
            return False
        self.phase = Phase.STOPPED
        self.message = reason
        return True

    def start(self, now_s: float, pose: ArrayLike, *, goal_stamp_ns: int) -> GoalRequest:
        """Begin a frame from the robot's ``pose``: the goal to publish (asks for a frame).

        ``goal_stamp_ns`` is the goal header's stamp: only a structure stamped at or after it
        answers the goal.

        Raises
        ------
        InvalidInputError
            A frame is already running, or ``pose`` is not a finite (3,) pose.
        """
        if self.phase not in (Phase.IDLE, Phase.DONE):
            raise InvalidInputError(f"cannot start a frame while {self.phase.value}")
        p = as_poses(pose, name="pose")[0].copy()
        goal = GoalRequest(self._next_goal, self.progress.frames, p, self.end)
        self._next_goal += 1
        self._frame = _Frame(goal, int(goal_stamp_ns))
        self._enter(Phase.WAITING_FOR_FRAME, now_s, self.deadlines.frame_s,
                    f"goal {goal.goal_id}: waiting for the structure of a fresh frame")
        return goal

    def on_structure(
        self, now_s: float, stamp_ns: int, graph: StructureGraph, bar_ids: Iterable[int]
    ) -> bool:
        """A structure arrived: its ``graph`` (``map``) and the cluster ids of its bars.

        Taken when waiting for a frame and stamped at or after the goal; ignored otherwise.
        A bar's centreline is the chain of graph edges along it (``edge.cluster``).
        """
        f = self._frame
        if self.phase is not Phase.WAITING_FOR_FRAME or f is None or stamp_ns < f.goal_stamp_ns:
            return False
        bars = tuple(sorted({int(b) for b in bar_ids}))
        on_edges = {e.cluster for e in graph.edges}
        if not bars:
            return self.fail(f"goal {f.goal.goal_id}: the structure has no bars")
        if not set(bars) <= on_edges:
            return self.fail(f"goal {f.goal.goal_id}: bars {sorted(set(bars) - on_edges)} "
                             "have no edge in the structure graph")
        f.graph, f.bar_ids = graph, bars
        f.segments = segments_from_graph(graph)
        f.edge_bar = np.array([-1 if e.cluster is None else e.cluster for e in graph.edges],
                              dtype=np.int64)
        f.structure_stamp_ns = int(stamp_ns)
        f.bars = tuple(BarState(b, False, 0.0) for b in bars)
        return self._enter(Phase.PLANNING_ROUTE, now_s, self.deadlines.route_s,
                           f"goal {f.goal.goal_id}: {len(bars)} bars perceived, "
                           "waiting for the route")

    def on_route(self, now_s: float, plan_id: int, length_m: float) -> bool:
        """The route of ``plan_id`` arrived."""
        f = self._frame
        if self.phase is not Phase.PLANNING_ROUTE or f is None or plan_id != f.goal.goal_id:
            return False
        return self._enter(Phase.PLANNING_PATH, now_s, self.deadlines.path_s,
                           f"goal {plan_id}: route of {length_m:.2f} m, waiting for the path")

    def on_path(self, now_s: float, plan_id: int, length_m: float) -> bool:
        """The path of ``plan_id`` arrived: execution begins (the trajectory is awaited)."""
        f = self._frame
        if self.phase is not Phase.PLANNING_PATH or f is None or plan_id != f.goal.goal_id:
            return False
        return self._enter(Phase.EXECUTING, now_s, self.deadlines.trajectory_s,
                           f"goal {plan_id}: path of {length_m:.2f} m, waiting for the "
                           "trajectory")

    def on_trajectory(self, now_s: float, plan_id: int, duration_s: float) -> bool:
        """The controller's trajectory of ``plan_id``: sets the execution deadline."""
        f = self._frame
        if self.phase is not Phase.EXECUTING or f is None or plan_id != f.goal.goal_id:
            return False
        f.duration_s = float(duration_s)
        d = self.deadlines
        self._deadline_s = now_s + duration_s * d.execution_factor + d.execution_slack_s
        self.message = f"goal {plan_id}: executing a {duration_s:.1f} s trajectory"
        return True

    def on_pose(self, pose: ArrayLike) -> None:
        """An executed pose (recorded while executing, and while paused: the robot may
        still be moving when the controller's link is lost)."""
        if self.phase in (Phase.EXECUTING, Phase.PAUSED) and self._frame is not None:
            self._frame.poses.append(as_poses(pose, name="pose")[0].copy())

    def on_progress(self, now_s: float, plan_id: int, state: str, message: str = "") -> bool:
        """The controller's progress: ``"done"`` ends the frame, ``"aborted"`` fails it."""
        f = self._frame
        if self.phase is not Phase.EXECUTING or f is None or plan_id != f.goal.goal_id:
            return False
        if state == "aborted":
            return self.fail(f"goal {plan_id}: the motion controller aborted: {message}")
        if state != "done":
            return False
        self._update_coverage()
        missed = [b.bar_id for b in f.bars if not b.inspected]
        if missed:
            return self.fail(
                f"goal {plan_id}: trajectory complete but bars {missed} not inspected "
                f"(fractions {[round(b.fraction, 2) for b in f.bars if not b.inspected]})"
            )
        return self._finish(f"goal {plan_id}: done, all {len(f.bars)} bars inspected")

    def _finish(self, message: str) -> bool:
        f = self._frame
        assert f is not None and f.graph is not None
        self.progress = self.progress.with_frame(bar_centrelines(f.graph, f.bar_ids).values())
        self.phase = Phase.DONE
        self._deadline_s = math.inf
        self.message = message
        return True

    def on_error(self, now_s: float, service: str, error_type: str, message: str) -> bool:
        """A typed error event: fails the frame when it comes from the current stage's
        service (perception while waiting for a frame, the path planner while planning the
        path...), and always when the robot reports its feet off the steel."""
        if self.finished or self.phase is Phase.IDLE:
            return False
        if error_type == "OffSteelError" or service in self.stages.of(self.phase):
            goal = "" if self._frame is None else f"goal {self._frame.goal.goal_id}: "
            return self.fail(f"{goal}{service} reported {error_type}: {message}")
        return False

    # -- liveliness of the other services ---------------------------------------------
    @property
    def lost_services(self) -> tuple[str, ...]:
        """Services whose liveliness token is gone (reported lost and not back), sorted."""
        return tuple(sorted(self._lost))

    def _resume_fresh(self) -> bool:
        f = self._frame
        return (f is None or f.graph is None
                or bool(f.lost_since_structure & self.stages.hold_structure))

    def _resume_needs(self) -> list[str]:
        phase = Phase.WAITING_FOR_FRAME if self._resume_fresh() else Phase.PLANNING_ROUTE
        return sorted(self._lost & self.stages.needed(phase))

    def on_service_lost(self, now_s: float, name: str) -> bool:
        """The liveliness token of service ``name`` is gone (the process died or its link
        is down).

        Pauses the frame when the goal in flight needs ``name`` (the service of the current
        stage or of a later one, or the robot); once the frame was re-planned
        ``max_replans`` times, fails it instead. A service not needed is only noted.
        """
        self._lost.add(name)
        f = self._frame
        if f is None or self.finished or self.phase is Phase.IDLE:
            return False
        if f.graph is not None:
            f.lost_since_structure.add(name)
        gid = f.goal.goal_id
        if self.phase is Phase.PAUSED:
            if name not in self._resume_needs():
                return False
            self.message = self._paused_message()
            return True
        if name not in self.stages.needed(self.phase):
            return False
        if f.replans >= self.max_replans:
            return self.fail(f"goal {gid}: {name} lost (liveliness token gone) while "
                             f"{self.phase.value}, after {f.replans} re-plans of this frame")
        self._update_coverage()
        f.paused_in = self.phase
        self.phase = Phase.PAUSED
        self._deadline_s = now_s + self.deadlines.services_back_s
        self.message = self._paused_message()
        self._waiting_for = self.message
        return True

    def on_service_back(self, now_s: float, name: str) -> bool:
        """The liveliness token of service ``name`` is back. True when the report changed;
        :attr:`can_resume` tells when a paused frame may be re-planned."""
        if name not in self._lost:
            return False
        self._lost.discard(name)
        if self.phase is not Phase.PAUSED:
            return False
        f = self._frame
        gid = "?" if f is None else f.goal.goal_id
        missing = self._resume_needs()
        self.message = (self._paused_message() if missing
                        else f"goal {gid}: {name} is back, every needed service live: re-plan")
        return True

    @property
    def can_resume(self) -> bool:
        """Paused, and every service the re-plan needs is live again."""
        return self.phase is Phase.PAUSED and not self._resume_needs()

    def _paused_message(self) -> str:
        f = self._frame
        assert f is not None and f.paused_in is not None
        missing = self._resume_needs()
        return (f"goal {f.goal.goal_id}: paused while {f.paused_in.value}: "
                f"{', '.join(missing)} gone (liveliness token lost: the process died or "
                f"the link is down); waiting up to {self.deadlines.services_back_s:g} s, "
                f"re-plan {f.replans + 1} of {self.max_replans}")

    def resume(self, now_s: float, pose: ArrayLike, *, goal_stamp_ns: int) -> GoalRequest:
        """Re-plan the paused frame from the robot's ``pose``: the new goal to publish.

        The goal keeps the frame index and lists the bars inspected so far (from every pose
        executed in this frame); it plans on the frame's structure (``request_frame`` False,
        next phase PLANNING_ROUTE) unless there is none yet or a planner holding it was
        restarted (a fresh frame: WAITING_FOR_FRAME, stamped ``goal_stamp_ns``). Executed
        poses are kept, so coverage counts the work done before the pause. When every bar
        is already inspected, the frame is DONE and no goal need be published (the goal
        returned has every bar in ``inspected_bars``).

        Raises
        ------
        InvalidInputError
            Not paused, a needed service still lost (see :attr:`can_resume`), or a bad pose.
        """
        f = self._frame
        if self.phase is not Phase.PAUSED or f is None:
            raise InvalidInputError(f"cannot resume while {self.phase.value}")
        missing = self._resume_needs()
        if missing:
            raise InvalidInputError(f"cannot resume: {', '.join(missing)} still lost")
        p = as_poses(pose, name="pose")[0].copy()
        fresh = self._resume_fresh()
        self._update_coverage()
        done = tuple(b.bar_id for b in f.bars if b.inspected) if not fresh else ()
        goal = GoalRequest(self._next_goal, f.goal.frame_index, p, self.end, done,
                           request_frame=fresh)
        self._next_goal += 1
        f.goal, f.replans, f.paused_in, f.duration_s = goal, f.replans + 1, None, None
        if fresh:
            f.goal_stamp_ns = int(goal_stamp_ns)
            f.lost_since_structure.clear()
            self._enter(Phase.WAITING_FOR_FRAME, now_s, self.deadlines.frame_s,
                        f"goal {goal.goal_id}: re-plan {f.replans} of {self.max_replans} "
                        "from the current pose: waiting for the structure of a fresh frame")
        elif len(done) == len(f.bar_ids):
            self._finish(f"goal {goal.goal_id}: done, all {len(f.bars)} bars inspected "
                         "before the pause")
        else:
            self._enter(Phase.PLANNING_ROUTE, now_s, self.deadlines.route_s,
                        f"goal {goal.goal_id}: re-plan {f.replans} of {self.max_replans} "
                        f"from the current pose, bars {list(done)} already inspected: "
                        "waiting for the route")
        return goal

    def tick(self, now_s: float) -> bool:
        """Check the deadline; refresh the coverage while executing."""
        if self.finished or self.phase is Phase.IDLE:
            return False
        if self.phase is Phase.PAUSED and now_s > self._deadline_s:
            f = self._frame
            assert f is not None and f.paused_in is not None
            return self.fail(
                f"goal {f.goal.goal_id}: {', '.join(self._resume_needs())} not back within "
                f"{self.deadlines.services_back_s:g} s (lost while {f.paused_in.value})")
        if now_s > self._deadline_s:
            waited = {
                Phase.WAITING_FOR_FRAME: "no structure",
                Phase.PLANNING_ROUTE: "no route",
                Phase.PLANNING_PATH: "no path",
                Phase.EXECUTING: "execution not finished",
            }[self.phase]
            f = self._frame
            goal = "" if f is None else f"goal {f.goal.goal_id}: "
            if self.phase is Phase.EXECUTING and f is not None and f.duration_s is None:
                waited = "no trajectory"
            return self.fail(f"{goal}{waited} before the deadline ({self._waiting_for})")
        if self.phase is Phase.EXECUTING:
            before = self._frame.bars if self._frame is not None else ()
            self._update_coverage()
            return self._frame is not None and self._frame.bars != before
        return False

    def _update_coverage(self) -> None:
        f = self._frame
        if f is None or f.segments is None:
            return
        poses = self.executed_poses
        if len(poses) == 0:
            f.bars = tuple(BarState(b, False, 0.0) for b in f.bar_ids)
            return
        cov = inspected_segments(f.segments, poses[:, :2], tolerance_m=self.tolerance_m,
                             end_margin_m=self.end_margin_m)
        seg = f.segments.segments
        length = np.hypot(*(seg[:, 1] - seg[:, 0]).T)
        states = []
        for b in f.bar_ids:
            on = f.edge_bar == b
            w = length[on]
            frac = (float((cov.covered_fraction[on] * w).sum() / w.sum()) if w.sum() > 0
                    else float(cov.covered_fraction[on].min()))
            states.append(BarState(b, bool(cov.inspected[on].all()), frac))
        f.bars = tuple(states)
