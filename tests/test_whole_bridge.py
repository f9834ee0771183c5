"""Tests for bridgenav.whole_bridge: the whole-bridge mission's state machine (pure)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import shapely

from bridgenav.bridge_graph import inspection_progress
from bridgenav.errors import InvalidInputError
from bridgenav.executive import Deadlines, Phase
from bridgenav.frontier import STALE_LOOKS
from bridgenav.sim.mission import steel_cells
from bridgenav.sim.structures import make_structure
from bridgenav.steel_map import SteelMap
from bridgenav.whole_bridge import WholeBridge

I_SHAPE = make_structure("I", seed=1)
START = np.array([1.06, -0.45, -np.pi / 2])


def _map(window: shapely.Polygon) -> tuple[np.ndarray, shapely.Geometry]:
    """The steel cells and known area of an ideal map of the I seen through ``window``."""
    m = SteelMap()
    seen = shapely.intersection(I_SHAPE.steel, window)
    x0, y0, x1, y1 = seen.bounds
    xx, yy = np.meshgrid(np.arange(np.floor(x0 / 0.02), np.ceil(x1 / 0.02)) * 0.02 + 0.01,
                         np.arange(np.floor(y0 / 0.02), np.ceil(y1 / 0.02)) * 0.02 + 0.01)
    pts = np.column_stack([xx.ravel(), yy.ravel()])
    m.fuse(pts[shapely.contains_xy(seen, pts[:, 0], pts[:, 1])],
           np.asarray(window.exterior.coords)[:-1])
    return steel_cells(m), m.known_geometry()


HALF = shapely.box(-1.0, -2.0, 2.0, 0.4)  # the I up to just past its web: frontiers above
WHOLE = shapely.box(-1.0, -2.0, 2.0, 2.0)


def _drive(wb: WholeBridge, goal, t_s: float,  # type: ignore[no-untyped-def]
           stops_short: str = "") -> np.ndarray:
    """The goal's route and path arrive at ``t_s``, and the robot drives its walk ideally
    (a pose every 1 cm); the last pose."""
    wb.on_route(t_s, goal.goal_id)
    wb.on_path(t_s, goal.goal_id, stops_short)
    for p in _along(goal.graph, wb._plan.route.route.walk):
        wb.on_pose(p)
    return wb.executed[-1]


def _along(graph, walk) -> np.ndarray:
    """Poses every 1 cm along a walk's vertices (an ideal execution of its route)."""
    xy = np.array([[graph.vertex(v).x_m, graph.vertex(v).y_m] for v in walk])
    pts = [xy[0][None]]
    for a, b in itertools.pairwise(xy):
        n = max(2, int(np.hypot(*(b - a)) / 0.01) + 1)
        pts.append(a + np.linspace(0.0, 1.0, n)[1:, None] * (b - a))
    p = np.vstack(pts)
    return np.column_stack([p, np.zeros(len(p))])


class TestOneFrameAfterAnother:
    def test_frames_until_nothing_is_left(self) -> None:
        wb = WholeBridge()
        wb.on_pose(START)
        wb.start(0.0, stamp_ns=100)
        assert wb.phase is Phase.WAITING_FOR_FRAME
        steel, known = _map(HALF)
        assert wb.on_map(1.0, 50, steel, known, START) is None  # older than the start: ignored
        goal = wb.on_map(1.0, 150, steel, known, START)
        assert goal is not None and wb.phase is Phase.PLANNING_ROUTE
        assert goal.graph.vertex(goal.end).kind == "frontier"
        assert {e.id for e in goal.graph.edges} >= set(goal.required)
        assert {e.cluster for e in goal.graph.edges} <= set(goal.polygons)
        assert "frontiers left" in wb.message and wb.bridge is not None
        first_ids = set(wb.bridge.bar_ids)
        # the route, path and trajectory of that goal, then the robot drives it
        assert not wb.on_route(2.0, goal.goal_id + 1)  # another goal's route: ignored
        assert wb.on_route(2.0, goal.goal_id) and wb.phase is Phase.PLANNING_PATH
        assert wb.on_path(3.0, goal.goal_id) and wb.phase is Phase.EXECUTING
        assert wb.on_trajectory(3.0, goal.goal_id, 60.0)
        route = wb._plan.route.route  # the walk the route planner finds is this one
        for p in _along(goal.graph, route.walk):
            wb.on_pose(p)
        assert wb.on_progress(60.0, goal.goal_id, "done", stamp_ns=1_000)
        assert wb.phase is Phase.WAITING_FOR_FRAME
        steel, known = _map(WHOLE)
        end = wb.executed[-1]
        # a map from before the camera's frame at the stop is not taken
        assert wb.on_map(60.5, 1_000 + int(1.0e9), steel, known, end) is None
        # the next map shows the whole I: plan again until nothing is left
        for k in range(6):
            stamp = (k + 1) * int(10e9)
            nxt = wb.on_map(61.0 + k, stamp, steel, known, end)
            if nxt is None:
                break
            assert nxt.goal_id > goal.goal_id
            wb.on_route(62.0 + k, nxt.goal_id)
            wb.on_path(62.0 + k, nxt.goal_id)
            for p in _along(nxt.graph, wb._plan.route.route.walk):
                wb.on_pose(p)
            end = wb.executed[-1]
            wb.on_progress(63.0 + k, nxt.goal_id, "done", stamp_ns=stamp)
        assert wb.phase is Phase.DONE, wb.message
        assert wb.fraction == 1.0 and all(b.inspected for b in wb.bars)
        assert len(wb.bars) == 5  # the I's five bar pieces, each once
        assert first_ids & set(wb.bridge.bar_ids), "bars seen in the first map keep their ids"

    @staticmethod
    def _short_of_an_end(rule_passes: bool) -> WholeBridge:
        """A mission whose record stops a few cm short of a bar's inspectable end: a part
        shorter than the least piece the progress routes to, which the rule's own tolerance
        (0.1 m) covers or not (``rule_passes``); the next map is then planned."""
        wb = WholeBridge(max_idle_frames=0)
        wb.on_pose(START)
        wb.start(0.0, stamp_ns=0)
        steel, known = _map(WHOLE)
        goal = wb.on_map(1.0, 1, steel, known, START)
        wb.on_route(2.0, goal.goal_id)
        wb.on_path(2.0, goal.goal_id)
        poses = _along(goal.graph, wb._plan.route.route.walk)

        def leaves_a_short_part(keep: np.ndarray) -> bool:
            p = inspection_progress(wb.bridge, poses[keep][:, :2], tolerance_m=wb.tolerance_m)
            rule = inspection_progress(wb.bridge, poses[keep][:, :2], tolerance_m=0.1)
            return (not p.required_edges and p.bars_inspected < p.bars_known
                    and (rule.bars_inspected == rule.bars_known) == rule_passes)

        ends = [v for v in goal.graph.vertices if v.kind == "end"]
        cut = next(keep for v in ends for r in np.arange(0.36, 0.45, 0.005)
                   if leaves_a_short_part(keep := np.hypot(poses[:, 0] - v.x_m,
                                                           poses[:, 1] - v.y_m) > r))
        for q in poses[cut]:
            wb.on_pose(q)
        wb.on_progress(3.0, goal.goal_id, "done", stamp_ns=2)
        assert wb.on_map(9.0, int(10e9), steel, known, wb.executed[-1]) is None
        return wb

    def test_a_short_part_the_rule_covers_is_inspected(self) -> None:
        wb = self._short_of_an_end(rule_passes=True)
        assert wb.phase is Phase.DONE, wb.message
        assert all(b.inspected for b in wb.bars) and wb.unreachable == ()

    def test_a_short_part_the_rule_does_not_cover_is_reported(self) -> None:
        wb = self._short_of_an_end(rule_passes=False)
        short = [u for u in wb.unreachable if "too short to route to" in u.reason]
        assert len(short) == 1 and wb.phase is Phase.FAILED
        assert f"cluster {short[0].cluster_id}:" in wb.message

    def test_frontiers_no_frame_sees_past_leave_the_inspected_bars_done(self) -> None:
        """The map never grows past the I's cut web (each frame shows the same): once frames
        were taken at both frontiers, the mission is done, with every known bar inspected
        and the two frontiers reported, instead of failing when the frames stop changing."""
        wb = WholeBridge()
        wb.on_pose(START)
        wb.start(0.0, stamp_ns=0)
        steel, known = _map(HALF)
        end = START
        for k in range(wb.max_stalled_frames):
            stamp = 1 + k * int(10e9)
            goal = wb.on_map(1.0 + k, stamp, steel, known, end)
            if goal is None:
                break
            end = _drive(wb, goal, 2.0 + k)
            wb.on_progress(3.0 + k, goal.goal_id, "done", stamp_ns=stamp + 1)
        assert wb.phase is Phase.DONE, wb.message
        assert all(b.inspected for b in wb.bars)
        assert len(wb.unreachable) == 2
        assert all("did not see past it" in u.reason for u in wb.unreachable)
        assert "not reached: cluster" in wb.message

    def test_frames_after_paths_that_stop_short_are_not_looks_at_a_frontier(self) -> None:
        """As the test above, but every path stops short of its route's end (the planner
        drove as far as it got near the frontier): the frames after them do not make the
        frontiers stale, and the mission goes on planning to them instead of ending."""
        wb = WholeBridge()
        wb.on_pose(START)
        wb.start(0.0, stamp_ns=0)
        steel, known = _map(HALF)
        end = START
        for k in range(2 * STALE_LOOKS):
            stamp = 1 + k * int(10e9)
            goal = wb.on_map(1.0 + k, stamp, steel, known, end)
            assert goal is not None, wb.message
            assert goal.graph.vertex(goal.end).kind == "frontier"
            end = _drive(wb, goal, 2.0 + k, stops_short="leg 1: no footprint-safe path")
            assert "path stops short (leg 1: no footprint-safe path)" in wb.message
            wb.on_progress(3.0 + k, goal.goal_id, "done", stamp_ns=stamp + 1)
            assert "stopped short of the route's end" in wb.message
        assert wb.phase is Phase.WAITING_FOR_FRAME and wb.unreachable == (), wb.message

    def test_replans_from_where_the_robot_stopped_are_not_looks_at_a_frontier(self) -> None:
        """Only a frame at a route's end is a look: paths refused again and again while the
        robot stands at the frontier's approach do not make the frontier stale."""
        wb = WholeBridge(max_replans=2 * STALE_LOOKS)
        wb.on_pose(START)
        wb.start(0.0, stamp_ns=0)
        steel, known = _map(HALF)
        goal = wb.on_map(1.0, 1, steel, known, START)
        end = _drive(wb, goal, 2.0)
        wb.on_progress(3.0, goal.goal_id, "done", stamp_ns=2)
        for k in range(STALE_LOOKS + 1):
            again = wb.on_map(4.0 + k, (k + 1) * int(10e9), steel, known, end)
            assert again is not None, wb.message
            assert again.graph.vertex(again.end).kind == "frontier"
            wb.on_route(4.1 + k, again.goal_id)
            wb.on_path(4.2 + k, again.goal_id)
            wb.on_error(4.3 + k, "motion_controller", "UnsafePathError",
                        f"plan {again.goal_id} refused: 1 of 9 densified poses off", end)
        assert wb.unreachable == () and wb.phase is Phase.WAITING_FOR_FRAME, wb.message

    def test_a_junction_no_leg_gets_into_is_tried_on_the_next_maps_before_the_end(
            self) -> None:
        """Every bar is inspected up to the junction's border, and the leg into one
        junction's stretch finds no path: the next maps are looked at (each plans that
        stretch again) before the mission ends DONE with the junction reported. The looks
        have a budget of their own: that they change nothing does not fail the mission."""
        wb = WholeBridge(max_replans=1, max_stalled_frames=1)
        wb.on_pose(START)
        wb.start(0.0, stamp_ns=0)
        steel, known = _map(WHOLE)
        goal = wb.on_map(1.0, 1, steel, known, START)
        junction = next(c.id for c in wb.bridge.clusters if c.kind == "junction")
        centre = next(goal.graph.vertex(e.u) for e in wb.bridge.graph.edges
                      if e.cluster == junction)
        wb.on_route(2.0, goal.goal_id)
        wb.on_path(2.0, goal.goal_id)
        poses = _along(goal.graph, wb._plan.route.route.walk)
        for q in poses[np.hypot(poses[:, 0] - centre.x_m, poses[:, 1] - centre.y_m) > 0.25]:
            wb.on_pose(q)
        wb.on_progress(3.0, goal.goal_id, "done", stamp_ns=2)
        msg = (f"leg 1 (waypoint 1 -> 2: (0.000, 0.000) -> ({centre.x_m:.3f}, "
               f"{centre.y_m:.3f})): no footprint-safe path (999 RRT-Connect iterations in "
               "2.01 s)")
        for k in range(wb.max_idle_frames + 1):
            nxt = wb.on_map(4.0 + k, (k + 1) * int(10e9), steel, known, wb.executed[-1])
            assert nxt is not None, wb.message
            assert all(b.inspected for b in wb.bars)
            required = set(wb.progress.required_edges)
            assert {e.cluster for e in wb.progress.route_graph.edges if e.id in required} \
                == {junction}  # its stretch, planned again

            assert wb.on_route(4.1 + k, nxt.goal_id)
            assert wb.on_error(4.2 + k, "path_planner", "NoPathError", msg,
                               wb.executed[-1]) is None
            if k < wb.max_idle_frames:
                assert wb.phase is Phase.WAITING_FOR_FRAME, wb.message
                assert f"looking again ({k + 1} of {wb.max_idle_frames})" in wb.message
        assert wb.phase is Phase.DONE, wb.message
        assert f"not reached: cluster {junction}: NoPathError" in wb.message

    def test_frames_that_change_nothing_end_the_mission(self) -> None:
        wb = WholeBridge(max_stalled_frames=3)
        wb.on_pose(START)
        wb.start(0.0, stamp_ns=0)
        steel, known = _map(WHOLE)
        for k in range(3):  # the routes are "driven" without a pose: nothing changes
            goal = wb.on_map(1.0 + k, 1 + k * int(10e9), steel, known, START)
            assert goal is not None, wb.message
            wb.on_route(2.0 + k, goal.goal_id)
            wb.on_path(2.0 + k, goal.goal_id)
            wb.on_progress(3.0 + k, goal.goal_id, "done", stamp_ns=2 + k * int(10e9))
        assert wb.on_map(9.0, 1 + 3 * int(10e9), steel, known, START) is None
        assert wb.phase is Phase.FAILED and "3 frames in a row changed nothing" in wb.message

    def test_a_leg_with_no_path_excludes_its_cluster_and_replans(self) -> None:
        wb = WholeBridge(max_replans=1)
        wb.start(0.0, stamp_ns=0)
        steel, known = _map(HALF)
        goal = wb.on_map(1.0, 1, steel, known, START)
        assert wb.on_route(2.0, goal.goal_id)
        v = goal.graph.vertex(goal.end)
        msg = (f"leg 2 (waypoint 2 -> 3: (0.000, 0.000) -> ({v.x_m:.3f}, {v.y_m:.3f})): the "
               "steel is wide enough to drive along, but no mobile-mode turn keeps both feet")
        again = wb.on_error(3.0, "path_planner", "TurnImpossibleError", msg, START)
        assert again is not None and again.goal_id == goal.goal_id + 1
        assert any("TurnImpossibleError" in u.reason for u in wb.unreachable)
        assert wb.on_route(4.0, again.goal_id)
        # out of re-plans: the next maps are looked at first (the frames refine the map),
        # each with its exclusions cleared, then the mission fails
        for k in range(wb.max_idle_frames):
            assert wb.on_error(5.0 + k, "path_planner", "NoPathError", msg, START) is None
            assert wb.phase is Phase.WAITING_FOR_FRAME, wb.message
            assert f"looking again ({k + 1} of {wb.max_idle_frames})" in wb.message
            nxt = wb.on_map(5.5 + k, (k + 1) * int(10e9), steel, known, START)
            assert nxt is not None and wb.on_route(5.6 + k, nxt.goal_id), wb.message
            again = wb.on_error(5.7 + k, "path_planner", "NoPathError", msg, START)
            assert again is not None and wb.on_route(5.8 + k, again.goal_id)  # its re-plan
        assert wb.on_error(9.0, "path_planner", "NoPathError", msg, START) is None
        assert wb.phase is Phase.FAILED and "re-plans" in wb.message

    def test_a_path_the_controller_refuses_is_replanned_from_the_next_map(self) -> None:
        wb = WholeBridge(max_replans=1)
        wb.start(0.0, stamp_ns=0)
        steel, known = _map(HALF)
        goal = wb.on_map(1.0, 5, steel, known, START)
        wb.on_route(2.0, goal.goal_id)
        wb.on_path(3.0, goal.goal_id)
        assert wb.phase is Phase.EXECUTING
        # another plan's refusal, or another error of the controller: not this goal's
        other = f"plan {goal.goal_id + 7} refused: 1 of 599 densified poses put a foot off"
        assert wb.on_error(3.5, "motion_controller", "UnsafePathError", other, START) is None
        assert wb.phase is Phase.EXECUTING
        refused = f"plan {goal.goal_id} refused: 1 of 599 densified poses put a foot off"
        assert wb.on_error(4.0, "motion_controller", "UnsafePathError", refused, START) is None
        assert wb.phase is Phase.WAITING_FOR_FRAME and "refused by the controller" in wb.message
        assert wb.on_map(4.5, 5, steel, known, START) is None  # the map already planned on
        again = wb.on_map(5.0, 6, steel, known, START)
        assert again is not None and again.goal_id == goal.goal_id + 1
        wb.on_route(6.0, again.goal_id)
        wb.on_path(7.0, again.goal_id)
        refused = f"plan {again.goal_id} refused: 1 of 599 densified poses put a foot off"
        assert wb.on_error(8.0, "motion_controller", "UnsafePathError", refused, START) is None
        assert wb.phase is Phase.FAILED and "refused 2 paths in a row" in wb.message

    def test_a_lost_controller_pauses_and_its_return_replans_the_frame(self) -> None:
        wb = WholeBridge(Deadlines(services_back_s=10.0))
        wb.start(0.0, stamp_ns=0)
        steel, known = _map(HALF)
        goal = wb.on_map(1.0, 1, steel, known, START)
        wb.on_route(2.0, goal.goal_id)
        wb.on_path(3.0, goal.goal_id)
        wb.on_trajectory(3.0, goal.goal_id, 30.0)
        # a planner is not needed while executing: its loss changes nothing
        assert not wb.on_service_lost(4.0, "route_planner") and wb.phase is Phase.EXECUTING
        assert wb.on_service_lost(5.0, "motion_controller") and wb.phase is Phase.PAUSED
        assert not wb.on_service_lost(5.5, "recorder")  # not a stage's: never waited for
        assert "motion_controller lost" in wb.message
        # back one by one: only when nothing lost is left is the frame re-planned
        assert not wb.on_service_back(6.0, "motion_controller", stamp_ns=6_000_000_000)
        assert wb.phase is Phase.PAUSED
        assert wb.on_service_back(7.0, "route_planner", stamp_ns=7_000_000_000)
        assert wb.phase is Phase.WAITING_FOR_FRAME
        assert wb.on_map(7.5, 7_000_000_000, steel, known, START) is None  # before settling
        again = wb.on_map(9.0, 9_000_000_000, steel, known, START)
        assert again is not None and again.goal_id == goal.goal_id + 1

    def test_services_not_back_in_time_fail_the_mission(self) -> None:
        wb = WholeBridge(Deadlines(services_back_s=10.0))
        wb.start(0.0, stamp_ns=0)
        steel, known = _map(HALF)
        wb.on_map(1.0, 1, steel, known, START)
        assert wb.on_service_lost(2.0, "route_planner") and wb.phase is Phase.PAUSED
        assert not wb.tick(11.0)
        assert wb.tick(13.0) and wb.phase is Phase.FAILED
        assert "route_planner not back" in wb.message

    def test_feet_off_the_steel_fail_the_mission(self) -> None:
        wb = WholeBridge()
        wb.start(0.0, stamp_ns=0)
        wb.on_error(1.0, "sim_robot", "OffSteelError", "rear foot off", START)
        assert wb.phase is Phase.FAILED and "OffSteelError" in wb.message

    def test_no_map_in_time_fails_with_the_reason(self) -> None:
        wb = WholeBridge(Deadlines(frame_s=5.0))
        wb.start(0.0, stamp_ns=0)
        assert not wb.tick(4.0)
        assert wb.tick(6.0) and wb.phase is Phase.FAILED and "no map" in wb.message

    def test_start_twice(self) -> None:
        wb = WholeBridge()
        wb.start(0.0, stamp_ns=0)
        with pytest.raises(InvalidInputError, match="cannot start"):
            wb.start(1.0, stamp_ns=0)
