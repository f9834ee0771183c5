"""The mission executive: the state machine that drives frames from goal to DONE.

Pure: no transport, no clock of its own (every call is given the time), no I/O. The
``mission`` service (:mod:`bridgenav.services.mission`) feeds it the messages it receives and
publishes what it returns. Turning a goal into route arguments is :mod:`bridgenav.goal`'s job
(the ``route_planner`` service calls it); inspection progress is :mod:`bridgenav.progress`'s
(derived from the executed poses); "bar" means what :mod:`bridgenav.coverage` says (a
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

**Continuing after a restart.** A bar's coverage counts every executed pose of the mission,
earlier frames and earlier lives of the process included (:attr:`MissionExecutive.record`;
gaps in the record are never counted, :func:`bridgenav.progress.inspected_spans`). A
restarted mission is given what the previous life stored (:class:`PriorState`, from
:mod:`bridgenav.mission_store`): the pose record, the next goal id (ids never repeat, so a
stale "aborted" of the previous life's plan is ignored like any other plan's), the frame it
was working on (:class:`FrameRecord`) and the goal whose plan the controller may still be
driving. That plan is **adopted** explicitly: the executive reports EXECUTING "adopting plan
G" and records the poses while the controller finishes or drops it (its "done" or
"aborted", or no sign of it for :attr:`Deadlines.adopt_s`); then :meth:`MissionExecutive.start`
continues the stored frame with a goal that plans on it (``request_frame`` False) and lists
the bars already inspected, or ends DONE at once when none is left. A route planned on
another structure (the planners lost the frame too) fails the frame, naming both stamps.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bridgenav.coverage import END_MARGIN_M, TOLERANCE_M, Segments, segments_from_graph
from bridgenav.errors import InvalidInputError
from bridgenav.goal import END_POLICIES, EndPolicy
from bridgenav.progress import InspectionProgress, Spans, bar_centrelines, inspected_spans
from bridgenav.robot import as_poses
from bridgenav.structure_graph import StructureGraph

__all__ = [
    "MAX_REPLANS",
    "BarState",
    "Deadlines",
    "FrameRecord",
    "GoalRequest",
    "MissionExecutive",
    "MissionReport",
    "Phase",
    "PriorState",
    "Stages",
]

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
    adopt_s : after a restart, how long without any sign (route, path, trajectory,
        progress) of the previous life's plan before it is taken as no longer in flight.
    """

    frame_s: float = 30.0
    route_s: float = 20.0
    path_s: float = 90.0
    trajectory_s: float = 20.0
    execution_factor: float = 1.5
    execution_slack_s: float = 20.0
    services_back_s: float = 30.0
    adopt_s: float = 3.0

    def __post_init__(self) -> None:
        for name in ("frame_s", "route_s", "path_s", "trajectory_s", "execution_factor",
                     "services_back_s", "adopt_s"):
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
        after a pause or a restart).
    structure_stamp_ns : the stamp of the structure to plan on (the frame's, when
        ``request_frame`` is False: the planners then use that one, not the newest; the
        service republishes it on ``mission/bridge`` for planners that no longer hold it).
    """

    goal_id: int
    frame_index: int
    start_pose: NDArray[np.float64]
    end: EndPolicy
    inspected_bars: tuple[int, ...] = ()
    request_frame: bool = True
    structure_stamp_ns: int | None = None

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


@dataclass(frozen=True, slots=True)
class FrameRecord:
    """The frame a mission is working on, as a restarted mission needs it.

    Attributes
    ----------
    frame_index : int
    structure_stamp_ns : the stamp of the frame's structure (the planners answer on it).
    graph : its structure graph in ``map``.
    bar_ids : cluster ids of its bars, sorted.
    """

    frame_index: int
    structure_stamp_ns: int
    graph: StructureGraph
    bar_ids: tuple[int, ...]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (the mission store keeps it as the ``"frame"`` blob)."""
        return {"frame_index": self.frame_index, "structure_stamp_ns": self.structure_stamp_ns,
                "graph": self.graph.to_dict(), "bar_ids": list(self.bar_ids)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FrameRecord:
        """Read :meth:`to_dict` output back.

        Raises
        ------
        InvalidInputError
            A field missing or malformed.
        """
        try:
            return cls(int(data["frame_index"]), int(data["structure_stamp_ns"]),
                       StructureGraph.from_dict(data["graph"]),
                       tuple(sorted(int(b) for b in data["bar_ids"])))
        except (KeyError, TypeError, ValueError) as err:
            raise InvalidInputError(f"malformed frame record: {err!r}") from err


@dataclass(frozen=True, slots=True)
class PriorState:
    """What earlier lives of the mission left (read from :mod:`bridgenav.mission_store`).

    Attributes
    ----------
    poses : (M, 3) float64, the executed poses in ``map`` recorded so far, in order.
    next_goal_id : the lowest goal id never handed out.
    plan_in_flight : the goal whose plan the controller may still be driving (the previous
        life's goal in an active phase), or None.
    frame : the frame being worked on, or None (none perceived yet).
    """

    poses: NDArray[np.float64] = field(default_factory=lambda: np.empty((0, 3)))
    next_goal_id: int = 0
    plan_in_flight: int | None = None
    frame: FrameRecord | None = None

    def __post_init__(self) -> None:
        self.poses.flags.writeable = False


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
        The inspection rule (DESIGN.md, :func:`bridgenav.progress.inspected_spans`):
        every centreline point farther than ``end_margin_m`` from a free end within
        ``tolerance_m`` of the executed path.
    max_replans : int
        Re-plans of one frame after lost services; a needed service lost once more fails it.
    prior : PriorState, optional
        What earlier lives of this mission left: continue it (see the module docstring).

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
        prior: PriorState | None = None,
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
        # The record grows by doubling: appends are amortised O(1), never a copy per pose.
        self._rec = np.empty((0, 3))
        self._n_rec = 0
        self._restored: FrameRecord | None = None
        self._adopt: int | None = None
        self.spans: Spans | None = None
        if prior is not None:
            self._restore(prior)

    def _restore(self, prior: PriorState) -> None:
        if len(prior.poses):
            self._append_record(as_poses(prior.poses, name="prior poses"))
        self._next_goal = int(prior.next_goal_id)
        self._restored = prior.frame
        if prior.frame is not None:
            self.progress = InspectionProgress((), prior.frame.frame_index)
        if prior.plan_in_flight is not None:
            self._adopt = int(prior.plan_in_flight)
            self.phase = Phase.EXECUTING
            # The clock starts at the first tick: the constructor is given no time.
            self.message = (f"adopting plan {self._adopt} of the previous life: waiting for "
                            "the controller to finish or drop it")
            self._waiting_for = self.message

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

    @property
    def record(self) -> NDArray[np.float64]:
        """(M, 3) every executed pose of the mission, earlier lives first: the geometric
        record coverage is judged from."""
        view = self._rec[:self._n_rec]
        view.flags.writeable = False
        return view

    def _append_record(self, poses: NDArray[np.float64]) -> None:
        need = self._n_rec + len(poses)
        if need > len(self._rec):
            grown = np.empty((max(need, 2 * len(self._rec), 1024), 3))
            grown[:self._n_rec] = self._rec[:self._n_rec]
            self._rec = grown
        self._rec[self._n_rec:need] = poses
        self._n_rec = need

    @property
    def adopting(self) -> int | None:
        """The previous life's plan being adopted, or None."""
        return self._adopt

    @property
    def frame_record(self) -> FrameRecord | None:
        """The current frame as a restart needs it (None before its structure)."""
        f = self._frame
        if f is None or f.graph is None or f.structure_stamp_ns is None:
            return None
        return FrameRecord(f.goal.frame_index, f.structure_stamp_ns, f.graph, f.bar_ids)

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
        restored, self._restored = self._restored, None
        if restored is not None:
            return self._continue(now_s, p, restored, int(goal_stamp_ns))
        goal = GoalRequest(self._next_goal, self.progress.frames, p, self.end)
        self._next_goal += 1
        self._frame = _Frame(goal, int(goal_stamp_ns))
        self._enter(Phase.WAITING_FOR_FRAME, now_s, self.deadlines.frame_s,
                    f"goal {goal.goal_id}: waiting for the structure of a fresh frame")
        return goal

    def _continue(self, now_s: float, pose: NDArray[np.float64], frame: FrameRecord,
                  goal_stamp_ns: int) -> GoalRequest:
        """Continue a stored frame: plan on its structure what the record has not covered."""
        f = _Frame(GoalRequest(self._next_goal, frame.frame_index, pose, self.end),
                   goal_stamp_ns)
        self._frame = f
        self._take_structure(f, frame.structure_stamp_ns, frame.graph, frame.bar_ids)
        self._update_coverage()
        done = tuple(b.bar_id for b in f.bars if b.inspected)
        f.goal = GoalRequest(self._next_goal, frame.frame_index, pose, self.end, done,
                             request_frame=False,
                             structure_stamp_ns=frame.structure_stamp_ns)
        self._next_goal += 1
        gid = f.goal.goal_id
        if len(done) == len(f.bar_ids):
            self._finish(f"goal {gid}: done, all {len(f.bars)} bars of frame "
                         f"{frame.frame_index} inspected before the restart")
        else:
            self._enter(Phase.PLANNING_ROUTE, now_s, self.deadlines.route_s,
                        f"goal {gid}: continuing frame {frame.frame_index} after a restart "
                        f"from the current pose, bars {list(done)} already inspected: "
                        "waiting for the route")
        return f.goal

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
        self._take_structure(f, stamp_ns, graph, bars)
        self._update_coverage()
        return self._enter(Phase.PLANNING_ROUTE, now_s, self.deadlines.route_s,
                           f"goal {f.goal.goal_id}: {len(bars)} bars perceived, "
                           "waiting for the route")

    @staticmethod
    def _take_structure(f: _Frame, stamp_ns: int, graph: StructureGraph,
                        bars: tuple[int, ...]) -> None:
        f.graph, f.bar_ids = graph, bars
        f.segments = segments_from_graph(graph)
        f.edge_bar = np.array([-1 if e.cluster is None else e.cluster for e in graph.edges],
                              dtype=np.int64)
        f.structure_stamp_ns = int(stamp_ns)
        f.bars = tuple(BarState(b, False, 0.0) for b in bars)

    def _adopted_sign(self, now_s: float, plan_id: int) -> bool:
        """A message of the plan being adopted: it is still in flight."""
        if self._adopt is None or plan_id != self._adopt:
            return False
        self._deadline_s = now_s + self.deadlines.adopt_s
        return False

    def _end_adoption(self, message: str) -> bool:
        self._adopt = None
        self.phase = Phase.IDLE
        self._deadline_s = math.inf
        self.message = message
        return True

    def on_route(self, now_s: float, plan_id: int, length_m: float,
                 structure_stamp_ns: int | None = None) -> bool:
        """The route of ``plan_id`` arrived, planned on the structure stamped
        ``structure_stamp_ns`` (when given, it must be the frame's)."""
        self._adopted_sign(now_s, plan_id)
        f = self._frame
        if self.phase is not Phase.PLANNING_ROUTE or f is None or plan_id != f.goal.goal_id:
            return False
        if structure_stamp_ns is not None and structure_stamp_ns != f.structure_stamp_ns:
            return self.fail(
                f"goal {plan_id}: the route was planned on the structure stamped "
                f"{structure_stamp_ns}, not on this frame's ({f.structure_stamp_ns}): the "
                "route planner no longer holds the frame")
        return self._enter(Phase.PLANNING_PATH, now_s, self.deadlines.path_s,
                           f"goal {plan_id}: route of {length_m:.2f} m, waiting for the path")

    def on_path(self, now_s: float, plan_id: int, length_m: float) -> bool:
        """The path of ``plan_id`` arrived: execution begins (the trajectory is awaited)."""
        self._adopted_sign(now_s, plan_id)
        f = self._frame
        if self.phase is not Phase.PLANNING_PATH or f is None or plan_id != f.goal.goal_id:
            return False
        return self._enter(Phase.EXECUTING, now_s, self.deadlines.trajectory_s,
                           f"goal {plan_id}: path of {length_m:.2f} m, waiting for the "
                           "trajectory")

    def on_trajectory(self, now_s: float, plan_id: int, duration_s: float) -> bool:
        """The controller's trajectory of ``plan_id``: sets the execution deadline."""
        self._adopted_sign(now_s, plan_id)
        f = self._frame
        if self.phase is not Phase.EXECUTING or f is None or plan_id != f.goal.goal_id:
            return False
        f.duration_s = float(duration_s)
        d = self.deadlines
        self._deadline_s = now_s + duration_s * d.execution_factor + d.execution_slack_s
        self.message = f"goal {plan_id}: executing a {duration_s:.1f} s trajectory"
        return True

    def on_pose(self, pose: ArrayLike) -> bool:
        """An executed pose: recorded (True) while executing, adopting and paused (the robot
        may still be moving when the controller's link is lost), unless it repeats the last
        one (within 1 mm and 0.01 rad: a robot standing still adds nothing to the record)."""
        if self.phase not in (Phase.EXECUTING, Phase.PAUSED):
            return False
        p = as_poses(pose, name="pose")[0].copy()
        if self._n_rec:
            last = self._rec[self._n_rec - 1]
            if math.hypot(*(p[:2] - last[:2])) < 1e-3 and abs(p[2] - last[2]) < 1e-2:
                return False
        self._append_record(p[None, :])
        if self._frame is not None:
            self._frame.poses.append(p)
        return True

    def on_progress(self, now_s: float, plan_id: int, state: str, message: str = "") -> bool:
        """The controller's progress: ``"done"`` ends the frame, ``"aborted"`` fails it.

        While adopting the previous life's plan, its ``"done"`` or ``"aborted"`` ends the
        adoption (IDLE: a frame may start) and ``"tracking"`` shows it still in flight.
        """
        if self._adopt is not None and plan_id == self._adopt:
            if state in ("done", "aborted"):
                return self._end_adoption(f"plan {plan_id} of the previous life {state}"
                                          + (f" ({message})" if message else ""))
            return self._adopted_sign(now_s, plan_id)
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
        if self._adopt is not None and error_type != "OffSteelError":
            return False  # no goal of this life is in flight: nothing to fail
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
                           request_frame=fresh,
                           structure_stamp_ns=None if fresh else f.structure_stamp_ns)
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
        if self._adopt is not None:
            if self._deadline_s == math.inf:
                self._deadline_s = now_s + self.deadlines.adopt_s
            elif now_s > self._deadline_s:
                return self._end_adoption(
                    f"plan {self._adopt} of the previous life: no sign of it for "
                    f"{self.deadlines.adopt_s:g} s, not in flight")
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
        cov = inspected_spans(f.segments, self.record, tolerance_m=self.tolerance_m,
                              end_margin_m=self.end_margin_m)
        self.spans = cov
        seg = f.segments.segments
        length = np.hypot(*(seg[:, 1] - seg[:, 0]).T)
        states = []
        for b in f.bar_ids:
            on = f.edge_bar == b
            w = length[on]
            frac = (float((cov.fraction[on] * w).sum() / w.sum()) if w.sum() > 0
                    else float(cov.fraction[on].min()))
            states.append(BarState(b, bool(cov.inspected[on].all()), frac))
        f.bars = tuple(states)
