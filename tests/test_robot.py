"""Tests for bridgenav.robot: feet geometry, limits, vectorised footprint corners."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from bridgenav.errors import InvalidInputError
from bridgenav.robot import RobotModel, as_poses


class TestRobotModel:
    def test_design_defaults(self) -> None:
        r = RobotModel()
        assert (r.foot_spacing_m, r.foot_length_m, r.foot_width_m) == (0.40, 0.18, 0.22)
        assert (r.max_speed_mps, r.max_yaw_rate_radps, r.max_accel_mps2, r.max_jerk_mps3) == (
            0.2, 0.6, 0.3, 1.5)
        assert r.body_length_m == pytest.approx(0.58)
        assert r.sweep_radius_m == pytest.approx(np.hypot(0.29, 0.11))

    @pytest.mark.parametrize("field", ["foot_width_m", "max_speed_mps", "max_yaw_jerk_radps3"])
    @pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf")])
    def test_bad_values_raise(self, field: str, value: float) -> None:
        with pytest.raises(InvalidInputError, match=field):
            RobotModel(**{field: value})

    def test_overlapping_feet_raise(self) -> None:
        with pytest.raises(InvalidInputError, match="overlap"):
            RobotModel(foot_spacing_m=0.1, foot_length_m=0.18)


class TestFootprintCorners:
    def test_known_corners_at_origin(self) -> None:
        c = RobotModel().footprint_corners([0.0, 0.0, 0.0])[0]
        assert c.shape == (8, 2)
        assert c[:4].min(axis=0) == pytest.approx([-0.29, -0.11])
        assert c[:4].max(axis=0) == pytest.approx([-0.11, 0.11])
        assert c[4:].min(axis=0) == pytest.approx([0.11, -0.11])
        assert c[4:].max(axis=0) == pytest.approx([0.29, 0.11])

    def test_rotation_quarter_turn(self) -> None:
        c0 = RobotModel().footprint_corners([1.0, 2.0, 0.0])[0] - [1.0, 2.0]
        c1 = RobotModel().footprint_corners([1.0, 2.0, np.pi / 2])[0] - [1.0, 2.0]
        assert c1 == pytest.approx(np.column_stack([-c0[:, 1], c0[:, 0]]))

    @pytest.mark.parametrize("seed", range(3))
    def test_vectorised_matches_one_by_one(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        poses = np.column_stack([rng.uniform(-5, 5, (50, 2)), rng.uniform(-7, 7, 50)])
        robot = RobotModel()
        all_at_once = robot.footprint_corners(poses)
        one_by_one = np.stack([robot.footprint_corners(p)[0] for p in poses])
        assert all_at_once.shape == (50, 8, 2)
        assert all_at_once == pytest.approx(one_by_one)

    def test_feet_area_and_front_foot_forward(self) -> None:
        robot = RobotModel()
        feet = robot.footprint([0.0, 0.0, 0.3])
        assert feet.area == pytest.approx(2 * 0.18 * 0.22)
        front = shapely.Polygon(robot.footprint_corners([0.0, 0.0, 0.3])[0, 4:])
        assert np.dot([front.centroid.x, front.centroid.y], [np.cos(0.3), np.sin(0.3)]) == (
            pytest.approx(0.2))


class TestAsPoses:
    @pytest.mark.parametrize("bad", [[1.0, 2.0], [[1.0, 2.0, 3.0, 4.0]], [[np.nan, 0.0, 0.0]],
                                     "abc"])
    def test_bad_poses_raise(self, bad: object) -> None:
        with pytest.raises(InvalidInputError, match="poses"):
            as_poses(bad)
