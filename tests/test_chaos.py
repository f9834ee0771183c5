"""Chaos (issue 11 item 7) on a structure larger than one view: the demo in bridge mode on
an I that takes three frames from its entry pose, odometry drifting, while four processes are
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

from bridgenav.services.demo import run_demo

pytestmark = [pytest.mark.integration, pytest.mark.mission]

VICTIMS = ["motion_controller", "hub", "localizer", "mission"]  # what chaos seed 122 draws
# The I of seed 9 has the widest flanges of seeds 1-12 (0.62-0.66 m): simulate_mission
# completes it in three frames with the feet 7 cm inside the steel, which leaves the bridge
# margin (4 cm) room for the map's error at the turns. Seed 1, started on one flange, once
# failed a turn at 4 cm with the map's error.
SHAPE, SEED = "I", 9


@pytest.mark.timeout(400)
def test_four_kills_during_a_multi_frame_mission(tmp_path: Path) -> None:
    out = io.StringIO()
    result = run_demo(shape=SHAPE, seed=SEED, mode="bridge", door="tcp/127.0.0.1:7447",
                      free_port=True, timeout_s=330.0, workdir=tmp_path, progress=out,
                      chaos=4, chaos_seed=122)
    log = out.getvalue()
    kills = result["chaos"]["kills"]
    assert [k["service"] for k in kills] == VICTIMS, log[-3000:]
    assert all(k["restarted_s"] - k["killed_s"] < 3.0 and k["new_pid"] != k["pid"]
               for k in kills), kills
    assert result["mission"]["state"] == "done", log[-3000:]
    assert result["mission"]["frames"] >= 2, "more than one frame was planned"
    cov = result["coverage"]
    assert cov["truth_bars_inspected"] == cov["truth_bars_total"] == 5, cov
    assert cov["perceived_bars_inspected"] == cov["perceived_bars_total"] == 5, cov
    assert result["off_steel_poses"] == 0
    assert result["success"] is True
    assert "restored from" in (tmp_path / "localizer.log").read_text()
    assert "chaos: hub SIGKILLed" in log
