"""Ground-truth consistency of the simulated steel structures (bridgenav.sim.structures)."""

from __future__ import annotations

import json
import math
from itertools import combinations

import numpy as np
import pytest
import shapely

from bridgenav.errors import InvalidInputError
from bridgenav.sim import structures
from bridgenav.sim.structures import (
    ARM_RANGES_M,
    PAPER_SHAPES,
    SHAPES,
    WIDTH_RANGE_M,
    SteelStructure,
    make_structure,
)

SEEDS = (0, 1, 7, 23)
CASES = [(shape, seed) for shape in SHAPES for seed in SEEDS]


def fresh(shape: str, seed: int) -> SteelStructure:
    """Build without the cache, so reproducibility is tested for real."""
    return structures._make_cached.__wrapped__(shape, seed)


def foot_corners(pose: np.ndarray) -> np.ndarray:
    """(8, 2): two 0.18 x 0.22 m feet, centres 0.40 m apart along the heading (DESIGN.md)."""
    x, y, yaw = pose
    local = np.array([[sx + dx, dy] for sx in (-0.2, 0.2) for dx in (-0.09, 0.09)
                      for dy in (-0.11, 0.11)])
    c, s = math.cos(yaw), math.sin(yaw)
    return local @ np.array([[c, s], [-s, c]]) + [x, y]


@pytest.mark.parametrize(("shape", "seed"), CASES)
class TestGroundTruth:
    def test_members_and_junctions_tile_the_steel(self, shape, seed):
        s = make_structure(shape, seed=seed)
        tiles = [m.polygon for m in s.members] + [j.polygon for j in s.junctions]
        assert all(t.is_valid and t.area > 0 for t in tiles)
        union = shapely.unary_union(tiles)
        assert union.symmetric_difference(s.steel).area < 1e-9
        assert sum(t.area for t in tiles) == pytest.approx(s.steel.area, rel=1e-9)
        for a, b in combinations(tiles, 2):
            assert a.intersection(b).area < 1e-9
        assert s.steel.geom_type == "Polygon"  # one connected piece of steel

    def test_members_are_flange_rectangles(self, shape, seed):
        s = make_structure(shape, seed=seed)
        for m in s.members:
            xy = shapely.get_coordinates(m.polygon.exterior)[:-1]
            assert len(xy) == 4
            sides = np.hypot(*(np.roll(xy, -1, axis=0) - xy).T)
            assert sides[0] == pytest.approx(sides[2], abs=1e-8)
            assert sides[1] == pytest.approx(m.width_m, abs=1e-8)
            assert sides[3] == pytest.approx(m.width_m, abs=1e-8)
            # The rectangle lies along the centreline, within it.
            line = shapely.LineString(m.centreline)
            assert line.buffer(m.width_m / 2, cap_style="flat").buffer(1e-7).covers(m.polygon)

    def test_graph_matches_members(self, shape, seed):
        s = make_structure(shape, seed=seed)
        g = s.graph
        assert len(g.edges) == len(s.members)
        kinds = {v.id: v.kind for v in g.vertices}
        assert set(kinds.values()) <= {"junction", "end"}
        assert [j.id for j in s.junctions] == sorted(i for i, k in kinds.items() if k == "junction")
        nxg = g.to_networkx()
        for v in g.vertices:
            degree = nxg.degree(v.id)
            assert (degree == 1) if v.kind == "end" else (degree >= 2)
        for m, e in zip(s.members, g.edges, strict=True):
            assert (e.id, e.cluster, e.u, e.v) == (m.id, m.id, m.u, m.v)
            pu, pv = g.vertex(m.u), g.vertex(m.v)
            assert np.allclose(m.centreline, [[pu.x_m, pu.y_m], [pv.x_m, pv.y_m]], atol=1e-12)
            centreline_length = float(np.hypot(*(m.centreline[1] - m.centreline[0])))
            assert e.length_m == pytest.approx(centreline_length, rel=1e-12)
            assert m.length_m == pytest.approx(centreline_length, rel=1e-12)
        for j in s.junctions:
            v = g.vertex(j.id)
            assert np.allclose(j.centre_xy, [v.x_m, v.y_m])
            assert j.polygon.contains(shapely.Point(j.centre_xy))
            assert sorted(j.members) == sorted(e.id for e in g.edges if j.id in (e.u, e.v))

    def test_graph_edges_lie_inside_the_steel(self, shape, seed):
        s = make_structure(shape, seed=seed)
        steel = s.steel.buffer(1e-7)
        for e in s.graph.edges:
            u, v = s.graph.vertex(e.u), s.graph.vertex(e.v)
            assert steel.covers(shapely.LineString([(u.x_m, u.y_m), (v.x_m, v.y_m)]))

    def test_end_vertices_sit_on_free_ends(self, shape, seed):
        s = make_structure(shape, seed=seed)
        for v in (v for v in s.graph.vertices if v.kind == "end"):
            (m,) = [m for m in s.members if v.id in (m.u, m.v)]
            p = shapely.Point(v.x_m, v.y_m)
            assert m.polygon.exterior.distance(p) < 1e-8
            # It is the middle of the free edge: two corners at half the width from it, on
            # a line across the member.
            xy = shapely.get_coordinates(m.polygon.exterior)[:-1]
            d = np.hypot(xy[:, 0] - v.x_m, xy[:, 1] - v.y_m)
            near = xy[np.argsort(d)[:2]]
            assert np.sort(d)[:2] == pytest.approx([m.width_m / 2] * 2, abs=1e-8)
            assert abs(float((near[1] - near[0]) @ m.direction)) < 1e-8
            # ... and the steel ends there: just beyond the end there is none.
            beyond = np.array([v.x_m, v.y_m]) + 0.01 * (m.direction if m.v == v.id
                                                        else -m.direction)
            assert not s.steel.contains(shapely.Point(beyond))

    def test_junctions_border_each_incident_member(self, shape, seed):
        s = make_structure(shape, seed=seed)
        for j in s.junctions:
            for mid in j.members:
                m = s.members[mid]
                shared = j.polygon.boundary.intersection(m.polygon.boundary)
                assert shared.length == pytest.approx(m.width_m, abs=1e-7)

    def test_dimensions_in_range(self, shape, seed):
        s = make_structure(shape, seed=seed)
        for m in s.members:
            assert WIDTH_RANGE_M[0] <= m.width_m <= WIDTH_RANGE_M[1]
            assert 0.01 <= m.thickness_m <= 0.05
        if shape in PAPER_SHAPES:
            ends = {v.id for v in s.graph.vertices if v.kind == "end"}
            arms = [m for m in s.members if m.u in ends or m.v in ends]
            assert len(arms) == len(ends)
            lo, hi = ARM_RANGES_M[shape]
            assert 1.0 <= lo < hi <= 2.0  # the range
            for m in s.members:  # arms and the I's web
                assert lo - 1e-12 <= m.length_m <= hi + 1e-12
        else:
            x0, y0, x1, y1 = s.bounds
            assert len(s.members) >= 20
            assert max(x1 - x0, y1 - y0) >= 10.0
            # far larger than one frame (the default camera sees about 6 m^2 of the plane)
            assert s.steel.area > 15.0

    def test_view_pose_is_safe(self, shape, seed):
        s = make_structure(shape, seed=seed)
        corners = foot_corners(s.view_pose)
        assert shapely.contains_xy(s.steel, corners[:, 0], corners[:, 1]).all()
        assert not s.view_pose.flags.writeable

    def test_truth_json_round_trip(self, shape, seed):
        s = make_structure(shape, seed=seed)
        d = s.to_truth_dict()
        text = json.dumps(d)
        back = SteelStructure.from_truth_dict(json.loads(text))
        assert back.to_truth_dict() == d
        assert back.steel.symmetric_difference(s.steel).area < 1e-12
        assert [m.polygon.equals_exact(n.polygon, 0.0) for m, n in
                zip(back.members, s.members, strict=True)] == [True] * len(s.members)
        assert back.graph == s.graph

    def test_seed_reproduces_exactly(self, shape, seed):
        a, b = fresh(shape, seed), fresh(shape, seed)
        assert a is not b
        assert a.to_truth_dict() == b.to_truth_dict()


@pytest.mark.parametrize("shape", SHAPES)
def test_seeds_differ(shape):
    truths = [make_structure(shape, seed=seed).to_truth_dict() for seed in (0, 1, 2)]
    widths = [tuple(m["width_m"] for m in t["members"]) for t in truths]
    assert len(set(widths)) == 3
    assert truths[0]["steel"] != truths[1]["steel"] != truths[2]["steel"]


@pytest.mark.parametrize(
    ("shape", "n_members", "n_junctions", "n_ends"),
    [("L", 2, 1, 2), ("T", 3, 1, 3), ("cross", 4, 1, 4), ("K", 4, 1, 4), ("I", 5, 2, 4),
     ("truss", 25, 13, 2), ("grid", 33, 18, 6), ("girders", 23, 14, 4)],
)
def test_shape_topology(shape, n_members, n_junctions, n_ends):
    for seed in (0, 5):
        s = make_structure(shape, seed=seed)
        ends = [v for v in s.graph.vertices if v.kind == "end"]
        assert (len(s.members), len(s.junctions), len(ends)) == (n_members, n_junctions, n_ends)


def test_nominal_shapes():
    cross = make_structure("cross")
    assert [m.width_m for m in cross.members] == [0.6] * 4
    assert cross.junctions[0].polygon.area == pytest.approx(0.36)
    assert cross.steel.area == pytest.approx(4 * 0.6 * (1.1 - 0.3) + 0.36)
    ell = make_structure("L")
    assert ell.junctions[0].polygon.area == pytest.approx(0.65**2)  # the corner square
    assert ell.steel.bounds == pytest.approx((-0.325, -0.325, 1.45, 1.45))


def test_k_arms_are_not_at_right_angles():
    for seed in (0, 1, 2, 3):
        s = make_structure("K", seed=seed)
        (j,) = s.junctions
        dirs = [s.members[i].direction * (1 if s.members[i].u == j.id else -1) for i in j.members]
        angles = sorted(math.degrees(math.acos(np.clip(a @ b, -1, 1)))
                        for a, b in combinations(dirs, 2))
        neighbour_angles = angles[:3]
        assert all(40.0 < a < 80.0 for a in neighbour_angles), angles


def test_truss_is_warren():
    s = make_structure("truss")
    lengths = sorted(round(m.length_m, 6) for m in s.members)
    # 11 chord panels of 2 m, 12 diagonals of 2 m (equilateral), 2 overhangs of 1 m.
    assert lengths.count(2.0) == 23 and lengths.count(1.0) == 2
    assert s.bounds[2] - s.bounds[0] == pytest.approx(14.0)


class TestBadInput:
    def test_unknown_shape(self):
        with pytest.raises(InvalidInputError, match="unknown shape 'Z'"):
            make_structure("Z")

    @pytest.mark.parametrize("seed", [-1, 1.5, True, "3", None])
    def test_bad_seed(self, seed):
        with pytest.raises(InvalidInputError, match="seed must be a non-negative int"):
            make_structure("L", seed=seed)

    def test_wrong_schema(self):
        d = make_structure("L").to_truth_dict()
        d["schema"] = "other/9"
        with pytest.raises(InvalidInputError, match="truth schema is 'other/9'"):
            SteelStructure.from_truth_dict(d)

    def test_missing_field(self):
        d = make_structure("L").to_truth_dict()
        del d["members"][0]["width_m"]
        with pytest.raises(InvalidInputError, match="malformed truth dict"):
            SteelStructure.from_truth_dict(d)
