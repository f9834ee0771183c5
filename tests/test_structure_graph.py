"""Algorithm 2 (bridgenav.graph_construction.build_structure_graph) on exact polygons."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
import shapely
from shapely.geometry import box

from bridgenav.errors import InvalidInputError
from bridgenav.graph_construction import D_MIN_M, build_structure_graph
from bridgenav.structure_graph import StructureGraph

# A cross: junction [-0.3, 0.3]^2 and four 1.2 m arms of 0.6 m flange.
CROSS = [
    box(-1.5, -0.3, -0.3, 0.3),
    box(-0.3, -0.3, 0.3, 0.3),
    box(0.3, -0.3, 1.5, 0.3),
    box(-0.3, 0.3, 0.3, 1.5),
    box(-0.3, -1.5, 0.3, -0.3),
]
CROSS_KINDS = ["bar", "junction", "bar", "bar", "bar"]

# An I: flanges along x at y = +-1.2 (0.6 wide), a web along y (0.6 wide) between them.
I_SHAPE = [
    box(-1.1, 0.9, -0.3, 1.5),   # 0 top-left
    box(0.3, 0.9, 1.1, 1.5),     # 1 top-right
    box(-1.1, -1.5, -0.3, -0.9),  # 2 bottom-left
    box(0.3, -1.5, 1.1, -0.9),   # 3 bottom-right
    box(-0.3, -0.9, 0.3, 0.9),   # 4 web
    box(-0.3, 0.9, 0.3, 1.5),    # 5 top junction
    box(-0.3, -1.5, 0.3, -0.9),  # 6 bottom junction
]
I_KINDS = ["bar"] * 5 + ["junction"] * 2


def degrees(g: StructureGraph) -> dict[int, int]:
    nxg = g.to_networkx()
    return {v: int(d) for v, d in nxg.degree()}


class TestCross:
    def test_vertices_kinds_degrees_lengths(self) -> None:
        g = build_structure_graph(CROSS, CROSS_KINDS)
        kinds = Counter(v.kind for v in g.vertices)
        assert kinds == {"centre": 5, "border": 4, "end": 4}
        deg = degrees(g)
        assert deg[1] == 4  # the junction's centre
        assert all(deg[v.id] == 2 for v in g.vertices if v.kind == "border")
        assert all(deg[v.id] == 1 for v in g.vertices if v.kind == "end")
        assert all(deg[k] == 2 for k in (0, 2, 3, 4))  # arm centre: border + end
        lengths = sorted(round(e.length_m, 6) for e in g.edges)
        assert lengths == [0.3] * 4 + [0.6] * 8
        assert g.total_length_m == pytest.approx(6.0)

    def test_ends_at_the_free_edges(self) -> None:
        g = build_structure_graph(CROSS, CROSS_KINDS)
        ends = sorted((round(v.x_m, 6), round(v.y_m, 6)) for v in g.vertices if v.kind == "end")
        assert ends == [(-1.5, 0.0), (0.0, -1.5), (0.0, 1.5), (1.5, 0.0)]

    def test_edges_name_their_cluster(self) -> None:
        g = build_structure_graph(CROSS, CROSS_KINDS)
        for e in g.edges:
            centre = e.u if g.vertex(e.u).kind == "centre" else e.v
            assert e.cluster == centre
            u, v = g.vertex(e.u), g.vertex(e.v)
            segment = shapely.LineString([(u.x_m, u.y_m), (v.x_m, v.y_m)])
            assert CROSS[e.cluster].buffer(1e-6).contains(segment)

    def test_neighbours_given_or_computed_agree(self) -> None:
        computed = build_structure_graph(CROSS, CROSS_KINDS)
        given = build_structure_graph(
            CROSS, CROSS_KINDS, neighbours=[(1, 0), (1, 2), (3, 1), (1, 4)]
        )
        assert computed.to_dict() == given.to_dict()


class TestI:
    def test_two_junctions_web_without_ends(self) -> None:
        g = build_structure_graph(I_SHAPE, I_KINDS)
        kinds = Counter(v.kind for v in g.vertices)
        assert kinds == {"centre": 7, "border": 6, "end": 4}
        deg = degrees(g)
        assert deg[5] == 3 and deg[6] == 3  # each junction: two flange pieces and the web
        assert deg[4] == 2  # the web's axis leaves it at its two borders: no end added
        lengths = Counter(round(e.length_m, 6) for e in g.edges)
        assert lengths == {0.3: 6, 0.4: 8, 0.9: 2}

    def test_contracted_topology_is_the_letter_i(self) -> None:
        import networkx as nx

        h = nx.MultiGraph(build_structure_graph(I_SHAPE, I_KINDS).to_networkx())
        for v in [n for n in h.nodes if h.degree(n) == 2]:
            a, b = [u for _, u in h.edges(v)]
            h.remove_node(v)
            h.add_edge(a, b)
        assert sorted(d for _, d in h.degree()) == [1, 1, 1, 1, 3, 3]


class TestBars:
    def test_vertical_bar(self) -> None:
        g = build_structure_graph([box(2.0, -1.0, 2.5, 1.0)], ["bar"])
        ends = sorted((v.y_m, v.x_m) for v in g.vertices if v.kind == "end")
        assert ends == [pytest.approx((-1.0, 2.25)), pytest.approx((1.0, 2.25))]

    def test_single_bar_is_one_bar(self) -> None:
        g = build_structure_graph([box(0.0, 0.0, 2.0, 0.6)], ["bar"])
        assert [v.kind for v in g.vertices] == ["centre", "end", "end"]
        assert [e.cluster for e in g.edges] == [0, 0]
        assert g.total_length_m == pytest.approx(2.0)

    def test_slanted_bar_with_a_given_axis(self) -> None:
        poly = shapely.affinity.rotate(box(0.0, 0.0, 2.0, 0.5), 30.0, origin=(0.0, 0.0))
        d = np.array([np.cos(np.pi / 6), np.sin(np.pi / 6)])
        n = np.array([-d[1], d[0]])
        g = build_structure_graph([poly], ["bar"], axes=[(0.25 * n, d)])
        ends = np.array([(v.x_m, v.y_m) for v in g.vertices if v.kind == "end"])
        expected = np.array([0.25 * n, 0.25 * n + 2.0 * d])
        assert np.allclose(sorted(ends.tolist()), sorted(expected.tolist()), atol=1e-9)

    def test_short_piece_gets_no_end(self) -> None:
        """A 0.3 m piece's free end lies 0.15 m from its centre, within d_min."""
        polys = [box(-0.3, -0.3, 0.3, 0.3), box(0.3, -0.3, 0.6, 0.3), box(-1.5, -0.3, -0.3, 0.3)]
        g = build_structure_graph(polys, ["junction", "bar", "bar"])
        ends = [v for v in g.vertices if v.kind == "end"]
        assert len(ends) == 1 and ends[0].x_m == pytest.approx(-1.5)
        assert pytest.approx(0.3 * 0.58) == D_MIN_M


class TestJunctionCentre:
    """A junction vertex is where its bars' axes meet (least squares), not its centroid."""

    @pytest.mark.parametrize("angle_deg", [30.0, 45.0, 60.0, 90.0])
    def test_acute_junction_at_the_axes_meeting_point(self, angle_deg: float) -> None:
        a = np.deg2rad(angle_deg)
        d = np.array([np.cos(a), np.sin(a)])
        through = shapely.box(-1.5, -0.3, 1.5, 0.3)
        arm = shapely.LineString([(0.0, 0.0), tuple(1.6 * d)]).buffer(0.3, cap_style="flat")
        # The cross area: where the arm overlaps the through bar, plus the arm's wedge
        # beside it, so its centroid lies off the point where the axes meet.
        junction = through.intersection(arm.buffer(0.3, cap_style="flat")).union(
            arm.intersection(shapely.box(-2, -0.3, 2, 0.9)))
        polys = [junction, *[g for g in shapely.get_parts(through.difference(junction))],
                 arm.difference(junction)]
        polys = [shapely.orient_polygons(max(shapely.get_parts(p), key=lambda g: g.area))
                 for p in polys]
        kinds = ["junction", "bar", "bar", "bar"]
        axes = [None, ((0.0, 0.0), (1.0, 0.0)), ((0.0, 0.0), (1.0, 0.0)), ((0.0, 0.0), d)]
        g = build_structure_graph(polys, kinds, axes=axes)
        assert (g.vertex(0).x_m, g.vertex(0).y_m) == pytest.approx((0.0, 0.0), abs=1e-9)
        centroid = junction.centroid
        assert np.hypot(centroid.x, centroid.y) > 0.05  # the centroid is elsewhere: it can fail
        # Without axes the centroid stands in, as before.
        g0 = build_structure_graph(polys, kinds)
        assert g0.vertex(0).x_m == pytest.approx(polys[0].centroid.x)

    def test_near_parallel_axes_keep_the_centroid(self) -> None:
        polys = [box(-0.3, -0.3, 0.3, 0.3), box(0.3, -0.3, 1.5, 0.3), box(-1.5, -0.3, -0.3, 0.3)]
        axes = [None, ((0.0, 0.1), (1.0, 0.0)), ((0.0, -0.1), (1.0, np.tan(np.deg2rad(5))))]
        g = build_structure_graph(polys, ["junction", "bar", "bar"], axes=axes)
        assert (g.vertex(0).x_m, g.vertex(0).y_m) == pytest.approx((0.0, 0.0), abs=1e-9)


class TestBadInput:
    def test_lengths_differ(self) -> None:
        with pytest.raises(InvalidInputError, match="2 polygons but 1 kinds"):
            build_structure_graph([box(0, 0, 1, 1), box(1, 0, 2, 1)], ["bar"])

    def test_unknown_kind(self) -> None:
        with pytest.raises(InvalidInputError, match="kind 'plate'"):
            build_structure_graph([box(0, 0, 1, 1)], ["plate"])

    def test_bad_pair(self) -> None:
        with pytest.raises(InvalidInputError, match=r"neighbour pair \(0, 3\)"):
            build_structure_graph([box(0, 0, 1, 1), box(1, 0, 2, 1)], ["bar", "bar"],
                                  neighbours=[(0, 3)])

    def test_negative_d_min(self) -> None:
        with pytest.raises(InvalidInputError, match="d_min_m"):
            build_structure_graph([box(0, 0, 1, 1)], ["bar"], d_min_m=-1.0)

    def test_not_a_polygon(self) -> None:
        with pytest.raises(InvalidInputError, match="Polygon"):
            build_structure_graph([shapely.Point(0, 0)], ["bar"])
