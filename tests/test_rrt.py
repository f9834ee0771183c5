"""Tests for bridgenav.rrt: footprint-safe rotate-translate paths along a route.

Legs expected to succeed get a generous time budget (they finish in well under a second), so
the clock never ends a search early and results repeat for a seed even on a loaded machine.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import numpy as np
import pytest
import shapely

from bridgenav.errors import InvalidInputError, NoPathError, TurnImpossibleError
from bridgenav.pibc import densify_poses, motion_safe, poses_safe, prepare_steel
from bridgenav.robot import RobotModel
from bridgenav.rrt import (
    WAY_BACK_M,
    PartialPath,
    Path,
    PlannerOptions,
    path_length_m,
    plan_path,
)

DATA = pathlib.Path(__file__).parent / "data"


def no_margin(**options: float) -> PlannerOptions:
    """The planner's options with no margin: these tests give the exact steel."""
    return PlannerOptions(margin_m=0.0, **options)  # type: ignore[arg-type]


def bar(width: float = 0.6, length: float = 2.0) -> shapely.Geometry:
    return shapely.box(0.0, -width / 2, length, width / 2)


def ell(width: float, arm: float = 1.5) -> shapely.Geometry:
    h = width / 2
    return shapely.union_all([shapely.box(-h, -h, arm, h), shapely.box(-h, -h, h, arm)])


def tee(width: float = 0.6, arm: float = 1.5) -> shapely.Geometry:
    h = width / 2
    return shapely.union_all([shapely.box(-arm, -h, arm, h), shapely.box(-h, -h, h, arm)])


def cross(width: float = 0.6, arm: float = 1.5) -> shapely.Geometry:
    h = width / 2
    return shapely.union_all([shapely.box(-arm, -h, arm, h), shapely.box(-h, -arm, h, arm)])


def assert_rotate_translate(poses: np.ndarray) -> None:
    """Each step turns in place or moves along the heading (either sense), never sideways."""
    d = np.diff(poses, axis=0)
    moved = np.hypot(d[:, 0], d[:, 1]) > 1e-9
    assert np.all(np.abs(d[moved, 2]) < 1e-12), "a move also turned"
    h = poses[:-1][moved, 2]
    lateral = d[moved, 0] * np.sin(h) - d[moved, 1] * np.cos(h)
    assert np.all(np.abs(lateral) < 1e-9), "a move went sideways"


def assert_safe(steel: shapely.Geometry, path: Path, margin_m: float = 0.0) -> None:
    """Safe under PIBC on a dense resampling (0.5 cm, 1 degree), with the planning margin."""
    assert motion_safe(steel, path.poses, margin_m=margin_m, max_step_m=0.005,
                       max_step_rad=np.radians(1.0))
    assert_rotate_translate(path.poses)


class TestStraightLegs:
    def test_straight_bar(self) -> None:
        path = plan_path(bar(), [[0.5, 0.0], [1.5, 0.0]], [0.5, 0.0, 0.0], options=no_margin())
        assert [leg.method for leg in path.legs] == ["straight"]
        assert path.length_m == pytest.approx(1.0)
        assert path.turning_rad == pytest.approx(0.0)
        assert path.poses[-1] == pytest.approx([1.5, 0.0, 0.0])
        assert_safe(bar(), path)

    def test_dead_end_is_left_in_reverse(self) -> None:
        # to the free end (the body overhangs there, so the leg stops short) and back
        path = plan_path(bar(), [[0.5, 0.0], [2.0, 0.0], [0.5, 0.0]], [0.5, 0.0, 0.0],
                         options=no_margin())
        end = path.legs[0].goal_xy
        assert end[0] == pytest.approx(2.0 - 0.29 - 0.02, abs=0.006) and end[1] == 0.0
        assert path.legs[0].goal_offset_m == pytest.approx(2.0 - end[0])
        assert path.turning_rad == pytest.approx(0.0)  # no turn: back out in reverse
        assert path.poses[-1] == pytest.approx([0.5, 0.0, 0.0])
        assert_safe(bar(), path)

    def test_start_pose_turns_in_place_first(self) -> None:
        path = plan_path(cross(), [[0.0, 0.0], [1.0, 0.0]], [0.0, 0.0, np.pi / 2 - 0.3],
                         options=no_margin())
        assert path.poses[0] == pytest.approx([0.0, 0.0, np.pi / 2 - 0.3])
        assert path.poses[1, :2] == pytest.approx([0.0, 0.0])  # the turn comes first
        assert np.cos(path.poses[1, 2] - 0.0) ** 2 == pytest.approx(1.0)  # along the bar
        assert_safe(cross(), path)

    def test_turns_at_a_cross_centre(self) -> None:
        wps = [[-1.0, 0.0], [0.0, 0.0], [0.0, 1.0], [0.0, 0.0], [1.0, 0.0]]
        path = plan_path(cross(), wps, [-1.0, 0.0, 0.0], options=no_margin())
        assert {leg.method for leg in path.legs} == {"straight"}
        assert path.length_m == pytest.approx(4.0)
        assert_safe(cross(), path)

    def test_first_leg_from_off_route_start(self) -> None:
        path = plan_path(bar(), [[1.0, 0.0], [1.5, 0.0]], [0.6, 0.0, 0.0], options=no_margin())
        assert len(path.legs) == 2
        assert path.legs[0].poses[-1, :2] == pytest.approx([1.0, 0.0])
        assert path.legs[1].first_pose == len(path.legs[0].poses) - 1
        assert path.length_m == pytest.approx(0.9)


class TestTurns:
    @pytest.mark.parametrize("width", [0.7, 0.6, 0.55, 0.5])
    def test_l_corner(self, width: float) -> None:
        steel = ell(width)
        path = plan_path(steel, [[1.2, 0.0], [0.0, 0.0], [0.0, 1.2]], [1.2, 0.0, np.pi],
                         options=no_margin(time_budget_s=20.0))
        assert_safe(steel, path)
        # the path passes within the inspection tolerance of the corner vertex
        assert np.hypot(*path.poses[:, :2].T).min() < 0.1
        assert path.poses[-1, :2] == pytest.approx([0.0, 1.2])

    def test_tee_junction_both_ways(self) -> None:
        wps = [[-1.2, 0.0], [0.0, 0.0], [0.0, 1.2], [0.0, 0.0], [1.2, 0.0]]
        path = plan_path(tee(0.55), wps, [-1.2, 0.0, 0.0], options=no_margin())
        assert_safe(tee(0.55), path)
        assert len(path.legs) == 4

    def test_straight_segment_unsafe_needs_search(self) -> None:
        # the waypoints see each other across the inside of the L: off steel
        steel = ell(0.6)
        path = plan_path(steel, [[1.2, 0.0], [0.0, 1.2]], [1.2, 0.0, np.pi], seed=3,
                         options=no_margin())
        assert path.legs[0].method == "rrt-connect"
        assert path.legs[0].iterations > 0
        assert_safe(steel, path)
        assert path.length_m < 3.0

    def test_same_seed_same_path(self) -> None:
        steel = ell(0.5)
        args = (steel, [[1.2, 0.0], [0.0, 0.0], [0.0, 1.2]], [1.2, 0.0, np.pi])
        a = plan_path(*args, seed=5, options=no_margin(time_budget_s=20.0))
        b = plan_path(*args, seed=5, options=no_margin(time_budget_s=20.0))
        assert np.array_equal(a.poses, b.poses)

    def test_margin_is_respected(self) -> None:
        steel = cross(0.6)
        region = prepare_steel(steel, margin_m=0.02)
        wps = [[-1.2, 0.0], [0.0, 0.0], [0.0, 1.2]]
        path = plan_path(region, wps, [-1.0, 0.0, 0.0])  # the default margin is 0.02 m
        assert path.margin_m == 0.02
        assert_safe(steel, path, margin_m=0.02)


class TestPartialPath:
    """A failed plan says how far it got: the legs before the failed one, and that leg as far
    as its search reached towards its waypoint (for a robot that looks again from there)."""

    def test_a_gap_stops_the_second_leg_at_the_first_pieces_end(self) -> None:
        steel = shapely.union(shapely.box(0.0, -0.3, 3.0, 0.3), shapely.box(3.6, -0.3, 5.0, 0.3))
        opts = PlannerOptions(margin_m=0.02, max_iterations=300, time_budget_s=60.0)  # no clock
        with pytest.raises(NoPathError) as caught:
            plan_path(steel, [[0.5, 0.0], [1.5, 0.0], [4.5, 0.0]], [0.5, 0.0, 0.0], options=opts)
        part = caught.value.partial
        assert isinstance(part, PartialPath)
        assert np.allclose(part.planned[0], [0.5, 0.0, 0.0])
        assert np.allclose(part.planned[-1, :2], [1.5, 0.0], atol=0.05)   # leg 0 was planned
        assert np.allclose(part.reached[:len(part.planned)], part.planned)
        assert part.reached[-1, 0] > 2.5                               # on towards the gap
        assert np.allclose(part.waypoint_xy, [4.5, 0.0])
        region = prepare_steel(steel, margin_m=0.02)
        assert poses_safe(region, part.reached).all() and motion_safe(region, part.reached)

    def test_an_unsafe_start_has_nothing_to_tell(self) -> None:
        with pytest.raises(NoPathError) as caught:
            plan_path(bar(0.6, 3.0), [[2.7, 0.0], [0.3, 0.0]], [2.72, 0.0, np.pi],
                      options=PlannerOptions(margin_m=0.02))
        assert caught.value.partial is None


class TestStartInsideTheMargin:
    """A start on the steel but closer than the margin to its edge (a tracking error, a
    corrected pose) drives back inside the margin; a start off the steel is refused."""

    def test_the_way_back_from_a_bar_end(self) -> None:
        steel = bar(0.6, 3.0)                          # x 0..3; the feet reach 0.29 m back
        start = [2.70, 0.0, np.pi]                     # the rear foot 1 cm from the end
        margin = PlannerOptions(margin_m=0.02)
        assert not poses_safe(prepare_steel(steel, margin_m=0.02), [start])[0]
        path = plan_path(steel, [[2.7, 0.0], [1.5, 0.0], [0.3, 0.0]], start, options=margin)
        assert np.allclose(path.poses[0], start)
        assert poses_safe(prepare_steel(steel, margin_m=0.02), path.poses[1:]).all()
        assert motion_safe(steel, path.poses)

    def test_only_legs_starting_inside_the_margin_use_the_way_back(self) -> None:
        # there and back: the leg that returns to the bar's end keeps the margin there
        steel, margin = bar(0.6, 3.0), PlannerOptions(margin_m=0.02)
        path = plan_path(steel, [[2.7, 0.0], [0.3, 0.0], [2.7, 0.0]], [2.70, 0.0, np.pi],
                         options=margin)
        assert path.margin_m == 0.02
        assert poses_safe(prepare_steel(steel, margin_m=0.02), path.poses[1:]).all()
        assert path.poses[-1, 0] < 2.70

    def test_a_start_off_the_steel_is_still_refused(self) -> None:
        with pytest.raises(NoPathError, match="does not have both feet on steel"):
            plan_path(bar(0.6, 3.0), [[2.7, 0.0], [0.3, 0.0]], [2.72, 0.0, np.pi],
                      options=PlannerOptions(margin_m=0.02))

    def test_a_prepared_region_keeps_its_margin(self) -> None:
        region = prepare_steel(bar(0.6, 3.0), margin_m=0.02)
        with pytest.raises(NoPathError, match="does not have both feet on steel"):
            plan_path(region, [[2.7, 0.0], [0.3, 0.0]], [2.70, 0.0, np.pi],
                      options=PlannerOptions(margin_m=0.02))


class TestStartBoxedInByTheMargin:
    """A start with its feet inside the margin but boxed in by it (no move of 2 cm along its
    heading keeps the margin, nor a turn of 10 degrees) drives out on the steel near its feet
    (``tests/data/boxed_in_start.json``: where a truss mission in the stack was stranded in a
    junction, every leg from there failing)."""

    CASE = json.loads(DATA.joinpath("boxed_in_start.json").read_text())
    # an iteration cap, not the clock, ends the searches that keep the margin
    OPTIONS = PlannerOptions(margin_m=CASE["margin_m"], max_iterations=300, time_budget_s=60.0)

    def test_every_leg_out_of_the_stranding_junction_is_planned(self) -> None:
        steel, start = shapely.from_wkt(self.CASE["steel_wkt"]), np.array(self.CASE["pose"])
        region = prepare_steel(steel, margin_m=self.OPTIONS.margin_m)
        assert poses_safe(region, [start])[0]  # not inside the margin: boxed in by it
        ahead = 0.02 * np.array([np.cos(start[2]), np.sin(start[2]), 0.0])
        turned = np.radians([0.0, 0.0, 10.0])
        assert not poses_safe(region, [start + ahead, start - ahead,
                                       start + turned, start - turned]).any()
        feet = RobotModel().footprint(start)
        for waypoint in self.CASE["waypoints"]:
            path = plan_path(steel, [start[:2], waypoint], start, options=self.OPTIONS, seed=1)
            assert np.hypot(*(path.poses[-1, :2] - waypoint)) <= self.OPTIONS.goal_tolerance_m
            assert path.length_m > 0.1
            assert motion_safe(steel, path.poses)
            # the margin is given up only near the feet the robot stood on
            dense = densify_poses(path.poses)
            away = np.array([RobotModel().footprint(p).distance(feet) > WAY_BACK_M
                             for p in dense])
            assert poses_safe(region, dense[away]).all()

    def test_a_route_that_starts_a_mm_off_the_pose_drives_out_too(self) -> None:
        # the approach to the route's start succeeds where the robot stands; the next leg,
        # from there, fails keeping the margin
        steel, start = shapely.from_wkt(self.CASE["steel_wkt"]), np.array(self.CASE["pose"])
        waypoint = self.CASE["waypoints"][0]
        options = dataclasses.replace(self.OPTIONS, max_iterations=2000)
        path = plan_path(steel, [start[:2] + np.array([0.001, 0.0]), waypoint], start,
                         options=options, seed=1)
        assert len(path.legs) == 2
        assert np.hypot(*(path.poses[-1, :2] - waypoint)) <= options.goal_tolerance_m
        assert motion_safe(steel, path.poses)

    def test_a_start_that_can_move_keeps_the_margin_through_a_pinch(self) -> None:
        # a 0.23 m pinch within WAY_BACK_M ahead of the front foot: wide enough for the feet
        # (0.22 m), not with the margin, and the start can back up: no path
        steel = shapely.union_all([shapely.box(-1.0, -0.2, 0.33, 0.2),
                                   shapely.box(0.3, -0.115, 0.45, 0.115),
                                   shapely.box(0.42, -0.2, 2.0, 0.2)])
        with pytest.raises(NoPathError, match="leg 0"):
            plan_path(steel, [[0.0, 0.0], [1.5, 0.0]], [0.0, 0.0, 0.0],
                      options=PlannerOptions(margin_m=0.02, max_iterations=300,
                                             time_budget_s=60.0))


class TestInfeasible:
    def test_bar_narrower_than_a_foot(self) -> None:
        steel = shapely.union_all([bar(0.6, 1.0), shapely.box(1.0, -0.075, 2.5, 0.075)])
        with pytest.raises(NoPathError, match=r"leg 0 \(waypoint 0 -> 1.*narrower than a foot"):
            plan_path(steel, [[0.5, 0.0], [2.2, 0.0]], [0.5, 0.0, 0.0],
                      options=no_margin(time_budget_s=0.3))

    def test_narrow_bar_is_not_called_a_turn_problem(self) -> None:
        # wide plates joined by a 0.15 m bar: both ends have safe poses, the bar cannot be
        # driven at all
        steel = shapely.union_all([bar(0.6, 1.0), shapely.box(1.0, -0.075, 2.0, 0.075),
                                   shapely.box(2.0, -0.3, 3.0, 0.3)])
        with pytest.raises(NoPathError) as info:
            plan_path(steel, [[0.5, 0.0], [2.5, 0.0]], [0.5, 0.0, 0.0],
                      options=no_margin(time_budget_s=0.3))
        assert not isinstance(info.value, TurnImpossibleError)
        assert "leg 0" in str(info.value) and "(0.500, 0.000) -> (2.500, 0.000)" in str(
            info.value)

    def test_turn_impossible_at_a_narrow_l(self) -> None:
        # 0.30 m flanges: wide enough to drive along (a foot is 0.22 m), too narrow to turn
        with pytest.raises(TurnImpossibleError, match=r"leg 1 \(waypoint 1 -> 2: \(0\.000"):
            plan_path(ell(0.30), [[1.2, 0.0], [0.0, 0.0], [0.0, 1.2]], [1.2, 0.0, np.pi],
                      options=no_margin(time_budget_s=0.3))

    def test_multi_point_turn_at_a_0_4_m_l(self) -> None:
        # Narrower than the 0.50 m a search with single turns in place needs (DESIGN.md):
        # the planner turns in several small steps, moving between them.
        steel = ell(0.40)
        path = plan_path(steel, [[1.2, 0.0], [0.0, 0.0], [0.0, 1.2]], [1.2, 0.0, np.pi],
                         options=no_margin(time_budget_s=20.0))
        assert motion_safe(steel, path.poses, max_step_m=0.002, max_step_rad=np.radians(0.25))

    def test_unsafe_start_pose(self) -> None:
        with pytest.raises(NoPathError, match="start pose"):
            plan_path(bar(), [[1.0, 0.0]], [1.0, 0.0, np.pi / 2 - 0.5],
                      options=no_margin())

    @pytest.mark.parametrize(("kw", "match"), [
        ({"waypoints_xy": [[0.0, 0.0, 0.0]]}, "waypoints_xy"),
        ({"waypoints_xy": np.zeros((0, 2))}, "waypoints_xy"),
        ({"waypoints_xy": [[np.nan, 0.0]]}, "waypoints_xy"),
        ({"start_pose": [1.0, 0.0]}, "start_pose"),
    ])
    def test_bad_input(self, kw: dict, match: str) -> None:
        args = {"waypoints_xy": [[0.5, 0.0], [1.5, 0.0]], "start_pose": [0.5, 0.0, 0.0]}
        args.update(kw)
        wps, start = args.pop("waypoints_xy"), args.pop("start_pose")
        with pytest.raises(InvalidInputError, match=match):
            plan_path(bar(), wps, start, **args)

    @pytest.mark.parametrize(("kw", "match"), [
        ({"time_budget_s": 0.0}, "time_budget_s"),
        ({"step_m": np.nan}, "step_m"),
        ({"margin_m": -0.01}, "margin_m"),
        ({"via_radius_m": -1.0}, "via_radius_m"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"shortcut_rounds": -1}, "shortcut_rounds"),
    ])
    def test_bad_options(self, kw: dict, match: str) -> None:
        with pytest.raises(InvalidInputError, match=match):
            PlannerOptions(**kw)

    def test_a_prepared_region_must_have_the_options_margin(self) -> None:
        region = prepare_steel(bar(), margin_m=0.01)
        with pytest.raises(InvalidInputError, match="margin"):
            plan_path(region, [[0.5, 0.0], [1.5, 0.0]], [0.5, 0.0, 0.0])


class TestPathProperties:
    @pytest.mark.parametrize("seed", range(4))
    def test_random_routes_on_a_cross_are_safe(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        ends = np.array([[1.1, 0.0], [-1.1, 0.0], [0.0, 1.1], [0.0, -1.1]])
        walk = [ends[0]]
        for k in rng.integers(0, 4, size=4):
            walk += [np.zeros(2), ends[k]]
        steel = cross(float(rng.uniform(0.5, 0.7)))
        region = prepare_steel(steel, margin_m=0.01)
        path = plan_path(region, np.array(walk), [1.1, 0.0, np.pi], seed=seed,
                         options=PlannerOptions(margin_m=0.01))
        assert_safe(steel, path, margin_m=0.01)
        assert poses_safe(region, path.poses).all()
        assert path.length_m == pytest.approx(path_length_m(path.poses))
        assert path.poses.flags.writeable is False

    def test_robot_model_is_used(self) -> None:
        # a shorter robot fits a turn in place on a bar a default robot cannot turn on
        small = RobotModel(foot_spacing_m=0.2, foot_length_m=0.1, foot_width_m=0.1)
        steel = bar(0.45)
        path = plan_path(steel, [[1.0, 0.0]], [1.0, 0.0, np.pi / 2], robot=small,
                         options=no_margin())
        assert path.poses[0, 2] == pytest.approx(np.pi / 2)
        with pytest.raises(NoPathError):
            plan_path(steel, [[1.0, 0.0]], [1.0, 0.0, np.pi / 2], options=no_margin())
