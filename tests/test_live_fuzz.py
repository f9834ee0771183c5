"""Live fuzz of the running stack (issue 11): crafted frames on every input key of every
service, then hostile but valid messages, while the demo mission drives the robot.

- Crafted frames: valid frames of the key's kind mutated (a token spliced, cut, duplicated,
  flipped) with the lengths and checksum fixed, so they reach the parsers, and a frame
  nesting 100 000 lists deep that every codec must refuse. Each is sent until every service
  reading the key has reported a ``CodecError`` naming it.
- Hostile but valid: ``VelocityCommandMsg(v=1.5, expires_ns=2**62)``; paths of the current
  goal from the robot's pose to 40 m ahead, with a 1e15 m segment and with a yaw of 1e9
  rad; a mission goal naming vertices and edges that do not exist. Each must be reported
  by the service that refuses it.

Then every service is alive (process and liveliness token), and the robot never left the
steel: no ``OffSteelError``, and every pose the robot published lies on the true steel.
"""

from __future__ import annotations

import random
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from test_msgs import SAMPLES, _frame, _mutate_frame, _raw

from bridgenav.msgs import (
    ControlProgressMsg,
    ErrorEventMsg,
    Header,
    MissionGoalMsg,
    MissionState,
    MissionStatusMsg,
    PathMsg,
    PointCloudMsg,
    RobotPoseMsg,
    RouteMsg,
    StructureMsg,
    TrajectoryMsg,
    VelocityCommandMsg,
    encode,
    keys,
)
from bridgenav.pibc import poses_safe
from bridgenav.robot import RobotModel
from bridgenav.services.demo import DEMO_SERVICES, demo_settings
from bridgenav.services.launcher import Stack, free_door
from bridgenav.sim.structures import make_structure

pytestmark = pytest.mark.integration

SHAPE, SEED = "T", 1
R = "ara1"
#: key -> (its kind, the services that read it and must report a bad frame on it).
INPUTS: dict[str, tuple[type, tuple[str, ...]]] = {
    keys.cmd_vel(R): (VelocityCommandMsg, ("sim_robot",)),
    keys.goal(R): (MissionGoalMsg, ("sim_robot", "route_planner", "motion_controller")),
    keys.cloud(R): (PointCloudMsg, ("perception",)),
    keys.structure(R): (StructureMsg, ("route_planner", "path_planner", "motion_controller",
                                       "mission", "sim_robot")),
    keys.route(R): (RouteMsg, ("path_planner", "mission")),
    keys.path(R): (PathMsg, ("motion_controller", "mission")),
    keys.pose(R): (RobotPoseMsg, ("motion_controller", "mission")),
    keys.status(R): (MissionStatusMsg, ("motion_controller",)),
    keys.trajectory(R): (TrajectoryMsg, ("mission",)),
    keys.progress(R): (ControlProgressMsg, ("mission",)),
    keys.events(R, "fuzz"): (ErrorEventMsg, ("mission",)),
}


def _sample(kind: type):  # type: ignore[no-untyped-def]
    return next(m for m in SAMPLES if type(m) is kind)


def _deep(kind: type) -> bytes:
    """A frame of ``kind`` whose body nests 100 000 lists deep, checksum fixed."""
    meta, body, buffers, _ = _frame(encode(_sample(kind)))
    import json

    m = json.dumps(meta, separators=(",", ":")).encode()
    body = body[:-1] + b',"x":' + b"[" * 100_000 + b"]" * 100_000 + b"}"
    return _raw(m, body, buffers)


def _h(frame: str) -> Header:
    return Header(stamp_ns=time.time_ns(), frame_id=frame)  # type: ignore[arg-type]


def _reported(obs, service: str, key: str, error_type: str | None = None,  # type: ignore[no-untyped-def]
              match: str = "") -> ErrorEventMsg | None:
    return next((r.msg for r in obs.events if r.msg.service == service
                 and r.msg.input_key == key and match in r.msg.message
                 and (error_type is None or r.msg.error_type == error_type)), None)


@pytest.mark.timeout(300)
def test_every_input_key_of_every_service(tmp_path: Path) -> None:
    t_start = time.monotonic()
    t_start_ns = time.time_ns()
    rng = random.Random(11)
    settings = demo_settings(SHAPE, SEED)
    with Stack(tmp_path, door=free_door()) as stack:
        stack.start("hub")
        obs = stack.observer()
        for name in DEMO_SERVICES[1:]:
            stack.start(name, **settings[name])
        stack.wait_live(DEMO_SERVICES, timeout_s=60)
        executing = obs.wait_for(lambda o: next(
            (r for r in o.received("mission/status")
             if r.msg.state is MissionState.EXECUTING), None), 90)
        assert executing is not None, stack.procs["mission"].log_tail()
        put = obs.session.put

        # -- crafted frames, every key, until every reader has reported one --------------
        missing: dict[str, set[str]] = {}
        sent = 0
        for key, (kind, readers) in INPUTS.items():
            data = encode(_sample(kind))
            deep = _deep(kind)
            deadline = time.monotonic() + 30.0
            n_key = 0
            while True:
                todo = {s for s in readers if _reported(obs, s, key, "CodecError") is None}
                if (not todo and n_key >= 50) or time.monotonic() > deadline:
                    break
                n_key += 5
                for _ in range(4):
                    put(key, _mutate_frame(data, rng))
                put(key, deep)
                sent += 5
                time.sleep(0.05)  # a pace the ring channels (1 for poses) can take
            if todo:
                missing[key] = todo
        assert not missing, missing

        # -- hostile but valid --------------------------------------------------------
        now = time.time_ns()
        put(keys.cmd_vel(R), encode(VelocityCommandMsg(
            header=Header(stamp_ns=now, frame_id="base_link"), v_mps=1.5, omega_radps=0.0,
            expires_ns=2**62)))
        assert obs.wait_for(lambda o: _reported(o, "sim_robot", keys.cmd_vel(R),
                                                "CommandRefusedError", "command clamped"), 20)
        # Every service survived the crafted frames (the mission, which fails its frame on
        # the controller's error events, included).
        assert not [p.name for p in stack.dead()], {p.name: p.log_tail() for p in stack.dead()}
        # The paths are checked against the goal and the mission's state first; to reach
        # the bounds and PIBC checks the test now plays an executing mission itself.
        mission = stack.procs["mission"]
        mission.signal(signal.SIGTERM)
        assert mission.popen.wait(timeout=15) == 0
        token = obs.session.liveliness().declare_token(keys.health(R, "mission"))
        gid = 2**40
        put(keys.status(R), encode(MissionStatusMsg(header=_h("map"), goal_id=gid,
                                                    state=MissionState.EXECUTING)))
        here = obs.last("state/pose").msg
        x, y, yaw = here.x_m, here.y_m, here.yaw_rad
        c, s = np.cos(yaw), np.sin(yaw)
        for poses, match in [
            ([[x, y, yaw], [x + 40 * c, y + 40 * s, yaw]], "off the robot's steel"),
            ([[x, y, yaw], [x + 1e15 * c, y + 1e15 * s, yaw]], "1e+15 m long"),
            ([[x, y, yaw], [x, y, 1e9]], "a yaw of 1e+09 rad"),
        ]:
            p = np.asarray(poses, dtype=np.float64)
            put(keys.path(R), encode(PathMsg(header=_h("map"), plan_id=gid, poses=p,
                                             length_m=float(np.hypot(*(p[1, :2] - p[0, :2]))))))
            assert obs.wait_for(lambda o, m=match: _reported(
                o, "motion_controller", keys.path(R), "UnsafePathError", m), 20), (
                [(e.msg.error_type, e.msg.message[:120]) for e in obs.events
                 if e.msg.service == "motion_controller"][-8:])
        assert not [r for r in obs.received("control/trajectory") if r.msg.plan_id == gid]
        token.undeclare()
        put(keys.goal(R), encode(MissionGoalMsg(
            header=_h("map"), goal_id=2**63 - 1, start=999_999, end=888_888,
            required_edges=(10**9,), request_frame=False)))
        bad_goal = obs.wait_for(lambda o: next(
            (r.msg for r in o.events if r.msg.service == "route_planner"
             and r.msg.input_key == keys.goal(R) and r.msg.error_type != "CodecError"), None), 30)
        assert bad_goal is not None

        # -- every service alive; the robot never left the steel ---------------------
        time.sleep(2.0)  # let the robot react to the last hostile input
        dead = [p for p in stack.dead() if p.name != "mission"]  # stopped by the test
        assert not dead, {p.name: p.log_tail() for p in dead}
        live = {k.rsplit("/", 1)[1] for k in obs.alive()}
        assert set(DEMO_SERVICES) - {"mission"} <= live, live
        off = [r.msg for r in obs.events if r.msg.error_type == "OffSteelError"]
        assert not off, off
        # The robot's poses, not the fuzzer's: crafted frames on state/pose that still decode
        # carry the sample's 2023 stamp (or a garbled one), never one inside this test.
        t_end_ns = time.time_ns()
        poses = np.array([[r.msg.x_m, r.msg.y_m, r.msg.yaw_rad]
                          for r in obs.received("state/pose")
                          if t_start_ns <= r.msg.header.stamp_ns <= t_end_ns])
        assert len(poses) > 100
        safe = poses_safe(make_structure(SHAPE, seed=SEED).steel, poses, RobotModel())
        assert safe.all(), f"{(~safe).sum()} of {len(safe)} poses off the steel"
        n_events = len(obs.events)
    print(f"\nlive fuzz: {sent} crafted frames on {len(INPUTS)} keys, {n_events} events, "
          f"{len(poses)} poses on steel, {time.monotonic() - t_start:.0f} s")
