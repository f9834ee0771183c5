"""Chaos (issue 11 item 7): SIGKILL a random process three times during the demo mission,
the mission and the hub among them, each restarted about a second later; the mission still
finishes with every bar inspected and no foot off the steel.

The stack's mission is one frame (the whole-bridge, multi-frame loop is not on the stack
yet): the kills land while it executes, and each restart must be survived by the processes
still running (the hub: every client reconnects; the mission: it continues from its store;
a planner: the mission re-plans)."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from bridgenav.services.demo import run_demo

pytestmark = [pytest.mark.integration, pytest.mark.mission]


@pytest.mark.timeout(300)
def test_three_kills_during_the_mission(tmp_path: Path) -> None:
    out = io.StringIO()
    result = run_demo(shape="T", seed=1, door="tcp/127.0.0.1:7447", free_port=True,
                      timeout_s=240.0, workdir=tmp_path, progress=out,
                      chaos=3, chaos_seed=1)
    kills = result["chaos"]["kills"]
    assert [k["service"] for k in kills] == ["mission", "hub", "route_planner"], out.getvalue()
    assert all(k["restarted_s"] - k["killed_s"] < 3.0 and k["new_pid"] != k["pid"]
               for k in kills), kills
    assert result["mission"]["state"] == "done", out.getvalue()[-3000:]
    cov = result["coverage"]
    assert cov["truth_bars_inspected"] == cov["truth_bars_total"] > 0, cov
    assert result["off_steel_poses"] == 0
    assert result["success"] is True
    assert "chaos: hub SIGKILLed" in out.getvalue()
