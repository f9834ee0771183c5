"""The driver's gate and the controller's path check (bridgenav.safety)."""

from __future__ import annotations

import math
import re
import time

import numpy as np
import pytest
import shapely

from bridgenav.errors import InvalidInputError
from bridgenav.pibc import poses_safe, prepare_steel
from bridgenav.robot import RobotModel
from bridgenav.safety import (
    CommandRefusedError,
    PathBounds,
    UnsafePathError,
    admit_command,
    check_path,
    step_keeps_feet_on,
)

ROBOT = RobotModel()
BAR = shapely.box(0.0, -0.3, 3.0, 0.3)
REGION = prepare_steel(BAR)


class TestAdmitCommand:
    def test_far_future_expiry_counts_from_receipt(self) -> None:
        a = admit_command(0.1, 0.2, stamp_ns=1_000, expires_ns=2**62, received_ns=5_000,
                          robot=ROBOT)
        assert a.deadline_ns == 5_000 + 250_000_000
        assert (a.v_mps, a.omega_radps, a.clamped) == (0.1, 0.2, False)
        assert "capped at 0.25 s from receipt" in a.reason
        assert a.is_fresh(a.deadline_ns) and not a.is_fresh(a.deadline_ns + 1)

    def test_short_ttl_is_kept_and_never_past_the_absolute_expiry(self) -> None:
        a = admit_command(0.1, 0.0, stamp_ns=0, expires_ns=100, received_ns=50, robot=ROBOT)
        assert a.deadline_ns == 100  # received + ttl would be 150
        b = admit_command(0.1, 0.0, stamp_ns=0, expires_ns=10**9, received_ns=10**9,
                          robot=ROBOT, lifetime_s=0.1)
        assert b.deadline_ns == 10**9

    @pytest.mark.parametrize(("v", "w", "want", "match"), [
        (1.5, 0.0, (0.2, 0.0), r"\|v\| 1.5 > 0.2"),
        (-1.5, 9.0, (-0.2, 0.6), r"\|omega\| 9 > 0.6"),
        (0.0, -1e300, (0.0, -0.6), r"\|omega\|"),
    ])
    def test_clamped_to_the_limits(self, v: float, w: float, want: tuple, match: str) -> None:
        a = admit_command(v, w, stamp_ns=0, expires_ns=10, received_ns=0, robot=ROBOT)
        assert (a.v_mps, a.omega_radps) == want and a.clamped
        assert re.search(match, a.reason)

    @pytest.mark.parametrize(("kw", "match"), [
        ({"v_mps": math.nan}, "non-finite"),
        ({"omega_radps": math.inf}, "non-finite"),
        ({"expires_ns": 5, "stamp_ns": 10}, "before the stamp"),
        ({"received_ns": 11}, "expired on receipt"),
    ])
    def test_refused(self, kw: dict, match: str) -> None:
        args = {"v_mps": 0.1, "omega_radps": 0.0, "stamp_ns": 0, "expires_ns": 10,
                "received_ns": 0, "robot": ROBOT, **kw}
        with pytest.raises(CommandRefusedError, match=match):
            admit_command(**args)

    def test_bad_lifetime(self) -> None:
        with pytest.raises(InvalidInputError, match="lifetime_s"):
            admit_command(0.0, 0.0, stamp_ns=0, expires_ns=1, received_ns=0, robot=ROBOT,
                          lifetime_s=0.0)


class TestStepKeepsFeetOn:
    @pytest.mark.parametrize(("pose", "v", "w", "ok"), [
        ((1.5, 0.0, 0.0), 0.2, 0.0, True),
        ((2.705, 0.0, 0.0), 0.2, 0.0, False),  # front foot 5 mm from the end, 1 cm step
        ((2.705, 0.0, 0.0), -0.2, 0.0, True),  # backing away is fine
        ((1.5, 0.0, 0.0), 0.0, 0.6, False),  # a turn in place on a 0.6 m bar sweeps off
        ((1.5, 0.15, 0.0), 0.0, 0.0, True),  # standing still is always allowed
    ])
    def test_next_step(self, pose, v: float, w: float, ok: bool) -> None:
        dt = 0.05 if w == 0 else 2.0
        assert step_keeps_feet_on(REGION, pose, v, w, dt, ROBOT) is ok

    def test_a_robot_partly_off_its_map_may_move_back_but_not_further(self) -> None:
        pose = (2.8, 0.0, 0.0)  # front foot partly beyond x = 3
        assert not poses_safe(REGION, [pose], ROBOT)[0]
        assert step_keeps_feet_on(REGION, pose, -0.2, 0.0, 0.05, ROBOT)
        assert not step_keeps_feet_on(REGION, (2.6, 0.0, 0.0), 0.2, 0.0, 1.0, ROBOT)

    def test_no_map_checks_nothing(self) -> None:
        assert step_keeps_feet_on(None, (100.0, 0.0, 0.0), 0.2, 0.0, 0.05, ROBOT)

    def test_arc_integration(self) -> None:
        # a quarter circle of radius 0.5 m ends where the exact arc does, on a wide plate
        plate = prepare_steel(shapely.box(-5, -5, 5, 5))
        assert step_keeps_feet_on(plate, (0.0, 0.0, 0.0), 0.5 * 0.6, 0.6, math.pi / 2 / 0.6,
                                  ROBOT)

    def test_bad_step(self) -> None:
        with pytest.raises(InvalidInputError, match="bad step"):
            step_keeps_feet_on(REGION, (1.0, 0.0, 0.0), math.nan, 0.0, 0.05, ROBOT)


class TestCheckPath:
    def test_a_good_path(self) -> None:
        chk = check_path([[0.5, 0, 0], [2.5, 0, 0], [2.5, 0, 0.1]], robot=ROBOT, steel=BAR,
                         current_pose=[0.55, 0.0, 0.0])
        assert chk.length_m == pytest.approx(2.0)
        assert chk.turning_rad == pytest.approx(0.1)
        assert chk.n_checked > 200
        assert chk.min_duration_s == pytest.approx(2.0 / 0.2 + 0.1 / 0.6)

    @pytest.mark.parametrize(("poses", "match"), [
        ([[0.5, 0, 0], [1e15, 0, 0]], "segment 0 is 1e[+]15 m long"),
        ([[0.5, 0, 0], [0.5, 0, 1e9]], "a yaw of 1e[+]09 rad"),
        ([[0.5, 0, 0], [0.5, 0, 600.0]], "600 rad of turning"),
        ([[0.5, 0, 0], [40.0, 0, 0]], "densified poses put a foot off the robot's steel"),
        ([[0.5, 0, 0], [0.5, 0, np.nan]], "NaN"),
        (np.tile([1.0, 0.0, 0.0], (20_001, 1)), "20001 poses"),
        ([[0.5, 0, 0]] + [[2.5, 0, 0], [0.5, 0, 0]] * 80, "m long"),
    ])
    def test_refused(self, poses, match: str) -> None:
        with pytest.raises(UnsafePathError, match=match):
            check_path(poses, robot=ROBOT, steel=BAR)

    def test_duration_bound(self) -> None:
        with pytest.raises(UnsafePathError, match="needs at least 20 s"):
            check_path([[0.5, 0, 0], [2.5, 0, 0], [0.5, 0, 0]], robot=ROBOT, steel=BAR,
                       bounds=PathBounds(max_duration_s=10.0))

    def test_start_must_be_at_the_robot(self) -> None:
        with pytest.raises(UnsafePathError, match=r"starts 1\.000 m from the robot"):
            check_path([[1.5, 0, 0], [2.5, 0, 0]], robot=ROBOT, steel=BAR,
                       current_pose=[0.5, 0.0, 0.0])

    def test_hostile_paths_are_refused_cheaply(self) -> None:
        # the bounds come before any densification: a 1e15 m segment or a 1e9 rad yaw costs
        # what checking two poses costs (generous bound, not a benchmark)
        t0 = time.perf_counter()
        for bad in ([[0.5, 0, 0], [1e15, 0, 0]], [[0.5, 0, 0], [0.5, 0, 1e9]]):
            with pytest.raises(UnsafePathError):
                check_path(bad, robot=ROBOT, steel=BAR)
        assert time.perf_counter() - t0 < 0.5
