"""Issue 6, test 4: losing the link stops the robot; only a fresh plan moves it again.

Where each process runs decides what a cut link cuts. In the deployed placement (test 2) the
motion controller runs on the robot: its velocity commands never cross the link, so a cut
base-station link stops *planning*, while the robot goes on executing the path it already has
(which is safe: the path was checked against the steel, and the controller still sees the
robot's pose). For the commands' expiry to be what stops the robot, the commands must cross
the link, so this test puts the motion controller on the base station, as an off-board
controller would be:

- robot: hub (the door), sim_robot, perception, mission;
- base station: its hub, route_planner, path_planner, motion_controller (poses come to it
  over the link; its commands go back over the link).

The base station is deployed with a hub of its own (``deploy/zenoh/base-hub.json5``) that
alone crosses the link, router to router; its services are clients of it over loopback.
That is the fix of a measured defect: when every base-station process was its own client of
the robot's door, cutting the link froze *all* routing in the robot's hub from the lease
expiry (~1 s) until the link came back, robot-local traffic included (sim_robot's poses to a
robot-local subscriber stopped), in 4 of 7 runs of an 8 s outage with three base clients and
5 of 6 runs of a 3 s one with two (gaps of 4.9-7.1 s), and in none with one base hub
(:func:`local_flow_during_outage` measures either arrangement;
``test_robot_traffic_flows_while_the_link_is_down`` pins the deployed one). It matches
Zenoh's known router stalls when a push to a dead session blocks (eclipse-zenoh/zenoh #1876,
#2585). With one link only one session dies, and the robot's hub has nobody dead to tell.

While the robot drives, the base station's end of the veth pair is set down. What is measured,
all from a recorder inside the robot's namespace (the same hub sim_robot listens to) and all on
this machine's one wall clock:

- the last velocity command that reached the robot and its ``expires_ns``;
- the robot's stop: the stamp of the first pose after the last moving one (sim_robot publishes
  the velocities it applies; they are exactly zero once no command is fresh);
- stop - expiry < 0.5 s (issue 6), with the robot still moving up to the expiry (else some
  other cause stopped it and the figure would mean nothing).

Then the link comes back. The controller has aborted its trajectory (no fresh pose for
``pose_timeout_s``), so nothing moves the robot: no fresh non-zero command arrives and the
pose stays put until a fresh plan arrives. The mission saw the motion controller's token go
and paused; once the base station is back it re-plans the frame from the robot's current pose
(a new goal, route and path over the link). Only after that fresh path has reached the robot
does it move, and only under the new plan's commands.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _netns import NetnsPair, require_netns
from _procs import idle_service_argv

pytestmark = [pytest.mark.integration, pytest.mark.netns, pytest.mark.mission]

LINK_LOSS = {"hub": "robot", "sim_robot": "robot", "localizer": "robot", "perception": "robot",
             "mission": "robot",
             "hub_base": "base", "route_planner": "base", "path_planner": "base",
             "motion_controller": "base"}
BASE_SERVICES = ("route_planner", "path_planner", "motion_controller")
SHAPE, SEED = "cross", 0
#: The demo's view pose, centred across the cross's east arm: from the view pose itself,
#: 12.5 cm off centre and a foot corner 7 cm from the junction's corner, the first plan was
#: refused in about one run of four ("the start pose does not have both feet on steel", the
#: perceived corner shrunk by the planner's mitred 2 cm margin), and nothing moved. (Starting
#: 7.5 cm farther east, the camera saw less of the west arm, and the controller refused a
#: re-plan that reached past the map's steel there.)
START_POSE = [0.625, 0.0, math.pi]
STOP_WITHIN_S = 0.5


def _moving(r: dict[str, Any]) -> bool:
    return abs(r["v_mps"]) > 0.02 or abs(r["omega_radps"]) > 0.05


def _still(r: dict[str, Any]) -> bool:
    return r["v_mps"] == 0.0 and r["omega_radps"] == 0.0


def _fresh_nonzero(cmd: dict[str, Any]) -> bool:
    """A command that could move the robot when it arrived: not yet expired, not zero."""
    return cmd["expires_ns"] >= cmd["recv_ns"] and (cmd["v_mps"] != 0 or cmd["omega_radps"] != 0)


def test_link_loss_stops_the_robot_and_only_a_fresh_plan_moves_it(tmp_path: Path) -> None:
    require_netns()
    with NetnsPair(tmp_path) as net:
        procs = net.start_stack(LINK_LOSS, shape=SHAPE, seed=SEED,
                                overrides={"sim_robot": {"start_pose": START_POSE}})
        # The robot's own motion is judged on the simulator's true pose: state/pose is the
        # localizer's estimate, which may still settle a blended correction while it stands.
        rec = net.record("robot", ["pose", "truth_pose", "cmd_vel", "path", "progress",
                                   "status"])
        watch = net.watch_status("robot")

        # -- driving, with the commands coming over the link --------------------------------
        first = rec.wait_for(_moving, "truth_pose", 150, alive=procs.values())
        assert first is not None, {n: p.stderr()[-800:] for n, p in procs.items()}
        assert rec.wait_for(_moving, "truth_pose", 10, after_ns=first["recv_ns"] + 1_000_000_000)
        cut_ns = time.time_ns()
        net.link_down()

        # -- cut: wait for the base station to be gone from the robot's view (the ~1 s lease)
        # and the controller to have given up; by then the robot must long have stopped.
        gone = watch.wait_for(lambda r: r["services"] is not None
                              and "motion_controller" not in r["services"], "status", 5,
                              after_ns=cut_ns)
        assert gone is not None, watch.rows()[-2:]
        procs["motion_controller"].wait_for_log(r"aborted: no pose", 5)
        # A second of poses after the lease: the robot stays stopped while the link is down.
        assert rec.wait_for(lambda r: True, "pose", 5, after_ns=gone["recv_ns"] + 1_000_000_000)
        up_ns = time.time_ns()
        down_poses = [r for r in rec.rows("truth_pose") if cut_ns < r["stamp_ns"] < up_ns]
        cmds_in = [c for c in rec.rows("cmd_vel") if c["recv_ns"] < up_ns]
        net.link_up()

        # -- back: the base station's services return, the robot does not move ------------
        back = watch.wait_for(lambda r: r["services"] is not None
                              and all(n in r["services"] for n in BASE_SERVICES), "status", 20,
                              after_ns=up_ns)
        assert back is not None, watch.rows()[-2:]
        # A second of poses with everything reconnected and no new plan.
        assert rec.wait_for(lambda r: True, "pose", 5, after_ns=back["recv_ns"] + 1_000_000_000)
        interrupted = max((r for r in rec.rows("path") if r["recv_ns"] < cut_ns),
                          key=lambda r: r["recv_ns"])["plan_id"]
        fresh = rec.wait_for(lambda r: r["plan_id"] != interrupted, "path", 90, after_ns=up_ns,
                             alive=procs.values())
        assert fresh is not None, (procs["mission"].stderr()[-1500:],
                                   procs["path_planner"].stderr()[-1500:])
        moved = rec.wait_for(_moving, "truth_pose", 30, after_ns=up_ns)
        assert moved is not None, procs["motion_controller"].stderr()[-1500:]
        poses, cmds = rec.rows("truth_pose"), rec.rows("cmd_vel")

    # -- the stop ----------------------------------------------------------------------
    last_cmd = max(cmds_in, key=lambda c: c["recv_ns"])
    assert last_cmd["v_mps"] != 0 or last_cmd["omega_radps"] != 0, last_cmd
    expiry_ns = last_cmd["expires_ns"]
    moving_idx = [i for i, r in enumerate(down_poses) if not _still(r)]
    assert moving_idx, "the robot was not moving when the link was cut"
    last_moving = down_poses[moving_idx[-1]]
    assert moving_idx[-1] + 1 < len(down_poses), "the robot never stopped while the link was down"
    stop = down_poses[moving_idx[-1] + 1]
    delay_s = (stop["stamp_ns"] - expiry_ns) / 1e9
    resolution_s = (stop["stamp_ns"] - last_moving["stamp_ns"]) / 1e9
    drove_until_s = (last_moving["stamp_ns"] - expiry_ns) / 1e9
    after_stop = down_poses[moving_idx[-1] + 1:]
    assert all(_still(r) for r in after_stop)
    drift_m = float(np.hypot(after_stop[-1]["x_m"] - stop["x_m"],
                             after_stop[-1]["y_m"] - stop["y_m"]))
    print(f"\nlink cut: last command expired {(expiry_ns - cut_ns) / 1e9:.3f} s after the cut; "
          f"robot stopped {delay_s * 1e3:.0f} ms after that expiry (last moving pose "
          f"{drove_until_s * 1e3:+.0f} ms from it, poses {resolution_s * 1e3:.0f} ms apart); "
          f"still for "
          f"{(after_stop[-1]['stamp_ns'] - stop['stamp_ns']) / 1e9:.1f} s, drift "
          f"{drift_m * 1e3:.1f} mm; base station back in status "
          f"{(back['recv_ns'] - up_ns) / 1e9:.2f} s after the link came up")
    assert delay_s < STOP_WITHIN_S, delay_s
    assert resolution_s < 0.1, resolution_s  # the pose stream was dense enough to tell
    # It was the expiry that stopped it: it kept moving until (one pose period before) then.
    assert drove_until_s > -0.1, drove_until_s
    assert drift_m < 1e-6

    # -- nothing moved it until the fresh plan reached the robot -----------------------
    waiting = [r for r in poses if stop["stamp_ns"] <= r["stamp_ns"] < fresh["recv_ns"]]
    assert waiting and all(_still(r) for r in waiting)
    assert not [c for c in cmds if stop["stamp_ns"] < c["recv_ns"] < fresh["recv_ns"]
                and _fresh_nonzero(c)]
    assert moved["stamp_ns"] > fresh["recv_ns"]
    driving = [c for c in cmds if c["recv_ns"] > fresh["recv_ns"] and _fresh_nonzero(c)]
    assert driving and {c["plan_id"] for c in driving} == {fresh["plan_id"]}
    print(f"fresh plan {fresh['plan_id']} (the mission's re-plan) reached the robot "
          f"{(fresh['recv_ns'] - up_ns) / 1e9:.1f} s after the link came up; the robot moved "
          f"{(moved['stamp_ns'] - fresh['recv_ns']) / 1e9:.2f} s after it")


def local_flow_during_outage(workdir: Path, *, base_hub: bool = True, outage_s: float = 3.0
                             ) -> tuple[float, int, float]:
    """Robot-local traffic while the link is cut: (longest gap s, samples, span s).

    On the robot: a 50 Hz publisher and a subscriber of the same key, both clients of the
    robot's hub. On the base station: two subscribers of that key and one process holding a
    liveliness token (as the planners do), clients of the base hub (``base_hub=True``, as
    deployed) or each of the robot's door across the link (``base_hub=False``, the replaced
    pattern). The link is cut once data flows; the gaps are those of the robot's own
    subscriber from the cut until ``outage_s`` after the base station left the robot's
    status (its lease), which is the span.
    """
    key = "bridgenav/ara1/state/pose"
    with NetnsPair(workdir, base_hub=base_hub) as net:
        net.start_hubs()
        local = net.record("robot", ["raw"], name="local", raw_key=key)
        far = [net.record("base", ["raw"], name=f"far{i}", raw_key=key) for i in range(2)]
        net.start_service("base", "idle_base", argv=idle_service_argv("idle_base"))
        net.publish("robot", key, rate_hz=50, name="pub")
        for rec in (local, *far):
            assert rec.wait_for(lambda r: True, "raw", 20), rec.proc.stderr()
        watch = net.watch_status("robot")
        assert watch.wait_for(lambda r: "idle_base" in (r["services"] or []), "status", 20)
        cut_ns = time.time_ns()
        net.link_down()
        gone = watch.wait_for(lambda r: r["services"] is not None
                              and "idle_base" not in r["services"], "status", 5,
                              after_ns=cut_ns)
        assert gone is not None, watch.rows()[-2:]
        end_ns = gone["recv_ns"] + int(outage_s * 1e9)
        # Data-driven: the first sample after the end, or the deadline when flow stopped.
        local.wait_for(lambda r: True, "raw", outage_s + 2, after_ns=end_ns)
        stamps = [cut_ns] + [r["recv_ns"] for r in local.rows("raw")
                             if cut_ns < r["recv_ns"] <= end_ns] + [max(end_ns, time.time_ns())]
    gaps = np.diff(np.array(stamps, dtype=np.int64)) / 1e9
    return float(gaps.max()), len(stamps) - 2, (stamps[-1] - cut_ns) / 1e9


def test_robot_traffic_flows_while_the_link_is_down(tmp_path: Path) -> None:
    require_netns()
    gap_s, n, span_s = local_flow_during_outage(tmp_path)
    print(f"\nrobot-local 50 Hz flow through a link cut (deployed base hub): longest gap "
          f"{gap_s * 1e3:.0f} ms, {n} samples in {span_s:.1f} s")
    # The replaced pattern stalled for the whole outage (4.9-7.1 s); a few missed 20 ms
    # periods on a loaded machine are not a stall.
    assert gap_s < 0.25, f"the robot's own traffic stopped for {gap_s:.2f} s during the outage"
    assert span_s > 3.0 and n > 0.5 * 50 * span_s, (n, span_s)
