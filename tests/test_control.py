"""Tests for bridgenav.control (Kanayama tracker) and bridgenav.sim.robot (unicycle)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bridgenav.control import (
    SupervisionLimits,
    TrackingController,
    TrackingGains,
    predict_pose,
    supervise,
    tracking_error,
)
from bridgenav.errors import InvalidInputError
from bridgenav.robot import RobotModel
from bridgenav.sim.robot import SimRobot
from bridgenav.trajectory import TrajectoryState, time_parameterize

ROBOT = RobotModel()


def state(x: float, y: float, yaw: float, v: float = 0.0, w: float = 0.0) -> TrajectoryState:
    return TrajectoryState(0.0, x, y, yaw, v, w, 0.0, 0.0)


def run(traj, start, *, slip: float = 1.0, noise: float = 0.0, seed: int = 0):
    bot = SimRobot(start, slip_v=slip, slip_omega=slip, noise_v_mps=noise,
                   noise_omega_radps=2 * noise, seed=seed)
    ctl = TrackingController(ROBOT)
    errs, cmds = [], []
    n = int(np.ceil((traj.duration_s + 1.0) / 0.02))
    for k in range(n):
        v, w = ctl.command(traj.at_time(k * 0.02), bot.pose)
        cmds.append((v, w))
        p = bot.step(v, w, 0.02)
        ref = traj.at_time((k + 1) * 0.02)
        errs.append(np.hypot(ref.x_m - p[0], ref.y_m - p[1]))
    return bot.pose, np.array(errs), np.array(cmds)


class TestTrackingError:
    def test_frames(self) -> None:
        assert tracking_error([0.0, 1.0, 0.0], [0.0, 0.0, np.pi / 2]) == pytest.approx(
            (1.0, 0.0, -np.pi / 2))
        ex, ey, eyaw = tracking_error([1.0, 1.0, 0.1], [1.0, 0.0, 0.0])
        assert (ex, ey, eyaw) == pytest.approx((0.0, 1.0, 0.1))


class TestTrackingController:
    def test_feedforward_when_on_the_reference(self) -> None:
        ctl = TrackingController(ROBOT)
        ctl.reset(0.15, 0.0)
        assert ctl.command(state(1.0, 2.0, 0.4, 0.15, 0.0), [1.0, 2.0, 0.4]) == pytest.approx(
            (0.15, 0.0))
        ctl.reset(0.0, 0.3)
        assert ctl.command([1.0, 2.0, 0.4, 0.0, 0.3], [1.0, 2.0, 0.4]) == pytest.approx(
            (0.0, 0.3))

    def test_feedback_signs(self) -> None:
        ctl = TrackingController(ROBOT)
        ctl.reset(0.1, 0.0)
        v, _ = ctl.command(state(0.05, 0.0, 0.0, 0.1), [0.0, 0.0, 0.0])  # behind: speed up
        assert v > 0.1
        ctl.reset(0.1, 0.0)
        _, w = ctl.command(state(0.0, 0.02, 0.0, 0.1), [0.0, 0.0, 0.0])  # right of it: turn left
        assert w > 0
        ctl.reset(-0.1, 0.0)
        _, w = ctl.command(state(0.0, 0.02, 0.0, -0.1), [0.0, 0.0, 0.0])  # in reverse: right
        assert w < 0
        ctl.reset(0.0, 0.0)
        _, w = ctl.command(state(0.0, 0.0, 0.05), [0.0, 0.0, 0.0])  # turning in place
        assert w > 0

    def test_saturation_and_rate_limit(self) -> None:
        ctl = TrackingController(ROBOT, rate_hz=50.0)
        v, w = ctl.command(state(5.0, 5.0, 3.0, 0.2, 0.6), [0.0, 0.0, 0.0])
        assert abs(v) <= ROBOT.max_accel_mps2 / 50 + 1e-12
        assert abs(w) <= ROBOT.max_yaw_accel_radps2 / 50 + 1e-12
        for _ in range(200):
            v, w = ctl.command(state(5.0, 5.0, 3.0, 0.2, 0.6), [0.0, 0.0, 0.0])
            assert abs(v) <= ROBOT.max_speed_mps + 1e-12
            assert abs(w) <= ROBOT.max_yaw_rate_radps + 1e-12
        assert abs(v) == pytest.approx(ROBOT.max_speed_mps)

    @pytest.mark.parametrize("direction", [1.0, -1.0])
    def test_converges_from_an_offset(self, direction: float) -> None:
        traj = time_parameterize([[0.0, 0.0, 0.0], [direction * 1.5, 0.0, 0.0]])
        end, errs, cmds = run(traj, [0.0, 0.02, 0.03])
        assert errs[:10].max() > 0.015  # it did start off the reference
        assert np.hypot(end[0] - direction * 1.5, end[1]) < 0.003
        assert abs(end[2]) < 0.01
        assert np.abs(cmds[:, 0]).max() <= ROBOT.max_speed_mps

    def test_tracks_turns_and_moves_with_slip_and_noise(self) -> None:
        poses = [[0, 0, 0], [1.0, 0, 0], [1.0, 0, np.pi / 2], [1.0, 0.8, np.pi / 2],
                 [1.0, 0.8, -np.pi / 2], [1.0, 0.3, -np.pi / 2]]
        traj = time_parameterize(poses, limit_fraction=0.9)
        end, errs, _ = run(traj, poses[0], slip=0.95, noise=0.005, seed=1)
        assert errs.max() < 0.03
        assert np.hypot(end[0] - 1.0, end[1] - 0.3) < 0.01

    def test_bad_input(self) -> None:
        with pytest.raises(InvalidInputError, match="reference"):
            TrackingController(ROBOT).command([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        with pytest.raises(InvalidInputError, match="rate_hz"):
            TrackingController(ROBOT, rate_hz=0.0)
        with pytest.raises(InvalidInputError, match="k_x"):
            TrackingGains(k_x=-1.0)


class TestPredictPose:
    @pytest.mark.parametrize(("v", "omega"), [(0.2, 0.0), (0.1, 0.5), (0.0, -0.6), (-0.15, 0.3)])
    def test_it_is_where_the_simulated_robot_gets(self, v: float, omega: float) -> None:
        start = [1.0, -2.0, 0.7]
        assert predict_pose(start, v, omega, 0.4) == pytest.approx(
            SimRobot(start).step(v, omega, 0.4), abs=1e-9)

    def test_no_time_no_motion(self) -> None:
        assert predict_pose([1.0, 2.0, 3.0], 0.2, 0.6, 0.0).tolist() == [1.0, 2.0, 3.0]


class TestSimRobot:
    def test_straight_and_arc(self) -> None:
        bot = SimRobot([1.0, 1.0, np.pi / 2])
        assert bot.step(0.2, 0.0, 1.0) == pytest.approx([1.0, 1.2, np.pi / 2])
        bot = SimRobot([0.0, 0.0, 0.0])
        p = bot.step(0.1, 0.5, 2.0)  # radius 0.2, angle 1 rad
        assert p == pytest.approx([0.2 * np.sin(1.0), 0.2 * (1 - np.cos(1.0)), 1.0])
        assert bot.time_s == pytest.approx(2.0)

    def test_turn_in_place_and_reverse(self) -> None:
        bot = SimRobot([0.0, 0.0, 0.0])
        bot.step(0.0, -0.6, 1.0)
        assert bot.pose == pytest.approx([0.0, 0.0, -0.6])
        bot.step(-0.1, 0.0, 1.0)
        assert bot.pose == pytest.approx([-0.1 * np.cos(0.6), 0.1 * np.sin(0.6), -0.6])

    def test_slip_scales_the_motion(self) -> None:
        bot = SimRobot([0.0, 0.0, 0.0], slip_v=0.9, slip_omega=0.8)
        bot.step(0.2, 0.0, 1.0)
        bot.step(0.0, 0.5, 1.0)
        assert bot.pose == pytest.approx([0.18, 0.0, 0.4])

    def test_noise_is_seeded(self) -> None:
        def final(seed: int) -> np.ndarray:
            bot = SimRobot([0.0, 0.0, 0.0], noise_v_mps=0.01, noise_omega_radps=0.02, seed=seed)
            for _ in range(100):
                bot.step(0.1, 0.0, 0.02)
            return bot.pose
        assert np.array_equal(final(3), final(3))
        assert not np.array_equal(final(3), final(4))
        assert abs(final(3)[0] - 0.2) < 0.01  # zero-mean

    def test_sub_steps_resolve_fast_turns(self) -> None:
        # one 0.5 s step of a fast arc: exact integration lands on the circle
        bot = SimRobot([0.0, 0.0, 0.0], rate_hz=100.0)
        p = bot.step(0.2, 0.6, 0.5)
        r = 0.2 / 0.6
        assert p == pytest.approx([r * np.sin(0.3), r * (1 - np.cos(0.3)), 0.3])

    @pytest.mark.parametrize(("kw", "match"), [
        ({"rate_hz": 50.0}, "rate_hz"), ({"slip_v": 0.0}, "slip_v"),
        ({"noise_v_mps": -1.0}, "noise_v_mps"), ({"pose": [0.0, 0.0]}, "pose"),
    ])
    def test_bad_construction(self, kw: dict, match: str) -> None:
        pose = kw.pop("pose", [0.0, 0.0, 0.0])
        with pytest.raises(InvalidInputError, match=match):
            SimRobot(pose, **kw)

    def test_bad_step(self) -> None:
        bot = SimRobot([0.0, 0.0, 0.0])
        with pytest.raises(InvalidInputError, match="finite"):
            bot.step(np.nan, 0.0, 0.02)
        with pytest.raises(InvalidInputError, match="dt_s"):
            bot.step(0.1, 0.0, -0.02)


class TestSupervise:
    """Tracking supervision (done / abort / settle), moved here from the motion controller."""

    REF = TrajectoryState(5.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    # the reference stands at the end throughout: a wide error bound keeps these tests on
    # the other rules
    LIMITS = SupervisionLimits(pose_timeout_s=0.5, goal_tolerance_m=0.03, settle_s=3.0,
                               max_error_m=1.0)

    def _at(self, elapsed_s: float, pose, age_s: float = 0.01,
            limits: SupervisionLimits | None = None):
        return supervise(elapsed_s=elapsed_s, duration_s=5.0, pose=pose, pose_age_s=age_s,
                         reference=self.REF, final_xy=[1.0, 0.0], limits=limits or self.LIMITS)

    def test_a_robot_far_from_the_reference_aborts(self) -> None:
        tight = SupervisionLimits(max_error_m=0.08)
        assert self._at(2.0, [0.93, 0.0, 0.0], limits=tight).state == "tracking"
        v = self._at(2.0, [0.9, 0.05, 0.0], limits=tight)
        assert v.state == "aborted" and "off the checked path" in v.reason
        assert v.error_m == pytest.approx(math.hypot(0.1, 0.05))
        # within tolerance of the end after it: done, whatever the bound
        assert self._at(5.5, [0.98, 0.0, 0.0], limits=tight).state == "done"

    def test_tracking_until_the_end(self) -> None:
        v = self._at(2.0, [0.5, 0.0, 0.0])
        assert v.state == "tracking" and v.reason == ""
        assert v.error_m == pytest.approx(0.5) and v.to_end_m == pytest.approx(0.5)

    def test_done_within_tolerance_after_the_end(self) -> None:
        assert self._at(4.99, [1.0, 0.0, 0.0]).state == "tracking"  # not before the end
        v = self._at(5.5, [0.98, 0.0, 0.0])
        assert v.state == "done" and "0.020 m from the last pose" in v.reason

    def test_settle_then_abort(self) -> None:
        assert self._at(7.9, [0.9, 0.0, 0.0]).state == "tracking"
        v = self._at(8.0, [0.9, 0.0, 0.0])
        assert v.state == "aborted" and "not reached within 3 s" in v.reason

    @pytest.mark.parametrize(("pose", "age"), [(None, math.inf), ([1.0, 0.0, 0.0], 0.51)])
    def test_stale_or_missing_pose_aborts(self, pose, age: float) -> None:
        v = self._at(1.0, pose, age)
        assert v.state == "aborted" and v.reason.startswith("no pose for")

    def test_bad_limits(self) -> None:
        with pytest.raises(InvalidInputError, match="settle_s"):
            SupervisionLimits(settle_s=-1.0)
        with pytest.raises(InvalidInputError, match="max_error_m"):
            SupervisionLimits(max_error_m=math.nan)
