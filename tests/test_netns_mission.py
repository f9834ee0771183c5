"""The stack split across two machines: a robot and a base station in two network namespaces.

First the link itself (``_netns.NetnsPair``): namespaces made and removed (also when the test
fails, and when a dead run left some), the deployed pattern over the veth pair (the robot's
hub listens, the base station's hub joins it, each side's processes are clients of their own
hub), ``bridgenav status`` from both sides and a pub/sub crossing the link both ways, stopped
by a cut and resumed (the secure configs: ``test_netns_secure.py``). Then issue 6,
test 2: the mission split across the two, sim_robot, perception, motion_controller and
mission on the robot, route_planner and path_planner on the base station; once it is done,
a base service and a robot service are SIGKILLed and must leave ``bridgenav status`` (seen
from the other side) within 2 s (test 5 on the real stack; ``test_status_kill.py`` has the
rest).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _netns import NetnsPair, remove_stale, require_netns
from _procs import idle_service_argv
from _recording import gone_after_s
from _zenoh_configs import BASE_ADDR, ROBOT_ADDR

from bridgenav.pibc import poses_safe
from bridgenav.robot import RobotModel
from bridgenav.services.launcher import wait_until
from bridgenav.sim.structures import make_structure

pytestmark = [pytest.mark.integration, pytest.mark.netns]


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

    def test_status_and_pubsub_cross_the_link_in_the_deployed_pattern(
            self, tmp_path: Path) -> None:
        require_netns()
        with NetnsPair(tmp_path) as net:
            net.start_hubs()
            # A base-station client of the base hub (base-service.json5), which alone crosses
            # the link to the robot's hub (base-hub.json5).
            net.start_service("base", "probe_base", argv=idle_service_argv("probe_base"))
            net.start_service("robot", "probe_robot", argv=idle_service_argv("probe_robot"))
            everyone = ["hub", "hub_base", "probe_base", "probe_robot"]
            # `bridgenav status` on the robot and on the base, each through its loopback door.
            assert wait_until(lambda: net.status("robot") == everyone, 20)
            assert net.status("base") == everyone
            # Data both ways between a robot client and a base client, through the hub.
            key_up, key_down = "bridgenav/ara1/test/up", "bridgenav/ara1/test/down"
            at_robot = net.record("robot", ["raw"], name="rec", raw_key=key_up)
            at_base = net.record("base", ["raw"], name="rec", raw_key=key_down)
            net.publish("base", key_up, rate_hz=50, name="pub-up")
            net.publish("robot", key_down, rate_hz=50, name="pub-down")
            for rec in (at_robot, at_base):
                got = rec.wait_for(lambda r: int(r["payload"].split()[0]) >= 10, "raw", 20)
                assert got is not None, rec.proc.stderr()
            assert {r["key"] for r in at_robot.rows("raw")} == {key_up}
            latency_ms = [(r["recv_ns"] - int(r["payload"].split()[1])) / 1e6
                          for r in at_robot.rows("raw")[-10:]]
            # Loopback, two hubs and the veth: milliseconds, not a lease or a retry.
            assert max(latency_ms) < 200, latency_ms
            # The link is the only way: with it down nothing crosses; back up, data flows.
            net.link_down()
            assert not net.link_is_up("robot")  # the peer lost its carrier too
            cut_ns = time.time_ns()
            assert at_robot.wait_for(lambda r: True, "raw", 0.5, after_ns=cut_ns + 50_000_000
                                     ) is None
            net.link_up()
            assert at_robot.wait_for(lambda r: True, "raw", 20, after_ns=time.time_ns())


#: Issue 6, test 2: what runs where. The robot carries the robot (simulated), perception,
#: the controller and the executive, and is the door; the base station plans, behind its
#: own hub (as deployed: bridgenav-base.target).
SPLIT = {"hub": "robot", "sim_robot": "robot", "localizer": "robot", "perception": "robot",
         "motion_controller": "robot", "mission": "robot",
         "hub_base": "base", "route_planner": "base", "path_planner": "base"}
SHAPE, SEED = "cross", 0
MISSION_TIMEOUT_S = 150.0


@pytest.mark.mission
class TestSplitMission:
    def test_mission_across_the_link(self, tmp_path: Path) -> None:
        require_netns()
        with NetnsPair(tmp_path) as net:
            procs = net.start_stack(SPLIT, shape=SHAPE, seed=SEED)
            rec = net.record("robot", ["status", "truth_pose", "path", "route", "events"])
            final = rec.wait_for(lambda r: r["state"] in ("done", "failed", "stopped"),
                                 "status", MISSION_TIMEOUT_S, alive=procs.values())
            dead = {n: p.popen.returncode for n, p in procs.items() if not p.alive()}
            logs = {n: p.stderr()[-1500:] for n, p in procs.items()}
            base_pids = _pids(net.netns["base"])
            statuses = rec.rows("status")
            poses = rec.rows("truth_pose")  # the simulator's true pose: the feet on the steel
            paths, routes, events = rec.rows("path"), rec.rows("route"), rec.rows("events")
            # Issue 6, test 5 on the real split stack: a SIGKILLed service leaves `bridgenav
            # status`, a base one seen from the robot, a robot one seen from the base.
            at = {side: net.watch_status(side, name="watch") for side in ("robot", "base")}
            assert wait_until(lambda: at["robot"].rows() and at["base"].rows(), 15)
            gone: dict[str, float | None] = {}
            for name, seen_from in (("route_planner", "robot"), ("perception", "base")):
                kill_ns = time.time_ns()
                procs[name].signal(signal.SIGKILL)
                at[seen_from].wait_for(lambda r, n=name, k=kill_ns: r["t0_ns"] > k and n not in
                                       (r["services"] or [n]), "status", 5)
                gone[name] = gone_after_s(at[seen_from].rows(), name, kill_ns)
            listed = net.status("base")
        assert not dead, (dead, logs)
        assert final is not None, (statuses[-1:] or "no status", logs)
        assert final["state"] == "done", (final["message"], events[-5:])
        # The planners really ran on the base station, and their plans crossed the link.
        assert {procs["route_planner"].pid, procs["path_planner"].pid} <= set(base_pids)
        assert routes and paths
        # Every bar the mission perceived is inspected, and there was at least one bar.
        assert final["bars"] and sorted(final["inspected"]) == sorted(final["bars"]), final
        # The feet never left the steel: no OffSteelError from the simulator, and
        # independently, every recorded pose safe on the true steel.
        assert not [e for e in events if e["error_type"] == "OffSteelError"], events
        assert len(poses) > 100
        xyyaw = np.array([[r["x_m"], r["y_m"], r["yaw_rad"]] for r in poses])
        truth = make_structure(SHAPE, seed=SEED).steel
        safe = poses_safe(truth, xyyaw, RobotModel())
        assert safe.all(), f"{(~safe).sum()} of {len(safe)} poses off the steel"
        travelled_m = float(np.hypot(*np.diff(xyyaw[:, :2], axis=0).T).sum())
        goal_ns = next(r["stamp_ns"] for r in statuses if r["state"] != "idle")
        mission_s = (final["stamp_ns"] - goal_ns) / 1e9
        print(f"\nsplit mission ({SHAPE}, seed {SEED}): done in {mission_s:.1f} s from the "
              f"goal, {len(final['bars'])} bars inspected, {travelled_m:.2f} m driven, "
              f"{len(poses)} poses all on steel")
        print("SIGKILL -> gone from status: " + ", ".join(
            f"{n} {'-' if s is None else f'{s * 1e3:.0f} ms'}" for n, s in gone.items()))
        assert all(s is not None and s < 2.0 for s in gone.values()), gone
        assert listed == sorted(set(SPLIT) - set(gone)), listed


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


