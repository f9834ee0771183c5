"""The stack's clock: the wall clock by default, a faster simulated clock when configured,
and the demo's settings for a stack on such a clock."""

from __future__ import annotations

import time

import pydantic
import pytest

from bridgenav.config import (
    MissionSettings,
    MotionControllerSettings,
    SimClock,
    SimRobotSettings,
)
from bridgenav.services.clock import Clock
from bridgenav.services.demo import (
    _WALL_BOUNDS,
    MAX_CLOCK_SCALE,
    DemoError,
    demo_settings,
    on_clock,
)


class _Wall:
    """A wall clock the test sets: ``time.time_ns`` and ``time.monotonic`` read it."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, now_ns: int) -> None:
        self.now_ns = now_ns
        monkeypatch.setattr(time, "time_ns", lambda: self.now_ns)
        monkeypatch.setattr(time, "monotonic", lambda: self.now_ns / 1e9)


def test_default_clock_is_the_wall_clock(monkeypatch: pytest.MonkeyPatch) -> None:
    wall = _Wall(monkeypatch, 1_800_000_000_000_000_000)
    clock = Clock()
    assert not clock.simulated
    assert clock.now_ns() == wall.now_ns
    assert clock.monotonic() == wall.now_ns / 1e9
    assert clock.wall_s(3.0) == 3.0


def test_simulated_clock_runs_scale_times_faster_from_its_epoch(
        monkeypatch: pytest.MonkeyPatch) -> None:
    epoch = 1_800_000_000_000_000_000
    wall = _Wall(monkeypatch, epoch)
    clock = Clock(SimClock(scale=5.0, epoch_ns=epoch))
    assert clock.simulated and clock.now_ns() == epoch  # the two agree at the epoch
    m0 = clock.monotonic()
    wall.now_ns += 2_000_000_000  # 2 s of wall time
    assert clock.now_ns() == epoch + 10_000_000_000
    assert clock.monotonic() - m0 == pytest.approx(10.0)
    assert clock.wall_s(10.0) == 2.0


def test_a_simulated_clock_needs_its_epoch() -> None:
    with pytest.raises(pydantic.ValidationError, match="epoch_ns"):
        SimClock(scale=2.0)
    with pytest.raises(pydantic.ValidationError):
        SimClock(scale=0.5, epoch_ns=1)


def test_on_a_clock_every_service_gets_it_and_the_compute_bounds_grow() -> None:
    settings = demo_settings("truss", 1, "bridge")
    scaled = on_clock(settings, 4.0, 123)
    assert set(scaled) == set(settings)
    defaults = {"mission": MissionSettings(), "motion_controller": MotionControllerSettings()}
    for name, values in scaled.items():
        assert values["clock"] == {"scale": 4.0, "epoch_ns": 123}
        for field in _WALL_BOUNDS.get(name, ()):
            given = settings[name].get(field)
            if given is None and name in defaults:
                given = getattr(defaults[name], field)
            if given is not None:
                assert values[field] == pytest.approx(4.0 * given), (name, field)
    # the demo's own value is the one scaled, not the default
    assert scaled["mission"]["services_timeout_s"] == 4.0 * settings["mission"][
        "services_timeout_s"]
    # the robot's safety timing is not a compute bound: it stays in simulated seconds
    assert "command_lifetime_s" not in scaled["sim_robot"]
    assert "pose_timeout_s" not in scaled["motion_controller"]


def test_on_a_clock_the_costly_rates_drop_to_their_floors() -> None:
    settings = demo_settings("truss", 1, "bridge")
    sim, ctl = SimRobotSettings(), MotionControllerSettings()
    at2 = on_clock(settings, 2.0, 1)
    assert at2["sim_robot"]["step_rate_hz"] == sim.step_rate_hz / 2  # 200 -> 100 Hz
    assert at2["sim_robot"]["pose_rate_hz"] == sim.pose_rate_hz / 2  # 50 -> 25 Hz
    assert at2["motion_controller"]["control_rate_hz"] == ctl.control_rate_hz / 2
    assert at2["sim_robot"]["cloud_rate_hz"] == 0.5  # the demo's 1 Hz, halved
    at8 = on_clock(settings, 8.0, 1)
    assert at8["sim_robot"]["step_rate_hz"] == 100.0  # floors
    assert at8["sim_robot"]["pose_rate_hz"] == 20.0
    assert at8["motion_controller"]["control_rate_hz"] == 20.0
    assert at8["sim_robot"]["cloud_rate_hz"] == 0.5


def test_scaled_bounds_stay_within_their_limits_at_the_fastest_clock() -> None:
    on_clock(demo_settings("grid", 1, "bridge"), MAX_CLOCK_SCALE, 1)  # validates each


def test_an_override_too_large_for_the_clock_is_a_clear_error() -> None:
    settings = demo_settings("truss", 1, "bridge")
    settings["mission"]["services_timeout_s"] = 600.0  # x10 is past its 3600 s limit
    with pytest.raises(DemoError, match="mission's settings on a clock x10"):
        on_clock(settings, 10.0, 1)
