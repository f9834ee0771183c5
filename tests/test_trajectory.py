"""Tests for bridgenav.trajectory: ruckig profiles that respect every limit."""

from __future__ import annotations

import ast
import inspect
from pathlib import Path

import numpy as np
import pytest
import ruckig
import shapely

import bridgenav.trajectory as trajectory_module
from bridgenav.errors import InvalidInputError
from bridgenav.robot import RobotModel
from bridgenav.rrt import PlannerOptions, plan_path
from bridgenav.trajectory import Trajectory, profile_duration_s, time_parameterize

ROBOT = RobotModel()
TOL = 1e-6


def dense_states(traj: Trajectory, rate_hz: float = 1000.0) -> np.ndarray:
    """(K, 8) [t, x, y, yaw, v, omega, a, alpha] at ``rate_hz``."""
    ts = np.linspace(0.0, traj.duration_s, int(traj.duration_s * rate_hz) + 2)
    return np.array([[s.t_s, s.x_m, s.y_m, s.yaw_rad, s.v_mps, s.omega_radps, s.accel_mps2,
                      s.yaw_accel_radps2] for s in map(traj.at_time, ts)])


def assert_limits(traj: Trajectory, robot: RobotModel = ROBOT, fraction: float = 1.0) -> None:
    st = dense_states(traj)
    dt = np.diff(st[:, 0])
    assert np.abs(st[:, 4]).max() <= fraction * robot.max_speed_mps + TOL
    assert np.abs(st[:, 5]).max() <= fraction * robot.max_yaw_rate_radps + TOL
    assert np.abs(st[:, 6]).max() <= fraction * robot.max_accel_mps2 + TOL
    assert np.abs(st[:, 7]).max() <= fraction * robot.max_yaw_accel_radps2 + TOL
    # jerk: finite differences of the accelerations (piecewise constant jerk)
    jerk = np.abs(np.diff(st[:, 6]) / dt)
    yaw_jerk = np.abs(np.diff(st[:, 7]) / dt)
    assert jerk.max() <= fraction * robot.max_jerk_mps3 * (1 + 1e-6) + TOL
    assert yaw_jerk.max() <= fraction * robot.max_yaw_jerk_radps3 * (1 + 1e-6) + TOL
    # never v and omega at once (rotate or translate), and the motion matches v
    assert np.all((np.abs(st[:, 4]) < 1e-9) | (np.abs(st[:, 5]) < 1e-9))
    dx = np.diff(st[:, 1:3], axis=0)
    speed = np.hypot(dx[:, 0], dx[:, 1]) / dt
    assert speed.max() <= fraction * robot.max_speed_mps + 1e-3


class TestTimeParameterize:
    def test_straight_move_is_the_optimal_profile(self) -> None:
        traj = time_parameterize([[0.0, 0.0, 0.3], [np.cos(0.3), np.sin(0.3), 0.3]])
        assert [s.kind for s in traj.segments] == ["move"]
        assert traj.duration_s == pytest.approx(profile_duration_s(1.0, 0.2, 0.3, 1.5))
        end = traj.at_time(traj.duration_s)
        assert [end.x_m, end.y_m, end.yaw_rad] == pytest.approx([np.cos(0.3), np.sin(0.3), 0.3])
        assert end.v_mps == pytest.approx(0.0, abs=1e-12)
        mid = traj.at_time(traj.duration_s / 2)
        assert mid.v_mps == pytest.approx(0.2)  # 1 m is long enough to cruise
        assert_limits(traj)

    def test_reverse_move_has_negative_speed_and_keeps_heading(self) -> None:
        traj = time_parameterize([[1.0, 0.0, 0.0], [0.2, 0.0, 0.0]])
        mid = traj.at_time(traj.duration_s / 2)
        assert mid.v_mps < 0 and mid.yaw_rad == 0.0
        assert traj.at_time(traj.duration_s).x_m == pytest.approx(0.2)
        assert_limits(traj)

    def test_turns_follow_the_unwrapped_yaw(self) -> None:
        traj = time_parameterize([[0.0, 0.0, 0.0], [0.0, 0.0, -1.5 * np.pi]])
        assert traj.segments[0].kind == "turn" and traj.segments[0].amount == pytest.approx(
            -1.5 * np.pi)
        assert traj.at_time(traj.duration_s / 2).omega_radps < 0
        assert traj.at_time(1e9).yaw_rad == pytest.approx(-1.5 * np.pi)
        assert_limits(traj)

    def test_collinear_moves_merge_and_do_not_stop(self) -> None:
        poses = [[0, 0, 0], [0.3, 0, 0], [0.6, 0, 0], [1.0, 0, 0]]
        traj = time_parameterize(poses)
        assert len(traj.segments) == 1
        assert traj.at_time(traj.duration_s * 0.3 / 1.0 + 0.5).v_mps > 0.1

    def test_limit_fraction(self) -> None:
        poses = [[0, 0, 0], [1.0, 0, 0], [1.0, 0, 1.0]]
        full, slow = time_parameterize(poses), time_parameterize(poses, limit_fraction=0.8)
        assert slow.duration_s > full.duration_s
        assert_limits(slow, fraction=0.8)

    def test_planned_path_respects_every_limit_and_geometry(self) -> None:
        h = 0.3
        steel = shapely.union_all([shapely.box(-1.5, -h, 1.5, h), shapely.box(-h, -h, h, 1.5)])
        path = plan_path(steel, [[-1.2, 0.0], [0.0, 0.0], [0.0, 1.2], [0.0, 0.0], [1.2, 0.0]],
                         [-1.2, 0.0, 0.0], options=PlannerOptions(margin_m=0.0))
        traj = time_parameterize(path)
        assert_limits(traj)
        # the reference passes through every planned pose, in order
        st = dense_states(traj, 200.0)
        for p in path.poses:
            d = np.hypot(st[:, 1] - p[0], st[:, 2] - p[1]) + 0.3 * np.abs(st[:, 3] - p[2])
            assert d.min() < 2e-3
        assert traj.at_time(traj.duration_s).pose == pytest.approx(path.poses[-1])

    def test_sample_rows(self) -> None:
        traj = time_parameterize([[0, 0, 0], [0.5, 0, 0]])
        rows = traj.sample(rate_hz=50)
        assert rows.shape[1] == 6
        assert rows[0, 0] == 0.0 and rows[-1, 0] == pytest.approx(traj.duration_s)
        assert np.diff(rows[:-1, 0]) == pytest.approx(np.full(len(rows) - 2, 0.02))
        assert rows[-1, 1] == pytest.approx(0.5)

    def test_single_pose_is_an_empty_trajectory(self) -> None:
        traj = time_parameterize([[1.0, 2.0, 0.5]])
        assert traj.duration_s == 0.0 and traj.segments == ()
        assert traj.at_time(3.0).pose == pytest.approx([1.0, 2.0, 0.5])
        assert traj.sample().shape == (1, 6)

    @pytest.mark.parametrize(("poses", "match"), [
        ([[0, 0, 0], [1.0, 0, 0.5]], "both position and yaw"),
        ([[0, 0, 0], [0.0, 1.0, 0.0]], "sideways"),
        ([[0, 0]], "shape"),
    ])
    def test_not_rotate_translate_raises(self, poses: list, match: str) -> None:
        with pytest.raises(InvalidInputError, match=match):
            time_parameterize(poses)

    def test_bad_arguments_raise(self) -> None:
        with pytest.raises(InvalidInputError, match="limit_fraction"):
            time_parameterize([[0, 0, 0], [1, 0, 0]], limit_fraction=1.5)
        with pytest.raises(InvalidInputError, match="rate_hz"):
            time_parameterize([[0, 0, 0], [1, 0, 0]]).sample(rate_hz=0.0)


class TestNeverIntermediatePositions:
    """The community build sends ``intermediate_positions`` to a cloud API: never set it."""

    def test_source_never_names_it(self) -> None:
        # every module of the package: no attribute access and no setattr by that name
        # (prose in docstrings may mention it)
        root = Path(trajectory_module.__file__).parent
        for file in sorted(root.rglob("*.py")):
            tree = ast.parse(file.read_text(encoding="utf-8"))
            for node in ast.walk(tree):
                if isinstance(node, ast.Attribute):
                    assert node.attr != "intermediate_positions", f"{file}:{node.lineno}"
                if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "setattr":
                    args = [a.value for a in node.args if isinstance(a, ast.Constant)]
                    assert "intermediate_positions" not in args, f"{file}:{node.lineno}"
        assert "intermediate_positions" in inspect.getsource(trajectory_module)  # the warning

    def test_not_set_while_planning(self, monkeypatch: pytest.MonkeyPatch) -> None:
        touched: list[str] = []

        class Guarded(ruckig.InputParameter):  # type: ignore[misc]
            def __setattr__(self, name: str, value: object) -> None:
                touched.append(name)
                if name == "intermediate_positions":
                    raise AssertionError("intermediate_positions was set")
                super().__setattr__(name, value)

        monkeypatch.setattr(ruckig, "InputParameter", Guarded)
        traj = time_parameterize([[0, 0, 0], [1, 0, 0], [1, 0, 2.0],
                                  [1 + 0.5 * np.cos(2.0), 0.5 * np.sin(2.0), 2.0]])
        assert traj.duration_s > 0
        assert "target_position" in touched  # the guard really was in the way
        assert "intermediate_positions" not in touched
