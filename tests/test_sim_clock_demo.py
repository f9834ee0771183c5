"""The demo with real processes on a simulated clock (issue 10): every process reads its time
from a clock twice as fast as the wall clock (``clock_scale``,
:class:`bridgenav.config.SimClock`), so the simulator integrates, the controller tracks,
commands expire and timeouts run out in simulated seconds, and the safety checks hold as in
real time. The demo's T, odometry drifting: every bar inspected (perceived and true), no foot
off the true steel (judged by the report from every received ``sim/truth_pose``), and the
mission's times in simulated seconds.

The multi-frame I of the chaos test ran here first: on CI's two loaded cores it once put a
foot off the steel at a bar's end at 2x (it passed at 2x on a quiet machine and beside a
benchmark, and at 4x on a quiet machine), so it stays a measurement
(``bridgenav demo --shape I --seed 9 --mode bridge --clock-scale 2``)."""

from __future__ import annotations

import io
import re
import time
from pathlib import Path

import pytest

from bridgenav.services.demo import run_demo
from bridgenav.sim.mission import lower_bound_s
from bridgenav.sim.structures import make_structure

pytestmark = [pytest.mark.integration, pytest.mark.mission]

SCALE = 2.0


@pytest.mark.timeout(300)
def test_the_demo_on_a_simulated_clock(tmp_path: Path) -> None:
    out = io.StringIO()
    t0 = time.monotonic()
    result = run_demo(shape="T", seed=1, door="tcp/127.0.0.1:7447", free_port=True,
                      timeout_s=200.0, workdir=tmp_path, progress=out, clock_scale=SCALE)
    wall_s = time.monotonic() - t0
    log = out.getvalue()
    m = result["mission"]
    assert m["state"] == "done", log[-4000:]
    cov = result["coverage"]
    assert cov["truth_bars_inspected"] == cov["truth_bars_total"] == 3, cov["truth"]
    assert cov["perceived_bars_inspected"] == cov["perceived_bars_total"] == 3, cov
    assert cov["unreachable"] == []
    assert result["off_steel_poses"] == 0
    assert result["success"] is True
    # the report's lower bound is the structure's, and the ratio the mission time over it
    assert m["lower_bound_s"] == pytest.approx(lower_bound_s(make_structure("T", seed=1)),
                                               abs=1e-3)
    assert m["ratio"] == pytest.approx(m["time_s"] / m["lower_bound_s"], rel=1e-3)
    # simulated seconds: from the goal to done the mission took more of them than the wall
    # time from the processes being live to the end of the demo (and every process was on
    # that clock: a driver on a clock ahead of its controller's finds every command expired,
    # and the robot would not have moved)
    live = re.search(r"\[\s*([\d.]+) s\] all \d+ processes live", log)
    assert live is not None, log[:2000]
    assert m["time_s"] > 1.3 * (wall_s - float(live.group(1))), (m["time_s"], wall_s, log)
    loc = result["localisation"]
    assert loc["max_position_error_m"] < 0.04, loc
    assert "simulated clock x2" in log.splitlines()[0]
