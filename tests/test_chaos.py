"""Chaos (issue 11 item 7) on a structure larger than one view: the demo in bridge mode on
an I that takes three frames (``_scenarios``), odometry drifting, while four processes are
SIGKILLed in turn (the motion controller, the hub, the localizer and the mission), each
restarted about a second later; the mission still finishes with every bar inspected and no
foot off the true steel.

Each restart must be survived by the processes still running: the hub's clients reconnect;
the localizer continues its map and ``T_map_odom`` from its state directory; the mission
continues from its store (progress, goal ids, the plan in flight); a killed controller
stops the robot and the mission re-plans."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from _scenarios import MULTI_FRAME_SEED, MULTI_FRAME_SHAPE, MULTI_FRAME_START

from bridgenav.services.demo import run_demo

pytestmark = [pytest.mark.integration, pytest.mark.mission]

VICTIMS = ["motion_controller", "hub", "localizer", "mission"]  # what chaos seed 122 draws


@pytest.mark.timeout(400)
def test_four_kills_during_a_multi_frame_mission(tmp_path: Path) -> None:
    out = io.StringIO()
    result = run_demo(shape=MULTI_FRAME_SHAPE, seed=MULTI_FRAME_SEED, mode="bridge",
                      door="tcp/127.0.0.1:7447", free_port=True, timeout_s=330.0,
                      workdir=tmp_path, progress=out,
                      overrides={"sim_robot": {"start_pose": list(MULTI_FRAME_START)}},
                      chaos=4, chaos_seed=122)
    log = out.getvalue()
    kills = result["chaos"]["kills"]
    assert [k["service"] for k in kills] == VICTIMS, log[-3000:]
    assert all(k["restarted_s"] - k["killed_s"] < 3.0 and k["new_pid"] != k["pid"]
               for k in kills), kills
    assert result["mission"]["state"] == "done", log[-3000:]
    assert result["mission"]["goals"] >= 2 and "frontiers left" in log, "one frame only"
    cov = result["coverage"]
    assert cov["truth_bars_inspected"] == cov["truth_bars_total"] == 5, cov
    assert cov["perceived_bars_inspected"] == cov["perceived_bars_total"] == 5, cov
    assert result["off_steel_poses"] == 0
    assert result["success"] is True
    assert "restored from" in (tmp_path / "localizer.log").read_text()
    assert "chaos: hub SIGKILLed" in log
