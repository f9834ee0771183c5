"""Issue 6, integration test 5: a service killed with SIGKILL leaves ``bridgenav status`` in < 2 s.

A killed process cannot undeclare its liveliness token; what removes it is its Zenoh link
closing (the kernel closes the dead process's TCP socket at once), or, failing that, the ~1 s
lease. The disappearance is measured with the function ``bridgenav status`` calls
(``hub.live_services``), polled every ~20 ms, from the moment of the kill to the end of the
first query that no longer lists the process; the ``bridgenav status`` command itself then
confirms the picture once (each call costs about a second of interpreter start-up, too coarse to
time with).

- On loopback: one door, real services; each killed one disappears, the others stay.
- Across two machines (network namespaces, ``_netns``): a robot-side service seen disappearing
  from the base station's door, base-side services from the robot's door, and the whole base
  station (its hub killed) from the robot's door.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from _netns import (
    LOCAL_DOOR,
    NetnsPair,
    Recording,
    base_hub_env,
    bridgenav_cmd,
    require_netns,
    robot_hub_env,
    service_env,
    wait_until,
)

GONE_WITHIN_S = 2.0


def _cli_status(argv_prefix: list[str], door: str) -> list[str]:
    r = subprocess.run([*argv_prefix, *bridgenav_cmd(), "status", "--connect", door, "--json",
                        "--timeout-s", "3"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    return sorted(s["name"] for s in json.loads(r.stdout)["services"])


def _gone_after_s(rows: list[dict], name: str, kill_ns: int) -> float | None:
    """Seconds from the kill to the end of the first query, started after it, without ``name``.

    None when every query after the kill still lists it. A later query listing it again
    would be a resurrection: asserted separately.
    """
    for r in rows:
        if r["t0_ns"] > kill_ns and r["services"] is not None and name not in r["services"]:
            return (r["recv_ns"] - kill_ns) / 1e9
    return None


def _listed_again(rows: list[dict], name: str, gone_ns: int) -> bool:
    return any(r["t0_ns"] > gone_ns and name in (r["services"] or []) for r in rows)


# ---------------------------------------------------------------------------------------
# Loopback
# ---------------------------------------------------------------------------------------


class _Watch:
    """``live_services`` polled in a thread of the test process (the door is on loopback)."""

    def __init__(self, door: str) -> None:
        from bridgenav.services.hub import live_services

        self.rows: list[dict] = []
        self._stop = threading.Event()

        def loop() -> None:
            while not self._stop.is_set():
                t0 = time.time_ns()
                report = live_services(door, timeout_s=2.0)
                self.rows.append({"t0_ns": t0, "recv_ns": time.time_ns(),
                                  "services": [s.name for s in report.services]})
                self._stop.wait(0.02)

        self._thread = threading.Thread(target=loop, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(10)


@pytest.mark.integration
def test_killed_service_leaves_status_on_loopback(launch, free_port) -> None:
    door = f"tcp/127.0.0.1:{free_port()}"
    env = {"BRIDGENAV_LOG_FORMAT": "plain", "BRIDGENAV_ZENOH__CONNECT": json.dumps([door])}
    hub = launch([*bridgenav_cmd(), "run", "hub"], name="hub",
                 env={**env, "BRIDGENAV_ZENOH__LISTEN": json.dumps([door])})
    hub.wait_for_log(r"ready: bridgenav/ara1/health/hub")
    victims = {n: launch(_service_argv(n), env=env, name=n) for n in ("alpha", "beta")}
    for p in victims.values():
        p.wait_for_log(r"ready: bridgenav/ara1/health/")
    assert _cli_status([], door) == ["alpha", "beta", "hub"]
    watch = _Watch(door)
    try:
        assert wait_until(lambda: watch.rows, 10)
        kill_ns = time.time_ns()
        victims["alpha"].signal(signal.SIGKILL)
        assert wait_until(lambda: _gone_after_s(watch.rows, "alpha", kill_ns) is not None,
                          GONE_WITHIN_S + 3)
        gone_s = _gone_after_s(watch.rows, "alpha", kill_ns)
        # A few more polls: the token does not come back and beta never left.
        n = len(watch.rows)
        assert wait_until(lambda: len(watch.rows) >= n + 3, 10)
    finally:
        watch.close()
    assert gone_s is not None and gone_s < GONE_WITHIN_S, gone_s
    assert not _listed_again(watch.rows, "alpha", kill_ns + int(gone_s * 1e9))
    assert all("beta" in r["services"] for r in watch.rows)
    assert _cli_status([], door) == ["beta", "hub"]
    print(f"\nloopback: alpha gone from status {gone_s * 1e3:.0f} ms after SIGKILL")


# ---------------------------------------------------------------------------------------
# Two machines
# ---------------------------------------------------------------------------------------


@pytest.mark.integration
@pytest.mark.netns
def test_killed_services_leave_status_across_the_link(tmp_path: Path) -> None:
    require_netns()
    with NetnsPair(tmp_path) as net:
        hubs = {"robot": net.start("robot", [*bridgenav_cmd(), "run", "hub"],
                                   env=robot_hub_env(), name="hub"),
                "base": net.start("base", [*bridgenav_cmd(), "run", "hub"],
                                  env=base_hub_env(), name="hub_base")}
        hubs["robot"].wait_for_log(r"ready: ")
        hubs["base"].wait_for_log(r"ready: ")
        placement = {"robot_svc": "robot", "base_a": "base", "base_b": "base"}
        procs = {n: net.start(side, _service_argv(n), env=service_env(side), name=n)
                 for n, side in placement.items()}
        for p in procs.values():
            p.wait_for_log(r"ready: bridgenav/ara1/health/")
        everyone = sorted([*placement, "hub", "hub_base"])
        in_robot = net.ip_exec_prefix("robot")
        assert wait_until(lambda: _cli_status(in_robot, LOCAL_DOOR) == everyone, 20)
        at_robot = net.watch_status("robot", name="watch")
        at_base = net.watch_status("base", name="watch")
        assert wait_until(lambda: at_robot.rows() and at_base.rows(), 15)
        figures: dict[str, float] = {}
        killed_at: dict[str, int] = {}

        def kill_and_measure(name: str, proc, seen_from: Recording) -> None:
            kill_ns = killed_at[name] = time.time_ns()
            proc.signal(signal.SIGKILL)
            assert wait_until(lambda: _gone_after_s(seen_from.rows(), name, kill_ns)
                              is not None, GONE_WITHIN_S + 3), seen_from.rows()[-3:]
            figures[name] = _gone_after_s(seen_from.rows(), name, kill_ns)

        # A robot service seen from the base station, a base service seen from the robot.
        kill_and_measure("robot_svc", procs["robot_svc"], at_base)
        kill_and_measure("base_a", procs["base_a"], at_robot)
        # The whole base station (its hub) goes: its remaining service with it.
        kill_and_measure("base_b", hubs["base"], at_robot)
        for w in (at_robot, at_base):
            w.proc.signal(signal.SIGTERM)
            w.proc.wait(10)
        assert _cli_status(in_robot, LOCAL_DOOR) == ["hub"]
        for name, watch in (("robot_svc", at_base), ("base_a", at_robot),
                            ("base_b", at_robot)):
            gone_ns = killed_at[name] + int(figures[name] * 1e9)
            assert not _listed_again(watch.rows(), name, gone_ns), name
    print("\nacross the link: gone from status after SIGKILL: "
          + ", ".join(f"{n} {s * 1e3:.0f} ms" for n, s in figures.items()))
    assert all(s < GONE_WITHIN_S for s in figures.values()), figures


def _service_argv(name: str) -> list[str]:
    return [sys.executable, "-c", _IDLE_SERVICE, name]


# A runner-based service that only holds its token (as every service does once ready).
_IDLE_SERVICE = """
import sys
from bridgenav.config import ServiceSettings, load_settings
from bridgenav.services import runner

def run(settings):
    with runner.service(settings) as svc:
        svc.ready()
        svc.wait()

sys.exit(runner.run_function(run, load_settings(ServiceSettings, instance=sys.argv[1])))
"""
