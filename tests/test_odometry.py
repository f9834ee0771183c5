"""Simulated wheel odometry: the drift it is told to have, none when told not to."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bridgenav.errors import InvalidInputError
from bridgenav.sim.odometry import OdometryErrors, WheelOdometry
from bridgenav.sim.robot import SimRobot


def _drive(odo: WheelOdometry, bot: SimRobot, commands: list[tuple[float, float, float]]
           ) -> None:
    for v, w, duration in commands:
        for _ in range(round(duration / 0.01)):
            before = bot.pose
            odo.update(before, bot.step(v, w, 0.01))


class TestWheelOdometry:
    @pytest.mark.parametrize("seed", range(4))
    def test_straight_line_drifts_as_configured(self, seed: int) -> None:
        bot = SimRobot([1.0, 2.0, 0.3])
        odo = WheelOdometry(bot.pose, seed=seed)
        _drive(odo, bot, [(0.2, 0.0, 50.0)])            # 10 m
        true, est = bot.pose, odo.pose
        assert np.hypot(*(true[:2] - [1.0, 2.0])) == pytest.approx(10.0, abs=1e-6)
        assert odo.distance_m == pytest.approx(10.0 * (1 + math.copysign(
            0.02, sum(odo.wheel_errors))), abs=0.01)
        assert abs(math.degrees(est[2] - true[2])) == pytest.approx(5.0, abs=0.5)

    def test_turn_in_place_is_off_by_the_scale_error(self) -> None:
        bot = SimRobot([0.0, 0.0, 0.0])
        odo = WheelOdometry(bot.pose, errors=OdometryErrors(noise_m2_per_m=0.0), seed=0)
        _drive(odo, bot, [(0.0, 0.5, math.pi)])          # a half turn
        err = (odo.pose[2] - bot.pose[2]) / bot.pose[2]
        assert abs(err) == pytest.approx(0.02, abs=1e-6)
        # the wheels' differential error rolls the robot a little while it turns
        np.testing.assert_allclose(odo.pose[:2], 0.0, atol=1e-3)

    def test_no_drift_is_the_true_motion(self) -> None:
        rng = np.random.default_rng(5)
        bot = SimRobot([0.5, -0.5, 1.0])
        odo = WheelOdometry(bot.pose, errors=OdometryErrors.none(), seed=3)
        _drive(odo, bot, [(float(v), float(w), 1.0)
                          for v, w in rng.uniform([-0.2, -0.6], [0.2, 0.6], (20, 2))])
        np.testing.assert_allclose(odo.pose, bot.pose, atol=1e-9)

    def test_same_seed_same_drift(self) -> None:
        runs = []
        for seed in (7, 7, 8):
            bot = SimRobot([0.0, 0.0, 0.0])
            odo = WheelOdometry(bot.pose, seed=seed)
            _drive(odo, bot, [(0.2, 0.1, 5.0)])
            runs.append(odo.pose)
        np.testing.assert_array_equal(runs[0], runs[1])
        assert not np.array_equal(runs[0], runs[2])

    @pytest.mark.parametrize("kwargs", [{"scale_error": -0.1}, {"scale_error": 0.6},
                                        {"heading_drift_deg_per_m": math.nan},
                                        {"track_m": 0.0}, {"noise_m2_per_m": 1.0}])
    def test_bad_errors(self, kwargs) -> None:
        with pytest.raises(InvalidInputError, match="OdometryErrors"):
            OdometryErrors(**kwargs)

    def test_bad_poses(self) -> None:
        with pytest.raises(InvalidInputError):
            WheelOdometry([0.0, 0.0])
        odo = WheelOdometry([0.0, 0.0, 0.0])
        with pytest.raises(InvalidInputError):
            odo.update([0.0, 0.0, math.inf], [0.0, 0.0, 0.0])
