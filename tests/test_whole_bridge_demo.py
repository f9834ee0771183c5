"""Whole-bridge missions end to end (issue 10): the truss and the grid, larger than any one
view, inspected frame after frame by real processes over Zenoh on loopback, odometry
drifting, on a simulated clock four times as fast as the wall clock
(:class:`bridgenav.config.SimClock`: every process reads its time from it, so the simulator
integrates, the controller tracks, commands expire and timeouts run out in simulated seconds,
and the safety checks hold as in real time).

Each is judged as ``bridgenav demo --shape truss|grid`` judges it: the mission DONE, every bar
it perceived and every true bar inspected (the inspection rule on the truth graph, from the
executed poses), and no foot off the true steel in any ``sim/truth_pose`` the observer
received.

Both are marked ``long`` and run by ``make test-long`` (one after the other, 11 to 18
minutes), not by ``make test``: the truss takes 4-7 minutes and the grid 7-11 on a quiet
machine, and the suite's ``mission`` group already holds one of CI's two cores for nine
minutes. Measured with the truss: in that group ``make test`` took 16.5 minutes; left out of
it, on the other worker beside it, 13.8 minutes (the truss 413 s of it), too near the
15-minute budget to keep. On a clock eight times faster it fits the time but not yet the
reliability: beside the group (12.1 minutes in all) the truss was done after 49 frames, 40
routes aborted by the controller's 0.5 s pose timeout (62 ms of wall time); last in the
group, with the other worker idle, it failed twice in two suites (stranded in a junction,
since mended in the planner; no path from a chord into its junction, not yet), while alone
it was done in 142 s of wall time (1036 s of mission time).
"""

from __future__ import annotations

import io
import json
import time
from pathlib import Path

import pytest
from _demo_run import assert_on_the_clock

from bridgenav.services.demo import run_demo
from bridgenav.services.launcher import free_door

pytestmark = [pytest.mark.integration, pytest.mark.mission, pytest.mark.long]

SCALE = 4.0


def _inspected_completely(tmp_path: Path, shape: str, bars: int, min_frames: int) -> None:
    out = io.StringIO()
    t0 = time.monotonic()
    result = run_demo(shape=shape, seed=1, door=free_door(), timeout_s=1200.0,
                      workdir=tmp_path, progress=out, clock_scale=SCALE)
    wall_s = time.monotonic() - t0
    log = out.getvalue()
    # kept beside the processes' logs and stores: a failed run is diagnosed from them
    (tmp_path / "report.json").write_text(json.dumps(result, indent=1))
    (tmp_path / "progress.log").write_text(log)
    m, cov = result["mission"], result["coverage"]
    assert m["state"] == "done", log[-6000:]
    assert m["frames"] >= min_frames, m            # frame after frame, not one view
    assert cov["perceived_bars_inspected"] == cov["perceived_bars_total"], cov
    assert cov["truth_bars_inspected"] == cov["truth_bars_total"] == bars, cov
    assert result["poses_checked"] > 1000, result["poses_checked"]
    assert result["off_steel_poses"] == 0
    assert result["success"] is True
    assert_on_the_clock(result, log, wall_s, shape=shape, seed=1, more_than=2.0)
    assert "simulated clock x4" in log.splitlines()[0]


@pytest.mark.timeout(1500)
def test_the_truss_is_inspected_completely_frame_after_frame(tmp_path: Path) -> None:
    _inspected_completely(tmp_path, "truss", 25, 6)


@pytest.mark.timeout(1500)
def test_the_grid_is_inspected_completely_frame_after_frame(tmp_path: Path) -> None:
    _inspected_completely(tmp_path, "grid", 33, 10)
