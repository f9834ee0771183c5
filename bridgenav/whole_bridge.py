"""The whole-bridge mission: frame after frame until no frontier is left and every reachable
bar is inspected.

:class:`WholeBridge` is the state machine the ``mission`` service runs in bridge mode
(``MissionSettings.mode = "bridge"``), pure like :class:`bridgenav.executive.MissionExecutive`
(no transport, no clock of its own). One frame::

    WAITING_FOR_FRAME --map stamped after the robot stopped--> (bridge graph, progress,
        route to the next frame) --> PLANNING_ROUTE --route--> PLANNING_PATH --path-->
        EXECUTING --controller done--> WAITING_FOR_FRAME ... --nothing left--> DONE

Each map (``map/steel``, fused by the localiser from every frame the camera streams) is
perceived as one structure (:func:`bridgenav.pipeline.perceive_xy` on its steel cells, its
known area as the view) and grown into the bridge graph with stable ids
(:func:`bridgenav.bridge_graph.grow_bridge_graph`); progress comes from the executed poses
(:func:`bridgenav.bridge_graph.inspection_progress`), and the route to the next frame from
:func:`bridgenav.frontier.next_frame_route`. What the planners are asked for is a
:class:`BridgeGoal`: the route graph (the bridge graph split where progress ends, with the
start and the frontier's approach as vertices) to publish as a structure, and the goal's start
and end vertex and required edges on it. The path is planned over that structure's steel, the
known steel only: the robot never drives where no frame has looked.

A leg that fails near the frontier comes back as a path that stops short
(``PathMsg.stops_short``: the path planner drove it as far as it got,
:func:`bridgenav.frontier.stop_short`): it is driven, and the next frame is planned from where
it stopped, not counted as a look at the frontier. Any other leg with no footprint-safe path
(``NoPathError``, ``TurnImpossibleError`` from the path planner) excludes the cluster it heads
into for this frame, with the planner's message as the reason, and the frame is re-planned
on the same map (at most ``max_replans`` times). A map
that contradicts the bridge graph (a cluster where the map now sees no steel) is reported by
:attr:`WholeBridge.contradictions`, for the service to publish as an event.

A service the plan in flight needs that loses its liveliness token (a process killed, a hub
restarted) voids the plan: the mission is PAUSED until every lost service is back (at most
``Deadlines.services_back_s``), then re-plans the frame from the next map. Progress is
geometric, so nothing driven before the pause is lost.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from bridgenav.bridge_graph import BridgeGraph, Progress, grow_bridge_graph, inspection_progress
from bridgenav.coverage import TOLERANCE_M
from bridgenav.errors import InvalidInputError, MapContradictionError, SegmentationError
from bridgenav.executive import Deadlines, Phase, Stages
from bridgenav.frontier import FrontierPolicy, NextRoute, Unreachable, next_frame_route
from bridgenav.pipeline import perceive_xy
from bridgenav.robot import RobotModel, as_poses
from bridgenav.structure_graph import StructureGraph

__all__ = ["BarReport", "BridgeGoal", "MapContradictionError", "WholeBridge"]


@dataclass(frozen=True, slots=True)
class BridgeGoal:
    """What to publish for one route to the next frame.

    Attributes
    ----------
    goal_id : the goal's id (the route's and path's ``plan_id``).
    frame_index : frames planned so far in this mission.
    graph : the route graph (``map``); edge ``cluster`` = stable cluster id.
    polygons : stable cluster id -> (K, 2) outline in ``map`` (the known steel; the one the
        robot stands on includes its feet).
    kinds : stable cluster id -> ``"bar"`` or ``"junction"``.
    start, end : vertex ids of the walk's ends (``end``: the frontier's approach, or where
        covering the rest is shortest when no frontier is left).
    required : edge ids of ``graph`` to travel.
    start_pose : (3,) the robot's pose the goal was planned from.
    face_xy : where the frontier meets the unknown: the path should end facing it (None
        when no frontier is left).
    """

    goal_id: int
    frame_index: int
    graph: StructureGraph
    polygons: dict[int, NDArray[np.float64]]
    kinds: dict[int, str]
    start: int
    end: int
    required: tuple[int, ...]
    start_pose: NDArray[np.float64]
    face_xy: tuple[float, float] | None = None


@dataclass(frozen=True, slots=True)
class BarReport:
    """One bar's progress for ``mission/status``: stable id, inspected, fraction."""

    bar_id: int
    inspected: bool
    fraction: float


@dataclass(slots=True)
class _Plan:
    bridge: BridgeGraph
    progress: Progress
    route: NextRoute
    goal: BridgeGoal | None = None


@dataclass(slots=True)
class WholeBridge:
    """The whole-bridge mission's state machine (module docstring).

    Parameters
    ----------
    deadlines : Deadlines
        ``frame_s`` bounds the wait for a map after the robot stopped; the others as in
        :class:`bridgenav.executive.MissionExecutive`.
    policy : frontier policy (:mod:`bridgenav.frontier`).
    robot : feet and limits.
    margin_m : the path planner's margin (frontier approaches keep it).
    tolerance_m : the inspection tolerance the mission plans with (tighter than the rule's
        0.1 m by what perception may be off).
    max_replans : re-plans of one frame after legs with no safe path.
    max_idle_frames : frames in a row with nothing reachable (after this frame's
        exclusions) looked at again before the mission fails (or, when only junction
        stretches are left, ends with every bar inspected and the junctions reported).
    max_stalled_frames : frames in a row planned from a map that changed nothing since the
        last frame (no bar inspected further, no cluster or frontier new or gone) before the
        mission fails: a route to a part it cannot cover would otherwise repeat forever.
    settle_s : after a route ends, the next frame is planned from a map stamped at least this
        much later, so it holds a frame the camera took from where the robot stopped (the
        camera streams; the localiser publishes the map when frames changed it, and again
        unchanged every ``map_refresh_s``).
    next_id : the first stable cluster id (the store's counter).
    stages : which process serves each stage (what a lost process means for the plan).
    """

    deadlines: Deadlines = field(default_factory=Deadlines)
    policy: FrontierPolicy = "cheapest"
    robot: RobotModel = field(default_factory=RobotModel)
    margin_m: float = 0.03
    tolerance_m: float = 0.08
    max_replans: int = 8
    settle_s: float = 1.5
    max_idle_frames: int = 3
    max_stalled_frames: int = 8
    stages: Stages = field(default_factory=Stages)
    next_id: int = 0
    next_goal: int = 0
    phase: Phase = Phase.IDLE
    message: str = "idle"
    frames: int = 0
    bridge: BridgeGraph | None = None
    progress: Progress | None = None
    unreachable: tuple[Unreachable, ...] = ()
    contradictions: tuple[int, ...] = ()
    _poses: list[NDArray[np.float64]] = field(default_factory=list)
    # where frames were taken at the end of a route (and the first): the looks that can
    # make a frontier stale; re-plans from where the robot stopped are not looks
    _looked: list[NDArray[np.float64]] = field(default_factory=list)
    _arrived: bool = True
    _since_ns: int = 0
    _deadline_s: float = math.inf
    _plan: _Plan | None = None
    _excluded: dict[int, str] = field(default_factory=dict)
    _replans: int = 0
    _idle: int = 0
    _refused: int = 0
    _stalled: int = 0
    _last_state: tuple[object, ...] = ()
    _stamp_ns: int = 0
    _lost: set[str] = field(default_factory=set)
    _short: bool = False

    # -- inputs ------------------------------------------------------------------------
    def start(self, now_s: float, *, stamp_ns: int) -> None:
        """Begin: wait for a map stamped at or after ``stamp_ns``."""
        if self.phase is not Phase.IDLE:
            raise InvalidInputError(f"cannot start while {self.phase.value}")
        self._wait_for_frame(now_s, stamp_ns, "waiting for the first map")

    def on_pose(self, pose: ArrayLike) -> None:
        """An executed pose (``map``), recorded in every phase: the record of progress."""
        self._poses.append(as_poses(pose, name="pose")[0].copy())

    @property
    def executed(self) -> NDArray[np.float64]:
        """(N, 3) executed poses so far."""
        return np.array(self._poses).reshape(-1, 3)

    def on_map(self, now_s: float, stamp_ns: int, steel_xy: ArrayLike, known: shapely.Geometry,
               pose: ArrayLike, *, steel: shapely.Geometry | None = None) -> BridgeGoal | None:
        """A map: when waiting for one stamped at or after the robot stopped, plan the next
        frame from ``pose``. Returns the goal to publish (None: ignored, or the mission ended;
        see :attr:`phase`). ``steel`` is the map's steel outline, which the clusters are
        clipped to (:func:`~bridgenav.bridge_graph.grow_bridge_graph`)."""
        if self.phase is not Phase.WAITING_FOR_FRAME or stamp_ns < self._since_ns:
            return None
        pts = np.asarray(steel_xy, dtype=np.float64).reshape(-1, 2)
        try:
            perceived = perceive_xy(pts, view=known)
        except SegmentationError as err:
            self._fail(f"frame {self.frames}: the map's steel cannot be perceived: {err}")
            return None
        bridge = grow_bridge_graph(perceived, known, previous=self.bridge, next_id=self.next_id,
                                   steel=steel)
        self.contradictions = bridge.vanished
        self.bridge, self.next_id = bridge, bridge.next_id
        if self._arrived:
            self._looked.append(as_poses(pose, name="pose")[0].copy())
            self._arrived = False
        self._excluded, self._replans, self._stamp_ns = {}, 0, int(stamp_ns)
        self.frames += 1
        goal = self._replan(now_s, pose)
        state = self._state()
        self._stalled = self._stalled + 1 if state == self._last_state else 0
        self._last_state = state
        # frames looked at again have a budget of their own (max_idle_frames)
        if goal is not None and self._idle == 0 and self._stalled >= self.max_stalled_frames:
            self._fail(f"{self._line()}: {self._stalled} frames in a row changed nothing (no "
                       "bar inspected further, the known steel the same)")
            return None
        return goal

    def _state(self) -> tuple[object, ...]:
        """What a frame can change: the clusters, the frontiers, what is inspected (1 cm)."""
        assert self.bridge is not None and self.progress is not None
        done = tuple((c.cluster_id, round(sum(b - a for a, b in c.inspected_m), 2))
                     for c in self.progress.clusters)
        return (tuple(sorted(c.id for c in self.bridge.clusters)), self.bridge.frontiers, done)

    def on_route(self, now_s: float, plan_id: int) -> bool:
        """The route of ``plan_id`` arrived."""
        if self.phase is not Phase.PLANNING_ROUTE or not self._current(plan_id):
            return False
        return self._enter(Phase.PLANNING_PATH, now_s, self.deadlines.path_s,
                           f"{self._line()}: route planned, waiting for the path")

    def on_path(self, now_s: float, plan_id: int, stops_short: str = "") -> bool:
        """The path of ``plan_id`` arrived. A path that ``stops_short`` of the route's end
        (the reason) is driven, and the frame after it is planned from where it stopped, as
        after an aborted route: it is not a look at the frontier."""
        if self.phase is not Phase.PLANNING_PATH or not self._current(plan_id):
            return False
        self._short = bool(stops_short)
        what = (f"path stops short ({stops_short[:200]})" if stops_short else "path planned")
        return self._enter(Phase.EXECUTING, now_s, self.deadlines.trajectory_s,
                           f"{self._line()}: {what}, waiting for the trajectory")

    def on_trajectory(self, now_s: float, plan_id: int, duration_s: float) -> bool:
        """The controller's trajectory of ``plan_id``: sets the execution deadline."""
        if self.phase is not Phase.EXECUTING or not self._current(plan_id):
            return False
        d = self.deadlines
        self._deadline_s = now_s + duration_s * d.execution_factor + d.execution_slack_s
        self.message = f"{self._line()}: executing a {duration_s:.1f} s trajectory"
        return True

    def on_progress(self, now_s: float, plan_id: int, state: str, *, stamp_ns: int,
                    message: str = "") -> bool:
        """The controller's progress: ``done`` (or ``aborted``) ends the route; the next map
        stamped ``settle_s`` after ``stamp_ns`` plans the next frame (an aborted route is
        re-planned from where the robot stopped, progress kept)."""
        if self.phase is not Phase.EXECUTING or not self._current(plan_id):
            return False
        if state not in ("done", "aborted"):
            return False
        if state != "done":
            why = f"route aborted ({message})"
        else:
            why = "stopped short of the route's end" if self._short else "route done"
        self._idle = self._refused = 0
        self._arrived = state == "done" and not self._short
        self._wait_for_frame(now_s, stamp_ns + round(self.settle_s * 1e9),
                             f"{self._line()}: {why}, waiting for the map")
        return True

    def on_error(self, now_s: float, service: str, error_type: str, message: str,
                 pose: ArrayLike | None) -> BridgeGoal | None:
        """A typed error event. The feet off the steel fail the mission; a path planner's
        ``NoPathError`` / ``TurnImpossibleError`` on the current goal excludes the cluster the
        failed leg heads into and re-plans the frame (the goal returned, to publish); the
        controller's refusal of the current path (``UnsafePathError``: the map it checks
        against moved on since the path was planned) re-plans from the next map, at most
        ``max_replans`` times in a row."""
        if self.phase in (Phase.IDLE, Phase.DONE, Phase.FAILED, Phase.STOPPED):
            return None
        if error_type == "OffSteelError":
            self._fail(f"{service} reported {error_type}: {message}")
            return None
        plan = self._plan
        if (service == "motion_controller" and error_type == "UnsafePathError"
                and self.phase is Phase.EXECUTING and self.goal_id is not None
                and message.startswith(f"plan {self.goal_id} refused")):
            if self._refused >= self.max_replans:
                self._fail(f"{self._line()}: the controller refused {self._refused + 1} paths "
                           f"in a row: {message}")
                return None
            self._refused += 1
            self._wait_for_frame(now_s, self._stamp_ns + 1,
                                 f"{self._line()}: path refused by the controller ({message}); "
                                 "re-planning from the next map")
            return None
        if (service != "path_planner" or self.phase is not Phase.PLANNING_PATH
                or error_type not in ("NoPathError", "TurnImpossibleError") or plan is None
                or plan.goal is None or pose is None):
            return None
        self._excluded[_blamed(plan, message)] = f"{error_type}: {message}"
        if self._replans >= self.max_replans and self._idle < self.max_idle_frames:
            # the map the legs failed on is refined by the frames the camera goes on
            # taking (measured on the grid: a junction's corridor that no leg found on
            # one map was planned on the map of a minute later), so look again first
            self._idle += 1
            self._wait_for_frame(now_s, self._stamp_ns + 1,
                                 f"{self._line()}: no safe path after {self._replans} "
                                 f"re-plans ({message}); looking again ({self._idle} of "
                                 f"{self.max_idle_frames})")
            return None
        if self._replans >= self.max_replans:
            self._fail(f"{self._line()}: no safe path after {self._replans} re-plans: {message}")
            return None
        self._replans += 1
        return self._replan(now_s, pose)

    def on_service_lost(self, now_s: float, name: str) -> bool:
        """The liveliness token of service ``name`` is gone. When the plan in flight needs it
        (the robot, the phase's stage and the later ones: :meth:`Stages.needed`), the plan is
        void and the mission pauses until every lost stage service is back. Other processes
        (a recorder, a viewer) are not waited for. True when the phase changed."""
        if name not in self.stages.all:
            return False
        self._lost.add(name)
        if self.phase is Phase.PAUSED or name not in self.stages.needed(self.phase):
            return False
        return self._enter(Phase.PAUSED, now_s, self.deadlines.services_back_s,
                           f"{self._line()}: {name} lost (liveliness token gone); paused "
                           "until it is back")

    def on_service_back(self, now_s: float, name: str, *, stamp_ns: int) -> bool:
        """The token of ``name`` is back (``stamp_ns``: now). When no stage service is lost,
        a paused mission re-plans its frame from a map stamped ``settle_s`` after now. True
        when the phase changed."""
        self._lost.discard(name)
        if self.phase is not Phase.PAUSED or self._lost:
            return False
        self._wait_for_frame(now_s, stamp_ns + round(self.settle_s * 1e9),
                             f"{self._line()}: {name} back, every service live; re-planning "
                             "from the next map")
        return True

    def tick(self, now_s: float) -> bool:
        """Check the deadline: True when the phase changed."""
        if self.phase in (Phase.IDLE, Phase.DONE, Phase.FAILED, Phase.STOPPED):
            return False
        if now_s <= self._deadline_s:
            return False
        waited = {Phase.WAITING_FOR_FRAME: "no map", Phase.PLANNING_ROUTE: "no route",
                  Phase.PLANNING_PATH: "no path", Phase.EXECUTING: "execution not finished",
                  Phase.PAUSED: f"{', '.join(sorted(self._lost))} not back"}
        self._fail(f"{self._line()}: {waited.get(self.phase, 'timeout')} before the deadline")
        return True

    def stop(self, reason: str = "stopped") -> None:
        """End as STOPPED (the service is shutting down)."""
        if self.phase not in (Phase.DONE, Phase.FAILED):
            self.phase, self.message = Phase.STOPPED, reason

    # -- reports -----------------------------------------------------------------------
    @property
    def goal_id(self) -> int | None:
        plan = self._plan
        return None if plan is None or plan.goal is None else plan.goal.goal_id

    @property
    def bars(self) -> tuple[BarReport, ...]:
        """Every known bar's progress, by stable id."""
        p = self.progress
        if p is None:
            return ()
        return tuple(BarReport(b.cluster_id, b.inspected, b.fraction) for b in p.clusters
                     if b.kind == "bar")

    @property
    def fraction(self) -> float:
        """Bars inspected / bars known (0 before the first map)."""
        p = self.progress
        return 0.0 if p is None or not p.bars_known else p.bars_inspected / p.bars_known

    # -- internals ---------------------------------------------------------------------
    def _line(self) -> str:
        p, b = self.progress, self.bridge
        if p is None or b is None:
            return f"frame {self.frames}"
        return (f"frame {self.frames}: {p.bars_inspected}/{p.bars_known} bars inspected, "
                f"{len(b.frontiers)} frontiers left")

    def _by_the_rule(self, bridge: BridgeGraph, progress: Progress, told: set[int]
                     ) -> Progress:
        """``progress`` with each bar left uninspected only in parts too short to route to
        (not in ``told``, the unreachable ones) judged by the inspection rule's own
        tolerance (:data:`bridgenav.coverage.TOLERANCE_M`, 0.1 m) instead of the tighter one
        the mission plans with: no route can take the robot closer. The report still judges
        the true bars by the rule. O(poses + bars)."""
        short = {b.cluster_id for b in progress.clusters
                 if b.kind == "bar" and not b.inspected and b.cluster_id not in told}
        if not short:
            return progress
        rule = inspection_progress(bridge, self.executed[:, :2], tolerance_m=TOLERANCE_M)
        passed = {b.cluster_id: b for b in rule.clusters if b.cluster_id in short and b.inspected}
        return replace(progress, clusters=tuple(passed.get(b.cluster_id, b)
                                                for b in progress.clusters))

    def _current(self, plan_id: int) -> bool:
        return self.goal_id == plan_id

    def _enter(self, phase: Phase, now_s: float, wait_s: float, message: str) -> bool:
        self.phase, self.message, self._deadline_s = phase, message, now_s + wait_s
        return True

    def _fail(self, message: str) -> None:
        self.phase, self.message, self._deadline_s = Phase.FAILED, message, math.inf

    def _wait_for_frame(self, now_s: float, stamp_ns: int, message: str) -> None:
        self._since_ns = int(stamp_ns)
        self._enter(Phase.WAITING_FOR_FRAME, now_s, self.deadlines.frame_s, message)

    def _replan(self, now_s: float, pose: ArrayLike) -> BridgeGoal | None:
        bridge = self.bridge
        assert bridge is not None
        p = as_poses(pose, name="pose")[0]
        progress = inspection_progress(bridge, self.executed[:, :2],
                                       tolerance_m=self.tolerance_m)
        route = next_frame_route(bridge, progress, p, policy=self.policy,
                                 excluded=self._excluded, robot=self.robot,
                                 margin_m=self.margin_m, looked_from=self._looked)
        self.progress, self.unreachable = progress, route.unreachable
        plan = _Plan(bridge, progress, route)
        self._plan = plan
        if route.route is None:
            # a bar left uninspected only in parts shorter than the progress's least piece
            # (which it does not route to) is judged by the rule's tolerance, and if it fails
            # that too, reported: never skipped silently
            told = {u.cluster_id for u in route.unreachable}
            progress = self.progress = self._by_the_rule(bridge, progress, told)
            self.unreachable = route.unreachable + tuple(
                Unreachable(b.cluster_id, f"{100 * (1 - b.fraction):.1f} % of it uninspected, "
                            "in parts too short to route to")
                for b in progress.clusters
                if b.kind == "bar" and not b.inspected and b.cluster_id not in told)
            left = "; ".join(f"cluster {u.cluster_id}: {u.reason}" for u in self.unreachable)
            # a frontier frames taken at it did not see past, on a bar inspected up to it,
            # is reported, and leaves nothing a route could inspect
            done = {b.cluster_id for b in progress.clusters if b.inspected}
            kinds = {c.id: c.kind for c in bridge.clusters}
            bars_left = [u for u in self.unreachable if kinds.get(u.cluster_id) != "junction"
                         and not (u.stale and u.cluster_id in done)]
            # a junction's stretch is where its bars meet: the inspection rule judges a bar up
            # to there, so a junction a leg found no way into is tried on the next maps too (a
            # truss run ended with a search that ran out of time at its corner, and three true
            # bars short of the rule there)
            junctions_left = [u for u in self.unreachable if kinds.get(u.cluster_id) == "junction"
                              and u.cluster_id in self._excluded]
            if (bars_left or junctions_left or progress.bars_inspected < progress.bars_known) \
                    and self._idle < self.max_idle_frames:
                # what failed this frame may not fail the next (the map is refined frame by
                # frame): look again from here before giving up
                self._idle += 1
                self._wait_for_frame(now_s, self._stamp_ns + round(self.settle_s * 1e9),
                                     f"{self._line()}: nothing reachable now ({left}); "
                                     f"looking again ({self._idle} of {self.max_idle_frames})")
            elif bars_left or progress.bars_inspected < progress.bars_known:
                self._fail(f"{self._line()}: nothing reachable is left; unreachable: {left}")
            else:
                # every bar is inspected: a junction's last stretch the robot cannot turn
                # into, or a frontier frames did not see past, is reported, and does not
                # fail the bars' inspection
                self.phase, self._deadline_s = Phase.DONE, math.inf
                self.message = (f"{self._line()}: every known bar inspected; not reached: "
                                f"{left}" if left
                                else f"{self._line()}: complete, every known bar inspected")
            return None
        assert route.start is not None
        polygons = {c.id: np.asarray(c.polygon.exterior.coords)[:-1] for c in bridge.clusters}
        standing = _standing(bridge, self.robot, p, self.margin_m)
        if standing is not None:
            polygons[standing[0]] = standing[1]
        plan.goal = BridgeGoal(
            self.next_goal, self.frames - 1, route.graph, polygons,
            {c.id: c.kind for c in bridge.clusters}, route.start, route.route.end,
            route.required, p.copy(), route.look_at_xy)
        self.next_goal += 1
        where = ("the frontier" if route.frontier is not None else "the last bars")
        self._enter(Phase.PLANNING_ROUTE, now_s, self.deadlines.route_s,
                    f"{self._line()}: goal {plan.goal.goal_id} to {where}, "
                    f"{route.route.length_m:.1f} m, waiting for the route")
        return plan.goal


def _standing(bridge: BridgeGraph, robot: RobotModel, pose: NDArray[np.float64],
              margin_m: float) -> tuple[int, NDArray[np.float64]] | None:
    """The cluster the robot stands on, its outline grown by the feet: the steel under the
    feet is known steel (the magnets hold on it), though the map's outline may pass a cell
    inside them."""
    feet = robot.footprint(pose).buffer(margin_m + 0.005, join_style="mitre")
    best = max(bridge.clusters, key=lambda c: c.polygon.intersection(feet).area, default=None)
    if best is None or best.polygon.intersection(feet).area <= 0:
        return None
    grown = shapely.union(best.polygon, feet)
    if not isinstance(grown, shapely.Polygon):
        return None
    return best.id, np.asarray(shapely.Polygon(grown.exterior).exterior.coords)[:-1]


def _blamed(plan: _Plan, message: str) -> int:
    """The cluster a failed leg heads into: the route edge nearest the leg's waypoint, named
    in the planner's message ``"... -> (x, y))"`` (the last edge of the route without one)."""
    goal = plan.goal
    assert goal is not None
    g = goal.graph
    route = plan.route.route
    assert route is not None
    walked = set(route.edge_walk)
    edges = [e for e in g.edges if e.id in walked and e.cluster is not None]
    found = re.findall(r"-> \((-?[\d.]+), (-?[\d.]+)\)\)", message)
    if not found or not edges:
        last = g.edges[[e.id for e in g.edges].index(route.edge_walk[-1])]
        return int(last.cluster if last.cluster is not None else -1)
    p = np.array([float(found[0][0]), float(found[0][1])])

    def gap(u: int, v: int) -> float:
        a = np.array([g.vertex(u).x_m, g.vertex(u).y_m])
        b = np.array([g.vertex(v).x_m, g.vertex(v).y_m])
        ab = b - a
        t = float(np.clip((p - a) @ ab / max(float(ab @ ab), 1e-18), 0.0, 1.0))
        return float(np.hypot(*(a + t * ab - p)))

    best = min(edges, key=lambda e: gap(e.u, e.v))
    assert best.cluster is not None
    return int(best.cluster)
