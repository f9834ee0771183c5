"""Tests for bridgenav.frontier: the route to the next frame and its frontier policies."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from bridgenav.bridge_graph import (
    BridgeCluster,
    BridgeGraph,
    grow_bridge_graph,
    inspection_progress,
)
from bridgenav.errors import InvalidInputError
from bridgenav.frontier import (
    CUT_CLEARANCE_M,
    POLICIES,
    STALE_LOOKS,
    next_frame_route,
    stop_short,
)
from bridgenav.pibc import densify_poses
from bridgenav.pipeline import perceive_xy
from bridgenav.robot import RobotModel
from bridgenav.rrt import PartialPath
from bridgenav.sim.mission import simulate_mission, steel_cells
from bridgenav.sim.structures import make_structure
from bridgenav.steel_map import SteelMap
from bridgenav.structure_graph import Edge, StructureGraph, Vertex

W = 0.6  # flange width, m


def _bars(segments: dict[int, tuple[tuple[float, float], tuple[float, float]]],
          kinds: dict[tuple[float, float], str]) -> BridgeGraph:
    """A bridge graph of straight bars, one edge and one cluster each; vertex kinds by
    position (default ``junction``), frontier clusters where a frontier vertex ends them."""
    points = sorted({p for seg in segments.values() for p in seg})
    vid = {p: i for i, p in enumerate(points)}
    vertices = tuple(Vertex(vid[p], p[0], p[1], kinds.get(p, "junction")) for p in points)
    edges = tuple(Edge(k, vid[a], vid[b], float(np.hypot(b[0] - a[0], b[1] - a[1])), k)
                  for k, (a, b) in segments.items())
    polys = {k: shapely.LineString([a, b]).buffer(W / 2, cap_style="flat")
             for k, (a, b) in segments.items()}
    steel = shapely.union_all([shapely.LineString([a, b]).buffer(W / 2, cap_style="square",
                                                                 join_style="mitre")
                               for a, b in segments.values()])
    front = {k for k, (a, b) in segments.items()
             if kinds.get(a) == "frontier" or kinds.get(b) == "frontier"}
    clusters = tuple(BridgeCluster(k, "bar", polys[k], [a, b], k in front)
                     for k, (a, b) in segments.items())
    frontiers = tuple(sorted(vid[p] for p, kind in kinds.items() if kind == "frontier"))
    return BridgeGraph(StructureGraph(vertices, edges), clusters, frontiers, steel,
                       steel.buffer(1.0), max(segments) + 1)


# A T: a 6 m bar along x with a 2 m stem up from x = 1; frontiers at both far ends of the
# long bar (x = -1 close by, x = 5 far away) and none on the stem (a free end).
T_BARS = {0: ((-1.0, 0.0), (1.0, 0.0)), 1: ((1.0, 0.0), (5.0, 0.0)), 2: ((1.0, 0.0), (1.0, 2.0))}
T_KINDS = {(-1.0, 0.0): "frontier", (5.0, 0.0): "frontier", (1.0, 2.0): "end"}


class TestPolicies:
    def test_nearest_takes_the_closest_frontier(self) -> None:
        b = _bars(T_BARS, T_KINDS)
        nxt = next_frame_route(b, inspection_progress(b, np.zeros((0, 2))), (1.5, 0.0),
                               policy="nearest")
        assert nxt.graph.vertex(nxt.frontier).x_m < 0  # the one at x = -1
        assert nxt.route is not None and nxt.route.walk[-1] == nxt.frontier

    def test_the_route_covers_every_required_edge_and_ends_at_the_frontier(self) -> None:
        b = _bars(T_BARS, T_KINDS)
        p = inspection_progress(b, np.zeros((0, 2)))
        for policy in POLICIES:
            nxt = next_frame_route(b, p, (1.0, 0.5), policy=policy)
            assert nxt.required and set(nxt.required) <= set(nxt.route.edge_walk)
            assert nxt.route.walk[0] == nxt.start and nxt.route.walk[-1] == nxt.frontier
            assert next(c.vertex for c in nxt.candidates) == nxt.frontier
            # only the stem (cluster 2) is required: both halves of the long bar are unsettled
            assert {nxt.graph.edges[i].cluster for i in range(len(nxt.graph.edges))
                    if nxt.graph.edges[i].id in nxt.required} == {2}

    def test_cheapest_minimises_the_route_and_lookahead_the_route_and_the_way_back(self) -> None:
        # from the stem's top, both frontiers after the stem: -1 is 2 + 2 m away, 5 is 2 + 4
        b = _bars(T_BARS, T_KINDS)
        p = inspection_progress(b, np.zeros((0, 2)))
        cheap = next_frame_route(b, p, (1.0, 1.9), policy="cheapest")
        assert cheap.graph.vertex(cheap.frontier).x_m < 0
        by_vertex = {c.vertex: c for c in cheap.candidates}
        assert sorted(c.route_m for c in by_vertex.values()) == [c.score_m for c in
                                                                cheap.candidates]
        look = next_frame_route(b, p, (1.0, 1.9), policy="lookahead")
        assert all(c.score_m > c.route_m for c in look.candidates)

    def test_unknown_policy(self) -> None:
        b = _bars(T_BARS, T_KINDS)
        with pytest.raises(InvalidInputError, match="policy"):
            next_frame_route(b, inspection_progress(b, np.zeros((0, 2))), (0, 0),
                             policy="random")  # type: ignore[arg-type]


class TestEnd:
    def test_nothing_left_is_complete(self) -> None:
        b = _bars({0: ((0.0, 0.0), (3.0, 0.0))}, {(0.0, 0.0): "end", (3.0, 0.0): "end"})
        path = np.column_stack([np.linspace(0.3, 2.7, 120), np.zeros(120)])
        nxt = next_frame_route(b, inspection_progress(b, path), (2.7, 0.0))
        assert nxt.complete and nxt.frontier is None and nxt.unreachable == ()

    def test_with_no_frontier_the_route_covers_what_is_left(self) -> None:
        b = _bars({0: ((0.0, 0.0), (3.0, 0.0))}, {(0.0, 0.0): "end", (3.0, 0.0): "end"})
        nxt = next_frame_route(b, inspection_progress(b, np.zeros((0, 2))), (1.5, 0.0))
        assert not nxt.complete and nxt.frontier is None
        assert set(nxt.required) <= set(nxt.route.edge_walk)

    def test_a_gap_is_reported_by_id_with_its_reason(self) -> None:
        bars = {0: ((0.0, 0.0), (3.0, 0.0)), 5: ((0.0, 3.0), (3.0, 3.0))}  # no steel between
        b = _bars(bars, {(0.0, 0.0): "end", (3.0, 0.0): "end", (0.0, 3.0): "end",
                         (3.0, 3.0): "end"})
        nxt = next_frame_route(b, inspection_progress(b, np.zeros((0, 2))), (1.0, 0.0))
        assert [(u.cluster_id, "gap" in u.reason) for u in nxt.unreachable] == [(5, True)]
        assert {nxt.graph.edges[i].cluster for i in range(len(nxt.graph.edges))
                if nxt.graph.edges[i].id in nxt.required} == {0}

    def test_an_excluded_bar_is_reported_with_the_callers_reason(self) -> None:
        b = _bars(T_BARS, T_KINDS)
        nxt = next_frame_route(b, inspection_progress(b, np.zeros((0, 2))), (1.0, 0.5),
                               excluded={2: "TurnImpossibleError: leg 3"})
        assert [(u.cluster_id, u.reason) for u in nxt.unreachable] == [
            (2, "TurnImpossibleError: leg 3")]
        assert all(nxt.graph.edges[i].cluster != 2 for i in range(len(nxt.graph.edges)))

    def test_a_frontier_already_looked_at_is_not_taken_again(self) -> None:
        b = _bars({0: ((0.0, 0.0), (3.0, 0.0))}, {(0.0, 0.0): "end", (3.0, 0.0): "frontier"})
        p = inspection_progress(b, np.zeros((0, 2)))
        first = next_frame_route(b, p, (0.5, 0.0))
        at = first.graph.vertex(first.frontier)
        again = next_frame_route(b, p, (at.x_m, at.y_m), looked_from=[[at.x_m, at.y_m, 0.0]])
        assert again.frontier is None
        assert [u.cluster_id for u in again.unreachable] == [0]
        assert "did not see past it" in again.unreachable[0].reason

    def test_a_frontier_looked_at_from_its_approach_facing_away_is_stale_at_the_third(
            self) -> None:
        """Where the robot cannot turn to face a frontier (the truss at 4x), frames taken
        at its approach facing away count too, from the third on."""
        b = _bars({0: ((0.0, 0.0), (3.0, 0.0))}, {(0.0, 0.0): "end", (3.0, 0.0): "frontier"})
        p = inspection_progress(b, np.zeros((0, 2)))
        first = next_frame_route(b, p, (0.5, 0.0))
        at = first.graph.vertex(first.frontier)
        away = [at.x_m, at.y_m, np.pi]
        for looks in range(1, STALE_LOOKS):
            assert next_frame_route(b, p, (at.x_m, at.y_m),
                                    looked_from=[away] * looks).frontier is not None
        stale = next_frame_route(b, p, (at.x_m, at.y_m), looked_from=[away] * STALE_LOOKS)
        assert stale.frontier is None
        assert "did not see past it" in stale.unreachable[0].reason


def _partial(shape: str, window: shapely.Polygon) -> BridgeGraph:
    steel = make_structure(shape, seed=1).steel
    m = SteelMap()
    seen = shapely.intersection(steel, window)
    x0, y0, x1, y1 = seen.bounds
    xx, yy = np.meshgrid(np.arange(np.floor(x0 / 0.02), np.ceil(x1 / 0.02)) * 0.02 + 0.01,
                         np.arange(np.floor(y0 / 0.02), np.ceil(y1 / 0.02)) * 0.02 + 0.01)
    pts = np.column_stack([xx.ravel(), yy.ravel()])
    m.fuse(pts[shapely.contains_xy(seen, pts[:, 0], pts[:, 1])],
           np.asarray(window.exterior.coords)[:-1])
    known = m.known_geometry()
    return grow_bridge_graph(perceive_xy(steel_cells(m), view=known), known)


@pytest.mark.parametrize(("shape", "y_cut"), [("truss", 3.0), ("truss", 6.5), ("grid", 4.0),
                                              ("grid", 8.0)])
def test_routes_on_partial_maps_cover_what_is_required_and_end_at_a_frontier(shape, y_cut
                                                                             ) -> None:
    b = _partial(shape, shapely.box(-6.0, -2.0, 6.0, y_cut))
    assert b.frontiers
    p = inspection_progress(b, np.zeros((0, 2)))
    start = b.cluster(b.bar_ids[0]).centreline.mean(axis=0)
    for policy in POLICIES:
        nxt = next_frame_route(b, p, start, policy=policy)
        assert nxt.route is not None and nxt.frontier is not None
        assert nxt.graph.vertex(nxt.frontier).kind == "frontier"
        assert set(nxt.required) <= set(nxt.route.edge_walk)
        assert nxt.route.walk[-1] == nxt.frontier
        # the frontier's approach is on the known steel, short of the cut
        at = nxt.graph.vertex(nxt.frontier)
        assert b.steel.buffer(0.01).contains(shapely.Point(at.x_m, at.y_m))


def test_a_shape_larger_than_its_first_view_is_inspected_frame_by_frame() -> None:
    """The I seen first from one end: later frames must show the rest; every true bar is
    inspected, no pose leaves the true steel."""
    s = make_structure("I", seed=1)
    run = simulate_mission(s, start_pose=(1.06, -0.45, -np.pi / 2), max_frames=12)
    assert run.complete, run.unreachable
    assert len(run.frames) >= 2
    assert run.true_inspected.all(), run.true_fraction
    assert run.off_steel_poses == 0
    assert run.progress.bars_inspected == run.progress.bars_known


def test_the_missions_setting_offers_every_policy() -> None:
    from typing import get_args

    from bridgenav.config import MissionSettings

    annotation = MissionSettings.model_fields["frontier_policy"].annotation
    assert set(get_args(annotation)) == set(POLICIES)
    assert MissionSettings().frontier_policy in POLICIES


class TestStopShort:
    """What a failed whole-bridge path still drives: as far as the search got when the failed
    leg's waypoint lies near the frontier, else only the legs planned before it."""

    # along x to 1.6 m; the failed leg's waypoint at 2 m
    PART = PartialPath(np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]]),
                       np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [1.6, 0.0, 0.0]]),
                       np.array([2.0, 0.0]))

    def test_near_the_frontier_it_drives_as_far_as_the_search_got(self) -> None:
        cut = shapely.LineString([(2.5, -0.3), (2.5, 0.3)])          # 0.5 m past the waypoint
        poses = stop_short(self.PART, cut)
        assert poses is not None and np.array_equal(poses, self.PART.reached)
        assert stop_short(self.PART, cut, near_m=0.4) is None

    def test_but_no_foot_nearer_the_cut_than_the_clearance(self) -> None:
        cut = shapely.LineString([(1.9, -0.3), (1.9, 0.3)])          # the front foot ends at
        poses = stop_short(self.PART, cut)                            # x + 0.29: x <= 1.51
        assert poses is not None and len(poses) == 3                 # coarse, cut in the last
        assert np.array_equal(poses[:2], self.PART.reached[:2])
        assert 1.49 <= poses[-1, 0] <= 1.51, poses[-1]
        front = RobotModel().footprint_corners(densify_poses(poses))[:, :, 0].max(axis=1)
        assert (1.9 - front >= CUT_CLEARANCE_M - 1e-9).all()

    def test_a_start_nearer_than_the_clearance_may_keep_its_distance(self) -> None:
        """A robot already within the clearance (after driving along a half-seen bar) may
        still move as long as no foot comes nearer than its own feet are."""
        along = PartialPath(np.array([[0.0, 0.0, 0.0]]),
                            np.array([[0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]), np.array([0.5, 0.0]))
        cut = shapely.LineString([(0.34, -0.3), (0.34, 0.3)])         # 5 cm past the front foot
        poses = stop_short(along, cut)
        assert poses is not None and np.allclose(poses[-1], [-1.0, 0.0, 0.0])  # moving away
        towards = PartialPath(along.planned, np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0]]),
                              np.array([0.5, 0.0]))
        assert len(stop_short(towards, cut)) == 1                     # not a cm closer

    def test_far_from_it_or_with_no_frontier_it_does_not(self) -> None:
        far = shapely.LineString([(9.0, -0.3), (9.0, 0.3)])
        assert stop_short(self.PART, far) is None
        assert stop_short(self.PART, shapely.MultiLineString()) is None

    def test_bad_input(self) -> None:
        with pytest.raises(InvalidInputError, match="PartialPath"):
            stop_short("nope", shapely.MultiLineString())  # type: ignore[arg-type]
        with pytest.raises(InvalidInputError, match="unseen"):
            stop_short(self.PART, "nope")
