"""The stack split across two machines: a robot and a base station in two network namespaces.

First the link itself (``_netns.NetnsPair``): namespaces made and removed, the two hubs joined
over the veth pair in the deployed pattern (the robot listens, the base station connects),
``bridgenav status`` and a pub/sub crossing the link both ways. Then the mission of issue 6
split across the two: sim_robot, perception, motion_controller and mission on the robot;
route_planner and path_planner on the base station.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from _netns import (
    BASE_ADDR,
    LOCAL_DOOR,
    ROBOT_ADDR,
    ROBOT_LINK_DOOR,
    NetnsPair,
    base_hub_env,
    bridgenav_cmd,
    remove_stale,
    require_netns,
    robot_hub_env,
    wait_until,
)

pytestmark = [pytest.mark.integration, pytest.mark.netns]


def _status(net: NetnsPair, side: str, door: str = LOCAL_DOOR) -> list[str]:
    r = net.run(side, [*bridgenav_cmd(), "status", "--connect", door, "--json",
                       "--timeout-s", "3"])
    assert r.returncode == 0, r.stderr
    return sorted(s["name"] for s in json.loads(r.stdout)["services"])


def _start_hubs(net: NetnsPair):
    robot_hub = net.start("robot", [*bridgenav_cmd(), "run", "hub"], env=robot_hub_env(),
                          name="hub")
    base_hub = net.start("base", [*bridgenav_cmd(), "run", "hub"], env=base_hub_env(),
                         name="hub_base")
    robot_hub.wait_for_log(r"ready: bridgenav/ara1/health/hub")
    base_hub.wait_for_log(r"ready: bridgenav/ara1/health/hub_base")
    return robot_hub, base_hub


class TestLink:
    def test_namespaces_are_made_joined_and_removed(self, tmp_path: Path) -> None:
        require_netns()
        with NetnsPair(tmp_path) as net:
            names = set(net.netns.values())
            listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
            assert names <= {line.split()[0] for line in listed.stdout.splitlines()}
            robot_links = net.ip("robot", "-o", "link", "show")
            # Only loopback and the veth end: nothing else of the host is in there.
            assert sorted(line.split(":")[1].strip().split("@")[0]
                          for line in robot_links.splitlines()) == sorted(
                                  ["lo", net.dev["robot"]])
            assert f"{ROBOT_ADDR}/30" in net.ip("robot", "-o", "addr", "show", net.dev["robot"])
            assert f"{BASE_ADDR}/30" in net.ip("base", "-o", "addr", "show", net.dev["base"])
            # The only route out of the robot namespace is the /30 of the link.
            assert net.ip("robot", "-o", "route", "show").split()[0] == "10.213.0.0/30"
            sleeper = net.start("robot", [sys.executable, "-c", "import time; time.sleep(600)"],
                                name="sleeper")
            assert wait_until(lambda: sleeper.pid in _pids(net.netns["robot"]), 10)
        assert sleeper.popen.poll() is not None  # killed by the pair's cleanup
        listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
        assert not names & {line.split()[0] for line in listed.stdout.splitlines() if line}

    def test_cleanup_runs_when_the_test_body_fails(self, tmp_path: Path) -> None:
        require_netns()
        net = NetnsPair(tmp_path)
        with pytest.raises(RuntimeError, match="boom"), net:
            proc = net.start("base", [sys.executable, "-c", "import time; time.sleep(600)"])
            raise RuntimeError("boom")
        assert proc.popen.poll() is not None
        assert not set(net.netns.values()) & set(_namespaces())

    def test_stale_namespaces_of_dead_runs_are_removed(self) -> None:
        require_netns()
        dead_pid = _dead_pid()
        stale = f"bnav{dead_pid}x1r"
        subprocess.run(["ip", "netns", "add", stale], check=True)
        try:
            assert stale in remove_stale()
            assert stale not in _namespaces()
        finally:
            subprocess.run(["ip", "netns", "del", stale], capture_output=True)

    def test_hubs_join_over_the_link_status_and_pubsub_cross_it(self, tmp_path: Path) -> None:
        require_netns()
        with NetnsPair(tmp_path) as net:
            _start_hubs(net)
            # Each side's door shows both hubs: liveliness crosses the router-to-router link.
            assert wait_until(lambda: _status(net, "robot") == ["hub", "hub_base"], 15)
            assert _status(net, "base") == ["hub", "hub_base"]
            # The base station can also look straight through the robot's door on the link.
            assert _status(net, "base", ROBOT_LINK_DOOR) == ["hub", "hub_base"]
            # Data both ways, between clients of the two local doors.
            key_up, key_down = "bridgenav/ara1/test/up", "bridgenav/ara1/test/down"
            at_robot = net.record("robot", ["raw"], name="rec", raw_key=key_up)
            at_base = net.record("base", ["raw"], name="rec", raw_key=key_down)
            tool = str(Path(__file__).with_name("_netns.py"))
            for side, key in (("base", key_up), ("robot", key_down)):
                net.start(side, [sys.executable, tool, "publish", "--connect", LOCAL_DOOR,
                                 "--key", key, "--rate-hz", "50"], name=f"pub-{key[-2:]}")
            for rec in (at_robot, at_base):
                assert rec.wait_for(lambda r: True, "raw", 15) is not None, rec.proc.stderr()
            got = at_robot.wait_for(lambda r: int(r["payload"].split()[0]) >= 10, "raw", 10)
            assert got is not None and got["key"] == key_up
            latency_ms = [(r["recv_ns"] - int(r["payload"].split()[1])) / 1e6
                          for r in at_robot.rows("raw")[-10:]]
            # Loopback + veth + two routers: milliseconds, not the lease or a retry period.
            assert max(latency_ms) < 200, latency_ms


def _pids(ns: str) -> list[int]:
    out = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


def _namespaces() -> list[str]:
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
    return [line.split()[0] for line in out.stdout.splitlines() if line.strip()]


def _dead_pid() -> int:
    """The pid of a process that has exited (and been reaped)."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid

