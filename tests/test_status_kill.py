"""Issue 6, integration test 5: a service killed with SIGKILL leaves ``bridgenav status`` in < 2 s.

A killed process cannot undeclare its liveliness token; what removes it is its Zenoh link
closing (the kernel closes the dead process's TCP socket at once), or, failing that, the ~1 s
lease. The disappearance is measured with the function ``bridgenav status`` calls
(``hub.live_services``), polled every ~20 ms, from the moment of the kill to the end of the
first query that no longer lists the process; the ``bridgenav status`` command itself then
confirms the picture once (each call costs about a second of interpreter start-up, too coarse to
time with).

- On loopback: one door, two real services; the killed one disappears, the other stays.
- Across two machines (network namespaces, ``_netns``, the deployed Zenoh configs): a
  robot-side service seen disappearing through the door from the base station, a base-side
  service from the robot; then the link cut (no kill: the lease must do it).
"""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest
from _netns import NetnsPair, require_netns
from _procs import idle_service_argv
from _recording import Recording, gone_after_s, listed_again

from bridgenav.services.launcher import bridgenav_argv, wait_until

GONE_WITHIN_S = 2.0
#: With the link cut nothing closes: the deployed ~1 s lease removes the token.
LEASE_GONE_WITHIN_S = 2.5


def _cli_status(door: str) -> list[str]:
    r = subprocess.run([*bridgenav_argv(), "status", "--connect", door, "--json",
                        "--timeout-s", "3"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    return sorted(s["name"] for s in json.loads(r.stdout)["services"])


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
    env = {"BRIDGENAV_LOG_FORMAT": "plain", "BRIDGENAV_ZENOH__CONNECT": json.dumps([door]),
           "OMP_NUM_THREADS": "1"}
    hub = launch([*bridgenav_argv(), "run", "hub"], name="hub",
                 env={**env, "BRIDGENAV_ZENOH__LISTEN": json.dumps([door])})
    hub.wait_for_log(r"ready: bridgenav/ara1/health/hub")
    # Two real services: one is killed, the other must stay listed.
    killed, kept = "route_planner", "path_planner"
    procs = {n: launch([*bridgenav_argv(), "run", n], env=env, name=n) for n in (killed, kept)}
    for p in procs.values():
        p.wait_for_log(r"ready: bridgenav/ara1/health/", 30)
    assert _cli_status(door) == ["hub", kept, killed]
    watch = _Watch(door)
    try:
        assert wait_until(lambda: watch.rows, 10)
        kill_ns = time.time_ns()
        procs[killed].signal(signal.SIGKILL)
        assert wait_until(lambda: gone_after_s(watch.rows, killed, kill_ns) is not None,
                          GONE_WITHIN_S + 3)
        gone_s = gone_after_s(watch.rows, killed, kill_ns)
        # A few more polls: the token does not come back and the other never left.
        n = len(watch.rows)
        assert wait_until(lambda: len(watch.rows) >= n + 3, 10)
    finally:
        watch.close()
    assert procs[killed].popen.wait(5) == -signal.SIGKILL
    assert gone_s is not None and gone_s < GONE_WITHIN_S, gone_s
    assert not listed_again(watch.rows, killed, kill_ns + int(gone_s * 1e9))
    assert all(kept in r["services"] for r in watch.rows)
    assert _cli_status(door) == ["hub", kept]
    print(f"\nloopback: {killed} gone from status {gone_s * 1e3:.0f} ms after SIGKILL")


# ---------------------------------------------------------------------------------------
# Two machines
# ---------------------------------------------------------------------------------------


@pytest.mark.integration
@pytest.mark.netns
def test_killed_services_leave_status_across_the_link(tmp_path: Path) -> None:
    require_netns()
    with NetnsPair(tmp_path) as net:
        net.start_hubs()  # the robot's and the base station's, joined over the link
        placement = {"robot_svc": "robot", "base_a": "base", "base_b": "base"}
        procs = {n: net.start_service(side, n, argv=idle_service_argv(n))
                 for n, side in placement.items()}
        for p in procs.values():
            p.wait_for_log(r"ready: bridgenav/ara1/health/")
        everyone = sorted([*placement, *net.hub_names])
        assert wait_until(lambda: net.status("robot") == everyone, 20)
        at_robot = net.watch_status("robot", name="watch")
        at_base = net.watch_status("base", name="watch")
        assert wait_until(lambda: at_robot.rows() and at_base.rows(), 15)
        figures: dict[str, float] = {}
        killed_at: dict[str, int] = {}

        def measure(name: str, seen_from: Recording, within_s: float) -> None:
            t0 = killed_at[name]
            assert wait_until(lambda: gone_after_s(seen_from.rows(), name, t0) is not None,
                              within_s + 3), seen_from.rows()[-3:]
            figures[name] = gone_after_s(seen_from.rows(), name, t0)

        # A robot service seen from the base station, a base service seen from the robot.
        killed_at["robot_svc"] = time.time_ns()
        procs["robot_svc"].signal(signal.SIGKILL)
        measure("robot_svc", at_base, GONE_WITHIN_S)
        killed_at["base_a"] = time.time_ns()
        procs["base_a"].signal(signal.SIGKILL)
        measure("base_a", at_robot, GONE_WITHIN_S)
        # Not a kill but the link cut: nothing closes, the ~1 s lease of robot-hub.json5 and
        # base-hub.json5 is what removes the base station's service.
        killed_at["base_b"] = time.time_ns()
        net.link_down()
        measure("base_b", at_robot, LEASE_GONE_WITHIN_S)
        for w in (at_robot, at_base):
            w.proc.signal(signal.SIGTERM)
            w.proc.wait(10)
        assert net.status("robot") == ["hub"]
        for name, watch in (("robot_svc", at_base), ("base_a", at_robot),
                            ("base_b", at_robot)):
            gone_ns = killed_at[name] + int(figures[name] * 1e9)
            assert not listed_again(watch.rows(), name, gone_ns), name
    print("\nacross the link, gone from status: "
          + ", ".join(f"{n} {s * 1e3:.0f} ms" for n, s in figures.items()))
    assert figures["robot_svc"] < GONE_WITHIN_S and figures["base_a"] < GONE_WITHIN_S, figures
    # Not before the lease (the link gave no sign), and not much after it.
    assert 0.5 < figures["base_b"] < LEASE_GONE_WITHIN_S, figures
