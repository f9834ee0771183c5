"""Tests for bridgenav.pibc: pose and motion safety against the steel region."""

from __future__ import annotations

import time

import numpy as np
import pytest
import shapely

from bridgenav.errors import InvalidInputError
from bridgenav.pibc import (
    SteelRegion,
    all_safe,
    densify_poses,
    motion_safe,
    poses_safe,
    prepare_steel,
)
from bridgenav.robot import RobotModel

# Dimensions that are exact in binary, so a corner can sit exactly on an edge.
EXACT = RobotModel(foot_spacing_m=0.5, foot_length_m=0.25, foot_width_m=0.25)


def cross(width: float = 0.6, arm: float = 1.5) -> shapely.Geometry:
    h = width / 2
    return shapely.union_all([shapely.box(-arm, -h, arm, h), shapely.box(-h, -arm, h, arm)])


def reference_safe(geom: shapely.Geometry, poses: np.ndarray, robot: RobotModel) -> np.ndarray:
    """Straight shapely: every corner must intersect (covers semantics)."""
    c = robot.footprint_corners(poses).reshape(-1, 2)
    return shapely.intersects_xy(geom, c[:, 0], c[:, 1]).reshape(len(poses), 8).all(axis=1)


class TestPrepareSteel:
    def test_raster_agrees_with_shapely_everywhere(self) -> None:
        region = prepare_steel(cross(), margin_m=0.013)
        rng = np.random.default_rng(0)
        pts = rng.uniform(-1.7, 1.7, (200_000, 2))
        expected = shapely.intersects_xy(region.geometry, pts[:, 0], pts[:, 1])
        assert (region.points_on_steel(pts) == expected).all()

    def test_raster_agrees_on_holes_parts_and_vertices_at_cell_centres(self) -> None:
        # a map's steel: parts, a hole, a jagged edge, and vertices (and a horizontal edge)
        # exactly at the height of cell centres, where a scanline fill can miscount
        rng = np.random.default_rng(3)
        angles = np.sort(rng.uniform(0, 2 * np.pi, 60))
        radii = rng.uniform(0.6, 1.0, 60)
        jagged = shapely.Polygon(np.c_[radii * np.cos(angles), radii * np.sin(angles)])
        frame = shapely.box(2.0, -1.0, 4.0, 1.0).difference(shapely.box(2.5, -0.5, 3.5, 0.5))
        ties = shapely.Polygon([(5.0, 0.005), (6.0, 0.005), (6.0, 0.605), (5.5, 0.305)])
        region = prepare_steel(shapely.union_all([jagged, frame, ties]))
        pts = rng.uniform([-1.1, -1.1], [6.1, 1.1], (300_000, 2))
        expected = shapely.intersects_xy(region.geometry, pts[:, 0], pts[:, 1])
        assert (region.points_on_steel(pts) == expected).all()
        assert region.points_on_steel([[3.0, 0.0], [3.0, 0.75], [5.9, 0.3]]).tolist() == [
            False, True, True]

    def test_margin_shrinks(self) -> None:
        region = prepare_steel(shapely.box(0, 0, 2, 1), margin_m=0.1)
        assert region.geometry.bounds == pytest.approx((0.1, 0.1, 1.9, 0.9))
        assert region.points_on_steel([[0.05, 0.5], [0.1, 0.5], [0.15, 0.5]]).tolist() == [
            False, True, True]

    def test_far_points_are_off(self) -> None:
        region = prepare_steel(shapely.box(0, 0, 1, 1))
        assert not region.points_on_steel([[-100.0, 0.5], [0.5, 1e6], [np.inf, 0.5]]).any()

    def test_multipolygon_and_overlaps(self) -> None:
        region = prepare_steel(shapely.GeometryCollection(
            [shapely.box(0, 0, 1, 1), shapely.box(0.5, 0, 1.5, 1), shapely.box(3, 0, 4, 1)]))
        assert region.points_on_steel([[1.2, 0.5], [3.5, 0.5], [2.0, 0.5]]).tolist() == [
            True, True, False]

    @pytest.mark.parametrize(("steel", "kw", "match"), [
        ("not a geometry", {}, "shapely geometry"),
        (shapely.LineString([(0, 0), (1, 0)]), {}, "polygonal"),
        (shapely.box(0, 0, 1, 1), {"margin_m": -0.1}, "margin_m"),
        (shapely.box(0, 0, 1, 1), {"margin_m": 0.6}, "empty"),
        (shapely.box(0, 0, 1, 1), {"cell_m": 0.0}, "cell_m"),
        (shapely.Polygon(), {}, "empty"),
    ])
    def test_bad_input_raises(self, steel: object, kw: dict, match: str) -> None:
        with pytest.raises(InvalidInputError, match=match):
            prepare_steel(steel, **kw)  # type: ignore[arg-type]


class TestPosesSafe:
    def test_corner_exactly_on_the_boundary_counts_as_on_steel(self) -> None:
        # rear edge of the rear foot exactly on x = 0 (EXACT robot: offsets are 0.375, 0.125)
        bar = shapely.box(0.0, -0.25, 2.0, 0.25)
        on_edge = [0.375, 0.0, 0.0]
        assert not shapely.contains_xy(bar, 0.0, 0.125)  # contains_xy would say off steel
        assert poses_safe(bar, [on_edge], EXACT).tolist() == [True]
        assert poses_safe(bar, [[0.375 - 1e-9, 0.0, 0.0]], EXACT).tolist() == [False]
        # the side edges too: a 0.25 m wide bar holds a 0.25 m wide foot exactly
        assert poses_safe(shapely.box(0.0, -0.125, 2.0, 0.125), [[1.0, 0.0, 0.0]], EXACT)[0]

    def test_known_answers_on_a_bar(self) -> None:
        bar = shapely.box(0.0, -0.3, 2.0, 0.3)
        # across the 0.6 m bar the body reaches 0.29 m; at 60 degrees a corner reaches
        # 0.29 sin 60 + 0.11 cos 60 = 0.306 m, past the edge
        poses = [[1.0, 0.0, 0.0], [1.0, 0.0, np.pi / 2], [1.0, 0.0, np.pi / 3],
                 [1.0, 0.2, 0.0], [0.25, 0.0, 0.0], [1.0, 0.0, np.pi]]
        assert poses_safe(bar, poses).tolist() == [True, True, False, False, False, True]

    def test_margin(self) -> None:
        bar = shapely.box(0.0, -0.3, 2.0, 0.3)
        assert poses_safe(bar, [[1.0, 0.0, np.pi / 2]], margin_m=0.0).tolist() == [True]
        assert poses_safe(bar, [[1.0, 0.0, np.pi / 2]], margin_m=0.02).tolist() == [False]

    @pytest.mark.parametrize("seed", range(3))
    def test_matches_plain_shapely(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        region = prepare_steel(cross(0.55), margin_m=0.01)
        poses = np.column_stack([rng.uniform(-1.5, 1.5, (20_000, 2)),
                                 rng.uniform(-np.pi, np.pi, 20_000)])
        poses[:10_000, 1] = rng.normal(0.0, 0.05, 10_000)  # many near-boundary poses
        poses[:10_000, 2] = rng.normal(0.0, 0.2, 10_000)
        robot = RobotModel()
        got = poses_safe(region, poses, robot)
        assert got.any() and not got.all()
        assert (got == reference_safe(region.geometry, poses, robot)).all()
        for chunk in np.array_split(np.arange(len(poses)), 50):
            assert all_safe(region, robot.corner_offsets, *poses[chunk].T) == got[chunk].all()

    def test_prepared_region_margin_must_agree(self) -> None:
        region = prepare_steel(cross(), margin_m=0.01)
        assert isinstance(region, SteelRegion)
        assert poses_safe(region, [[0, 0, 0]], margin_m=0.01).tolist() == [True]
        with pytest.raises(InvalidInputError, match="margin"):
            poses_safe(region, [[0, 0, 0]], margin_m=0.02)

    def test_bad_poses_raise(self) -> None:
        with pytest.raises(InvalidInputError, match="shape"):
            poses_safe(cross(), [[0.0, 0.0]])

    def test_thousands_of_poses_per_millisecond_order(self) -> None:
        # Not a timing test: checks the work is one vectorised pass (a Python loop per pose
        # would take seconds here).
        region = prepare_steel(cross())
        poses = np.zeros((200_000, 3))
        t = time.perf_counter()
        assert poses_safe(region, poses).all()
        assert time.perf_counter() - t < 5.0


class TestMotion:
    def test_densify_steps(self) -> None:
        d = densify_poses([[0, 0, 0], [1.0, 0, 0], [1.0, 0, np.pi]])
        steps = np.diff(d, axis=0)
        assert np.hypot(steps[:, 0], steps[:, 1]).max() <= 0.01 + 1e-12
        assert np.abs(steps[:, 2]).max() <= np.radians(2) + 1e-12
        assert d[0].tolist() == [0, 0, 0] and d[-1] == pytest.approx([1.0, 0, np.pi])
        assert len(d) == 101 + 90

    def test_turn_in_the_cross_centre_is_safe_but_not_on_the_arm(self) -> None:
        region = prepare_steel(cross(0.6))
        assert motion_safe(region, [[0, 0, 0], [0, 0, 2 * np.pi]])
        assert not motion_safe(region, [[1.0, 0, 0], [1.0, 0, np.pi]])

    def test_unwrapped_yaw_chooses_the_way_round(self) -> None:
        # L corner: from facing -x to facing +y at the corner's inner spot; the quarter turn
        # clockwise (through the inner quadrant) is safe, the three-quarter turn is not.
        h = 0.25
        ell = shapely.union_all([shapely.box(-h, -h, 1.5, h), shapely.box(-h, -h, h, 1.5)])
        region = prepare_steel(ell)
        p = [0.1, 0.1]
        assert motion_safe(region, [[*p, np.pi], [*p, np.pi / 2]])
        assert not motion_safe(region, [[*p, np.pi], [*p, np.pi / 2 + 2 * np.pi]])

    def test_motion_sampled_between_poses(self) -> None:
        # both end poses are safe, the straight move between them crosses a gap
        two = shapely.union_all([shapely.box(0, -0.3, 1, 0.3), shapely.box(1.05, -0.3, 2, 0.3)])
        assert poses_safe(two, [[0.5, 0, 0], [1.6, 0, 0]]).all()
        assert not motion_safe(two, [[0.5, 0, 0], [1.6, 0, 0]])

    def test_bad_steps_raise(self) -> None:
        with pytest.raises(InvalidInputError, match="max_step"):
            densify_poses([[0, 0, 0], [1, 0, 0]], max_step_m=0.0)
