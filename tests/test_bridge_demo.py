"""A multi-frame bridge-mode demo with real processes on a simulated clock (issue 10): every
process reads its time from a clock twice as fast as the wall clock
(``clock_scale``, :class:`bridgenav.config.SimClock`), so the simulator integrates, the
controller tracks, commands expire and timeouts run out in simulated seconds, and the safety
checks hold as in real time. The I of seed 9, larger than one view, is inspected frame after
frame with the odometry drifting: every true bar inspected, no foot off the true steel
(judged by the report from every received ``sim/truth_pose``), and the mission's times in
simulated seconds."""

from __future__ import annotations

import io
import time
from pathlib import Path

import pytest

from bridgenav.services.demo import run_demo
from bridgenav.sim.mission import lower_bound_s
from bridgenav.sim.structures import make_structure

pytestmark = [pytest.mark.integration, pytest.mark.mission]

#: At 4x on CI's two loaded cores a 125 ms stall of the pose stream (the controller's 0.5 s
#: timeout) aborted routes, and one mission ended a bar short; at 2x a stall must last 250 ms.
SCALE = 2.0
SHAPE, SEED = "I", 9  # the chaos test's I: three frames or more from its entry pose


@pytest.mark.timeout(400)
def test_a_multi_frame_mission_on_a_simulated_clock(tmp_path: Path) -> None:
    out = io.StringIO()
    t0 = time.monotonic()
    result = run_demo(shape=SHAPE, seed=SEED, mode="bridge", door="tcp/127.0.0.1:7447",
                      free_port=True, timeout_s=300.0, workdir=tmp_path, progress=out,
                      clock_scale=SCALE)
    wall_s = time.monotonic() - t0
    log = out.getvalue()
    m = result["mission"]
    assert m["state"] == "done", log[-4000:]
    cov = result["coverage"]
    assert cov["truth_bars_inspected"] == cov["truth_bars_total"] == 5, cov["truth"]
    assert cov["perceived_bars_inspected"] == cov["perceived_bars_total"] == 5, cov
    assert cov["unreachable"] == []
    assert result["off_steel_poses"] == 0
    assert result["success"] is True
    assert m["frames"] >= 2, m
    # the report's lower bound is the structure's, and the ratio the mission time over it
    assert m["lower_bound_s"] == pytest.approx(
        lower_bound_s(make_structure(SHAPE, seed=SEED)), abs=1e-3)
    assert m["ratio"] == pytest.approx(m["time_s"] / m["lower_bound_s"], rel=1e-3)
    # simulated seconds: the mission took more of them than the whole demo took wall time,
    # start-up included (and every process was on that clock: a driver on a clock ahead of
    # its controller's finds every command expired, and the robot would not have moved)
    assert m["time_s"] > 1.2 * wall_s, (m["time_s"], wall_s)
    # with the localizer correcting the drift on the simulated clock's frames
    loc = result["localisation"]
    assert loc["max_position_error_m"] < 0.04, loc
    assert "simulated clock x2" in log.splitlines()[0]
    assert "frontiers left" in log
