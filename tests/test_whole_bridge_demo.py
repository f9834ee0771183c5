"""A whole-bridge mission end to end (issue 10): the truss, larger than any one view,
inspected frame after frame by real processes over Zenoh on loopback, odometry
drifting, on a simulated clock four times as fast as the wall clock
(:class:`bridgenav.config.SimClock`: every process reads its time from it, so the simulator
integrates, the controller tracks, commands expire and timeouts run out in simulated seconds,
and the safety checks hold as in real time).

It is judged as ``bridgenav demo --shape truss`` judges it: the mission DONE, every bar it
perceived and every true bar inspected (the inspection rule on the truth graph, from the
executed poses), and no foot off the true steel in any ``sim/truth_pose`` the observer
received. It takes 4 to 7 minutes, which would take ``make test`` past its 15-minute budget
on CI's two cores (measured: 16.5 minutes with it), so it is marked ``long`` and run by
``make test-long``. The grid is not here: on this 4x clock it failed twice (30/33 and 31/33
bars, the rest reported unreachable) before legs that fail near the frontier stopped short;
since then it was done in 2 of 3 runs (33/33), and the third was done with 32/33 true bars
(a bar's free end perceived as part of its junction, so no route went there), so it is measured by
``bridgenav demo --shape grid`` (issue 10's note).
"""

from __future__ import annotations

import io
import time
from pathlib import Path

import pytest
from _demo_run import assert_on_the_clock

from bridgenav.services.demo import run_demo
from bridgenav.services.launcher import free_door

pytestmark = [pytest.mark.integration, pytest.mark.mission, pytest.mark.long]

SCALE = 4.0


@pytest.mark.timeout(1500)
def test_the_truss_is_inspected_completely_frame_after_frame(tmp_path: Path) -> None:
    shape, bars = "truss", 25
    out = io.StringIO()
    t0 = time.monotonic()
    result = run_demo(shape=shape, seed=1, door=free_door(), timeout_s=1200.0,
                      workdir=tmp_path, progress=out, clock_scale=SCALE)
    wall_s = time.monotonic() - t0
    log = out.getvalue()
    m, cov = result["mission"], result["coverage"]
    assert m["state"] == "done", log[-6000:]
    assert m["frames"] > 5, m                      # frame after frame, not one view
    assert cov["perceived_bars_inspected"] == cov["perceived_bars_total"], cov
    assert cov["truth_bars_inspected"] == cov["truth_bars_total"] == bars, cov
    assert result["poses_checked"] > 1000, result["poses_checked"]
    assert result["off_steel_poses"] == 0
    assert result["success"] is True
    assert_on_the_clock(result, log, wall_s, shape=shape, seed=1, more_than=2.0)
    assert "simulated clock x4" in log.splitlines()[0]
