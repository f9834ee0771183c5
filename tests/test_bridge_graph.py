"""Tests for bridgenav.bridge_graph: the bridge graph grown frame by frame, and its progress."""

from __future__ import annotations

import dataclasses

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
from bridgenav.pipeline import perceive_xy
from bridgenav.sim.mission import steel_cells
from bridgenav.sim.structures import make_structure
from bridgenav.steel_map import SteelMap
from bridgenav.structure_graph import Edge, StructureGraph, Vertex


def _map_of(steel: shapely.Geometry, views: list[shapely.Polygon]) -> SteelMap:
    """A steel map fused from ideal frames: the true steel's cell centres in each view."""
    m = SteelMap()
    for view in views:
        seen = shapely.intersection(steel, view)
        x0, y0, x1, y1 = seen.bounds
        xx, yy = np.meshgrid(np.arange(np.floor(x0 / 0.02), np.ceil(x1 / 0.02)) * 0.02 + 0.01,
                             np.arange(np.floor(y0 / 0.02), np.ceil(y1 / 0.02)) * 0.02 + 0.01)
        pts = np.column_stack([xx.ravel(), yy.ravel()])
        m.fuse(pts[shapely.contains_xy(seen, pts[:, 0], pts[:, 1])],
               np.asarray(view.exterior.coords)[:-1])
    return m


def _bridge(steel: shapely.Geometry, views: list[shapely.Polygon],
            previous: BridgeGraph | None = None) -> BridgeGraph:
    m = _map_of(steel, views)
    known = m.known_geometry()
    return grow_bridge_graph(perceive_xy(steel_cells(m), view=known), known, previous=previous)


@pytest.fixture(scope="module")
def truss_growth() -> tuple[BridgeGraph, BridgeGraph, BridgeGraph]:
    """The truss seen in three growing windows: y < 4, y < 8, all of it."""
    steel = make_structure("truss", seed=1).steel
    x0, y0, x1, y1 = steel.bounds
    first = _bridge(steel, [shapely.box(x0 - 1, y0 - 1, x1 + 1, 4.0)])
    second = _bridge(steel, [shapely.box(x0 - 1, y0 - 1, x1 + 1, 8.0)], first)
    whole = _bridge(steel, [shapely.box(x0 - 1, y0 - 1, x1 + 1, y1 + 1)], second)
    return first, second, whole


class TestGrowth:
    def test_the_whole_truss_is_its_25_bars_with_no_frontier(self, truss_growth) -> None:
        whole = truss_growth[2]
        assert len(whole.bar_ids) == 25
        assert whole.frontiers == () and whole.cut.is_empty
        assert not any(c.frontier for c in whole.clusters)

    def test_a_partial_map_has_frontiers_on_its_cut_only(self, truss_growth) -> None:
        first = truss_growth[0]
        assert first.frontiers, "the truss goes on past y = 4: there must be frontiers"
        ys = [first.graph.vertex(v).y_m for v in first.frontiers]
        assert min(ys) > 3.5  # on the cut at y = 4, not at the truss's real end
        assert all(first.graph.vertex(v).kind == "frontier" for v in first.frontiers)

    def test_ids_are_stable_and_never_reused(self, truss_growth) -> None:
        first, second, whole = truss_growth
        settled = [c for c in first.clusters if c.kind == "bar" and not c.frontier]
        assert settled
        for c in settled:  # a bar whose shape was final keeps its id
            mine = [d for d in second.clusters if d.id == c.id]
            assert mine and mine[0].kind == "bar"
            assert shapely.hausdorff_distance(shapely.linestrings(mine[0].centreline),
                                              shapely.linestrings(c.centreline)) < 0.15
        assert set(second.new_ids) >= set(second.bar_ids) - set(first.bar_ids) - {
            c.id for c in first.clusters}
        assert min(second.new_ids) >= first.next_id and second.next_id > first.next_id
        assert whole.next_id >= second.next_id
        assert len({c.id for c in whole.clusters}) == len(whole.clusters)

    def test_a_bar_the_map_now_says_is_empty_is_reported_vanished(self) -> None:
        bar = shapely.box(0.0, -0.3, 3.0, 0.3)
        other = shapely.box(0.0, 2.0, 3.0, 2.6)
        area = shapely.box(-1.0, -1.0, 4.0, 3.0)
        before = _bridge(shapely.union(bar, other), [area])
        after = _bridge(other, [area], before)  # the same area seen again: bar is gone
        gone = [c.id for c in before.clusters if c.polygon.intersects(bar)]
        assert set(after.vanished) == set(gone)

    def test_clusters_are_clipped_to_the_maps_steel(self) -> None:
        """The controller checks paths against the map's steel outline; the perception's
        polygons (cell grid, simplified) reach past it, and a path planned inside them with
        the planner's margin was refused at the grid's junction corners."""
        steel = make_structure("grid", seed=1).steel
        x0, y0, x1, y1 = steel.bounds
        m = _map_of(steel, [shapely.box(x0 - 1, y0 - 1, x1 + 1, y1 + 1)])
        known, outline = m.known_geometry(), m.steel_geometry()
        perceived = perceive_xy(steel_cells(m), view=known)
        loose = grow_bridge_graph(perceived, known)
        clipped = grow_bridge_graph(perceived, known, steel=outline)
        past = [shapely.area(shapely.difference(c.polygon, outline)) for c in loose.clusters]
        assert max(past) > 1e-4                        # > 1 cm2: what the clip is for
        for c in clipped.clusters:
            assert isinstance(c.polygon, shapely.Polygon)
            assert shapely.area(shapely.difference(c.polygon, outline)) < 1e-7
        assert shapely.area(shapely.difference(clipped.steel, outline)) < 1e-6
        assert [c.id for c in clipped.clusters] == [c.id for c in loose.clusters]
        assert clipped.graph == loose.graph

    def test_an_edge_across_ground_not_seen_as_steel_is_dropped(self) -> None:
        """The perception of a map seen in pieces joined a girder to a junction 3.5 m away
        across steel no frame had shown; routes along that edge failed in the path planner
        frame after frame. Here two pieces of an L, its corner unseen, are joined by such an
        edge: the bridge graph drops it, and each piece ends at a frontier at the gap."""
        a, b = shapely.box(0.0, 0.0, 2.0, 0.6), shapely.box(2.6, 0.8, 3.2, 3.0)
        m = _map_of(shapely.union(a, b), [a.buffer(0.05), b.buffer(0.05)])
        known = m.known_geometry()
        seen = perceive_xy(steel_cells(m), view=known)
        g = seen.graph
        ends = {v.id: v for v in g.vertices if v.kind in ("end", "frontier")}
        inner_a = max((v for v in ends.values() if v.y_m < 0.7), key=lambda v: v.x_m)
        inner_b = min((v for v in ends.values() if v.x_m > 2.5), key=lambda v: v.y_m)
        across = Edge(max(e.id for e in g.edges) + 1, inner_a.id, inner_b.id,
                      float(np.hypot(inner_b.x_m - inner_a.x_m, inner_b.y_m - inner_a.y_m)),
                      next(e.cluster for e in g.edges if inner_a.id in (e.u, e.v)))
        joined = dataclasses.replace(seen, graph=StructureGraph(g.vertices, (*g.edges, across)))
        kept = grow_bridge_graph(seen, known, steel=m.steel_geometry())
        bridge = grow_bridge_graph(joined, known, steel=m.steel_geometry())
        pairs = {frozenset((e.u, e.v)) for e in bridge.graph.edges}
        assert frozenset((inner_a.id, inner_b.id)) not in pairs
        assert bridge.graph == kept.graph and bridge.frontiers == kept.frontiers
        near_gap = [v for v in map(bridge.graph.vertex, bridge.frontiers)
                    if 1.8 < v.x_m < 3.0 and v.y_m < 1.1]
        assert len(near_gap) == 2, bridge.frontiers

    @pytest.mark.parametrize(("kw", "match"), [
        ({"structure": "nope"}, "Structure"),
        ({"known": "nope"}, "known"),
        ({"steel": "nope"}, "steel"),
        ({"frontier_tol_m": 0.0}, "frontier_tol_m"),
        ({"min_overlap": 0.0}, "min_overlap"),
    ])
    def test_bad_input(self, kw, match) -> None:
        s = perceive_xy(np.random.default_rng(0).uniform([0, 0], [2, 0.6], (20_000, 2)))
        args = {"structure": s, "known": shapely.box(-1, -1, 3, 2)} | kw
        structure, known = args.pop("structure"), args.pop("known")
        with pytest.raises(InvalidInputError, match=match):
            grow_bridge_graph(structure, known, **args)


def _line_bridge(ids: tuple[int, int, int], kinds: tuple[str, str] = ("end", "end")
                 ) -> BridgeGraph:
    """One 4 m bar along x as two edges 0-2-4 m, vertex ids ``ids``."""
    a, b, c = ids
    g = StructureGraph((Vertex(a, 0.0, 0.0, kinds[0]), Vertex(b, 2.0, 0.0, "centre"),
                        Vertex(c, 4.0, 0.0, kinds[1])),
                       (Edge(0, a, b, 2.0, 7), Edge(1, b, c, 2.0, 7)))
    poly = shapely.box(0.0, -0.3, 4.0, 0.3)
    bar = BridgeCluster(7, "bar", poly, [[0.0, 0.0], [4.0, 0.0]], "frontier" in kinds)
    front = tuple(i for i, k in zip((a, c), kinds, strict=True) if k == "frontier")
    return BridgeGraph(g, (bar,), front, poly, shapely.box(-1, -1, 5, 1), 8)


class TestProgress:
    def test_intervals_and_required_pieces(self) -> None:
        b = _line_bridge((0, 1, 2))
        path = np.column_stack([np.linspace(0.0, 1.5, 50), np.full(50, 0.05)])
        p = inspection_progress(b, path)
        bar = p.of(7)
        assert len(bar.inspected_m) == 1
        s0, s1 = bar.inspected_m[0]
        # spans of the inspectable part: the free end's last 0.3 m is not measured
        assert s0 == pytest.approx(0.3, abs=0.02) and s1 == pytest.approx(1.59, abs=0.02)
        assert not bar.inspected and 0.3 < bar.fraction < 0.4
        req = [e for e in p.route_graph.edges if e.id in p.required_edges]
        # what is left: from ~1.59 m to the trimmed free end at 3.7 m
        lo = min(min(p.route_graph.vertex(e.u).x_m, p.route_graph.vertex(e.v).x_m) for e in req)
        hi = max(max(p.route_graph.vertex(e.u).x_m, p.route_graph.vertex(e.v).x_m) for e in req)
        assert lo == pytest.approx(1.59, abs=0.03) and hi == pytest.approx(3.7, abs=0.01)
        assert sum(e.length_m for e in req) == pytest.approx(3.7 - 1.59, abs=0.04)

    def test_progress_is_geometric_a_renumbered_graph_loses_nothing(self) -> None:
        path = np.column_stack([np.linspace(0.2, 3.8, 200), np.zeros(200)])
        one = inspection_progress(_line_bridge((0, 1, 2)), path)
        two = inspection_progress(_line_bridge((40, 17, 3)), path)
        assert one.of(7).inspected and two.of(7).inspected
        assert one.of(7).inspected_m == two.of(7).inspected_m
        assert one.required_edges == () and two.required_edges == ()
        assert one.bars_inspected == 1 and one.bars_known == 1

    def test_a_gap_in_the_record_is_not_inspected(self) -> None:
        x = np.r_[np.arange(0.3, 1.0, 0.01), np.arange(3.0, 3.7, 0.01)]  # unrecorded 1-3 m
        p = inspection_progress(_line_bridge((0, 1, 2)), np.column_stack([x, 0 * x]))
        assert not p.of(7).inspected and len(p.of(7).inspected_m) == 2
        assert p.required_edges

    def test_a_bar_reaching_the_frontier_is_travelled_not_required(self) -> None:
        b = _line_bridge((0, 1, 2), ("end", "frontier"))
        p = inspection_progress(b, np.zeros((0, 2)))
        assert p.required_edges == ()
        assert not p.of(7).complete

    def test_bad_input(self) -> None:
        b = _line_bridge((0, 1, 2))
        with pytest.raises(InvalidInputError, match="executed_xy"):
            inspection_progress(b, [[np.nan, 0.0]])
        with pytest.raises(InvalidInputError, match="tolerance_m"):
            inspection_progress(b, np.zeros((0, 2)), tolerance_m=0.0)
        with pytest.raises(InvalidInputError, match="BridgeGraph"):
            inspection_progress("b", np.zeros((0, 2)))  # type: ignore[arg-type]
