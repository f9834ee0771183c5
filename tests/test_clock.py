"""The stack's clock: the wall clock by default, a faster simulated clock when configured."""

from __future__ import annotations

import time

import pydantic
import pytest

from bridgenav.config import (
    MissionSettings,
    MotionControllerSettings,
    PathPlannerSettings,
    RoutePlannerSettings,
    SimClock,
)
from bridgenav.services.clock import Clock
from bridgenav.services.demo import _WALL_BOUNDS, MAX_CLOCK_SCALE, demo_settings, on_clock


def test_default_clock_is_the_wall_clock() -> None:
    clock = Clock()
    assert not clock.simulated
    before = time.time_ns()
    now = clock.now_ns()
    assert before <= now <= time.time_ns()
    assert clock.wall_s(3.0) == 3.0


def test_simulated_clock_runs_scale_times_faster_from_its_epoch() -> None:
    epoch = time.time_ns() - 2_000_000_000  # 2 s of wall time ago
    clock = Clock(SimClock(scale=5.0, epoch_ns=epoch))
    wall = time.time_ns()
    sim = clock.now_ns()
    assert sim - epoch == pytest.approx(5.0 * (wall - epoch), rel=1e-3)
    t0, m0 = time.monotonic(), clock.monotonic()
    time.sleep(0.2)
    assert clock.monotonic() - m0 == pytest.approx(5.0 * (time.monotonic() - t0), rel=0.05)
    assert clock.wall_s(10.0) == 2.0


def test_two_processes_with_the_same_settings_agree() -> None:
    settings = SimClock(scale=4.0, epoch_ns=time.time_ns() - 10**9)
    a, b = Clock(settings), Clock(settings)
    assert abs(a.now_ns() - b.now_ns()) < 4 * 50_000_000  # within 50 ms of wall time


def test_a_simulated_clock_needs_its_epoch() -> None:
    with pytest.raises(pydantic.ValidationError, match="epoch_ns"):
        SimClock(scale=2.0)
    with pytest.raises(pydantic.ValidationError):
        SimClock(scale=0.5, epoch_ns=1)


def test_demo_on_a_clock_gives_every_service_the_clock_and_scales_compute_bounds() -> None:
    settings = demo_settings("truss", 1, "bridge")
    scaled = on_clock(settings, 4.0, 123)
    assert set(scaled) == set(settings)
    for name, values in scaled.items():
        assert values["clock"] == {"scale": 4.0, "epoch_ns": 123}
        for field in _WALL_BOUNDS.get(name, ()):
            assert field in values
    mission = MissionSettings(**scaled["mission"])
    assert mission.route_timeout_s == 4.0 * MissionSettings().route_timeout_s
    # the demo's own value is the one scaled, not the default
    assert mission.services_timeout_s == 4.0 * settings["mission"]["services_timeout_s"]
    # the robot's safety timing is not a compute bound: it stays in simulated seconds
    assert "command_lifetime_s" not in scaled["sim_robot"]
    assert "pose_timeout_s" not in scaled["motion_controller"]


def test_scaled_bounds_stay_within_their_settings_limits_at_the_fastest_clock() -> None:
    scaled = on_clock(demo_settings("grid", 1, "bridge"), MAX_CLOCK_SCALE, 1)
    for name, kind in (("mission", MissionSettings), ("route_planner", RoutePlannerSettings),
                       ("path_planner", PathPlannerSettings),
                       ("motion_controller", MotionControllerSettings)):
        kind(**scaled[name])  # a bound past its limit would raise ValidationError
