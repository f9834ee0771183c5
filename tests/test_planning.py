"""plan_frame and `bridgenav plan`: one simulated frame to a safe path and a trajectory."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import shapely
from typer.testing import CliRunner

from bridgenav.cli import app
from bridgenav.coverage import inspected_segments, segments_from_graph
from bridgenav.errors import InvalidInputError, NoPathError
from bridgenav.pibc import densify_poses, poses_safe
from bridgenav.pipeline import perceive
from bridgenav.planning import plan_frame, route_waypoints
from bridgenav.robot import RobotModel
from bridgenav.rrt import PlannerOptions
from bridgenav.sim.camera import DepthCamera
from bridgenav.sim.structures import make_structure
from bridgenav.transform import Transform


def _frame(shape: str, seed: int):
    s = make_structure(shape, seed=seed)
    f = DepthCamera().capture(s, s.view_pose, seed=seed)
    to_map = Transform.from_pose2d(*f.pose, z_m=s.top_z_m) @ f.extrinsic
    return s, f, perceive(f.points, transform=to_map)


@pytest.fixture(scope="module")
def cross_plan():
    truth, frame, structure = _frame("cross", 1)
    return truth, frame, plan_frame(structure, frame.pose)


class TestPlanFrame:
    def test_route_covers_every_perceived_edge(self, cross_plan) -> None:
        _, _, plan = cross_plan
        assert set(plan.route.edge_walk) == {e.id for e in plan.structure.graph.edges}

    def test_path_is_safe_on_the_true_steel(self, cross_plan) -> None:
        truth, _, plan = cross_plan
        dense = densify_poses(plan.path.poses)
        assert poses_safe(truth.steel, dense, RobotModel()).all()

    def test_path_starts_at_the_robot(self, cross_plan) -> None:
        _, frame, plan = cross_plan
        np.testing.assert_allclose(plan.path.poses[0], frame.pose, atol=1e-9)

    def test_trajectory_follows_the_path(self, cross_plan) -> None:
        _, _, plan = cross_plan
        samples = plan.trajectory.sample(50.0)
        assert samples[0, 0] == 0.0
        steps = np.diff(samples[:, 0])
        np.testing.assert_allclose(steps[:-1], 0.02, atol=1e-9)
        assert 0.0 < steps[-1] <= 0.02 + 1e-9
        assert samples[-1, 0] == pytest.approx(plan.trajectory.duration_s)
        np.testing.assert_allclose(samples[-1, 1:3], plan.path.poses[-1, :2], atol=1e-6)
        assert np.abs(samples[:, 4]).max() <= RobotModel().max_speed_mps + 1e-9

    def test_bad_pose(self, cross_plan) -> None:
        _, _, plan = cross_plan
        with pytest.raises(InvalidInputError, match="start_pose"):
            plan_frame(plan.structure, [0.0, np.nan, 0.0])

    def test_unknown_vertex(self, cross_plan) -> None:
        _, frame, plan = cross_plan
        with pytest.raises(InvalidInputError, match="not in the graph"):
            plan_frame(plan.structure, frame.pose, end=10_000)

    def test_start_off_the_steel_is_infeasible(self, cross_plan) -> None:
        _, _, plan = cross_plan
        far = np.array([*shapely.get_coordinates(plan.structure.steel.envelope)[0] - 1.0, 0.0])
        with pytest.raises(NoPathError):
            plan_frame(plan.structure, far)


class TestRouteWaypoints:
    def test_straight_pass_through_is_dropped(self) -> None:
        # bar end -> bar centre -> border midpoint -> junction centre, a few degrees off line
        walk = [[0.0, 0.0], [0.4, 0.01], [0.7, 0.0], [1.2, 0.02]]
        np.testing.assert_array_equal(route_waypoints(walk), [[0.0, 0.0], [1.2, 0.02]])

    def test_l_corner_is_kept(self) -> None:
        walk = [[0.0, 0.9], [0.0, 0.3], [0.0, 0.0], [0.3, 0.0], [0.9, 0.0]]
        np.testing.assert_array_equal(route_waypoints(walk),
                                      [[0.0, 0.9], [0.0, 0.0], [0.9, 0.0]])

    def test_reversal_is_kept(self) -> None:
        # centre -> free end -> back over the same centre -> border
        walk = [[0.0, 0.0], [0.3, 0.0], [0.0, 0.0], [-0.3, 0.0]]
        np.testing.assert_array_equal(route_waypoints(walk), [[0.0, 0.0], [0.3, 0.0],
                                                              [-0.3, 0.0]])

    def test_small_turns_do_not_add_up_to_a_cut_corner(self) -> None:
        # 15 degrees per vertex: each turn is small, but the chord would leave the arc
        ang = np.radians(15.0) * np.arange(7)
        walk = np.column_stack([np.cumsum(0.3 * np.cos(ang)), np.cumsum(0.3 * np.sin(ang))])
        kept = route_waypoints(walk, max_offset_m=0.04)
        assert 2 < len(kept) < len(walk)
        for a, b in itertools.pairwise(kept):
            i, j = (int(np.flatnonzero((walk == q).all(axis=1))[0]) for q in (a, b))
            ab = b - a
            for q in walk[i + 1 : j]:
                t = np.clip((q - a) @ ab / (ab @ ab), 0, 1)
                assert np.hypot(*(q - a - t * ab)) <= 0.04 + 1e-12

    def test_repeats_collapse_and_result_is_read_only(self) -> None:
        out = route_waypoints([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
        np.testing.assert_array_equal(out, [[0.0, 0.0], [1.0, 0.0]])
        assert not out.flags.writeable
        np.testing.assert_array_equal(route_waypoints([[2.0, 3.0]]), [[2.0, 3.0]])

    def test_bad_input(self) -> None:
        with pytest.raises(InvalidInputError, match="walk_xy"):
            route_waypoints([[0.0, np.nan]])
        with pytest.raises(InvalidInputError, match="walk_xy"):
            route_waypoints(np.zeros((0, 2)))
        with pytest.raises(InvalidInputError, match="max_turn_rad"):
            route_waypoints([[0.0, 0.0]], max_turn_rad=4.0)
        with pytest.raises(InvalidInputError, match="max_offset_m"):
            route_waypoints([[0.0, 0.0]], max_offset_m=-0.1)


@pytest.mark.parametrize(("shape", "seed"), [("K", 1), ("K", 2), ("cross", 0), ("cross", 2)])
def test_perceived_frame_plan_inspects_every_true_bar(shape: str, seed: int) -> None:
    # K seed 2 used to stop and turn on a border midpoint of the acute junction (NoPathError)
    truth, frame, structure = _frame(shape, seed)
    plan = plan_frame(structure, frame.pose,
                      options=PlannerOptions(margin_m=0.01, time_budget_s=3.0))
    assert poses_safe(truth.steel, densify_poses(plan.path.poses), RobotModel()).all()
    cov = inspected_segments(segments_from_graph(truth.graph), plan.path.poses[:, :2])
    assert cov.all_inspected, cov.covered_fraction


class TestPlanCommand:
    def test_writes_plan_json(self, tmp_path: Path) -> None:
        runner = CliRunner()
        cloud, truth, out = tmp_path / "c.pcd", tmp_path / "t.json", tmp_path / "plan.json"
        res = runner.invoke(app, ["synth", "L", "--seed", "2", "--out", str(cloud),
                                  "--truth", str(truth)])
        assert res.exit_code == 0, res.output
        # The path planner's own settings file: at its default 0.02 m margin this frame's
        # first turn in place is impossible (a TurnImpossibleError, exit 3); 0.01 m is not.
        config = tmp_path / "path_planner.toml"
        config.write_text("seed = 0\n\n[planner]\nmargin_m = 0.01\ntime_budget_s = 5.0\n")
        res = runner.invoke(app, ["plan", str(cloud), "--truth", str(truth), "--json", str(out),
                                  "--figure", str(tmp_path / "plan.png"), "--config", str(config)])
        assert res.exit_code == 0, res.output
        data = json.loads(out.read_text())
        assert {"graph", "clusters", "route", "path", "trajectory"} <= set(data)
        assert np.asarray(data["path"]).shape[1] == 3
        assert np.asarray(data["trajectory"]).shape[1] == 6
        assert data["route"]["walk"][0] in {v["id"] for v in data["graph"]["vertices"]}
        assert (tmp_path / "plan.png").stat().st_size > 0

    def test_unreadable_cloud_exits_1(self, tmp_path: Path) -> None:
        bad = tmp_path / "bad.pcd"
        bad.write_bytes(b"not a pcd")
        res = CliRunner().invoke(app, ["plan", str(bad)])
        assert res.exit_code == 1


@pytest.mark.timeout(60)
def test_connect_step_is_bounded_on_perceived_t_seed_0() -> None:
    """RRT-Connect's greedy connect used to loop forever here (nearest-by-turn-cost can hop
    between nodes without closing in); the plan must now finish within its time budget."""
    truth, frame, structure = _frame("T", 0)
    plan = plan_frame(structure, frame.pose, options=PlannerOptions())  # as the stack plans
    assert poses_safe(truth.steel, densify_poses(plan.path.poses), RobotModel()).all()
