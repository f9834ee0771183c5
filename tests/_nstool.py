"""The in-namespace tool: run *inside* a network namespace by :class:`_netns.NetnsPair`.

The test process lives in the host's namespace and cannot reach the namespaces' loopback
doors, so what it needs to see or send there runs as this small command line::

    python tests/_nstool.py record --config Z.json5 --out rec.jsonl pose cmd_vel
    python tests/_nstool.py publish --config Z.json5 --key bridgenav/ara1/x
    python tests/_nstool.py watch-status --connect tcp/10.213.0.1:7447 --out status.jsonl
    python tests/_nstool.py goal --config Z.json5 --goal-id 7 --x 0 --y 0 --yaw 0
    python tests/_nstool.py live --config Z.json5

``record`` writes one JSON line per sample (receive time, key, the decoded fields that the
tests measure), ``watch-status`` one per ``hub.live_services`` query (what ``bridgenav
status`` calls); :class:`_recording.Recording` reads such a file back as it grows. ``live``
prints who is alive once, asking with a config file (credentials included, for the secure
configs).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any


def _summary(topic: str, payload: bytes) -> dict[str, Any]:
    if topic == "raw":
        return {"payload": payload.decode(errors="replace")[:200]}
    from bridgenav.msgs import (
        ControlProgressMsg,
        ErrorEventMsg,
        MissionGoalMsg,
        MissionStatusMsg,
        PathMsg,
        RobotPoseMsg,
        RouteMsg,
        StructureMsg,
        TrajectoryMsg,
        VelocityCommandMsg,
        decode,
    )

    kind = {"pose": RobotPoseMsg, "truth_pose": RobotPoseMsg, "cmd_vel": VelocityCommandMsg,
            "path": PathMsg, "route": RouteMsg,
            "status": MissionStatusMsg, "structure": StructureMsg, "trajectory": TrajectoryMsg,
            "progress": ControlProgressMsg, "events": ErrorEventMsg, "goal": MissionGoalMsg}[topic]
    msg: Any = decode(payload, kind)
    row: dict[str, Any] = {"stamp_ns": msg.header.stamp_ns, "seq": msg.header.seq}
    if topic in ("pose", "truth_pose"):
        row.update(x_m=msg.x_m, y_m=msg.y_m, yaw_rad=msg.yaw_rad, v_mps=msg.v_mps,
                   omega_radps=msg.omega_radps)
    elif topic == "cmd_vel":
        row.update(v_mps=msg.v_mps, omega_radps=msg.omega_radps, expires_ns=msg.expires_ns,
                   plan_id=msg.plan_id)
    elif topic in ("path", "route", "trajectory"):
        row.update(plan_id=msg.plan_id)
    elif topic == "events":
        row.update(service=msg.service, error_type=msg.error_type, message=msg.message)
    elif topic == "progress":
        row.update(plan_id=msg.plan_id, state=msg.state, elapsed_s=msg.elapsed_s,
                   duration_s=msg.duration_s, message=msg.message)
    elif topic == "status":
        row.update(state=str(msg.state), progress=msg.progress, goal_id=msg.goal_id,
                   message=msg.message,
                   inspected=[c.bar_id for c in msg.coverage if c.inspected],
                   bars=[c.bar_id for c in msg.coverage])
    return row


#: What ``record`` can subscribe to: a topic name -> the key under ``bridgenav/<robot>/``.
RECORDABLE = {
    "pose": "state/pose", "truth_pose": "sim/truth_pose", "cmd_vel": "control/cmd_vel",
    "path": "plan/path",
    "route": "plan/route", "status": "mission/status", "structure": "perception/structure",
    "trajectory": "control/trajectory", "progress": "control/progress", "events": "events/*",
    "goal": "mission/goal",
}


def _connect_config(path: str) -> Any:
    import zenoh

    return zenoh.Config.from_file(path)


def _stop_on_signals(stop: threading.Event) -> None:
    """SIGTERM and SIGINT set ``stop`` from now until the process ends (with the services'
    handler: one that sets the event itself can deadlock a main thread waiting on it)."""
    from bridgenav.services.runner import StopOnSignals

    StopOnSignals(stop, again_raises=False).__enter__()


def _record(args: argparse.Namespace) -> int:
    import zenoh

    if set(args.topics) - {"raw"}:
        # Imported before subscribing: done in the first callback, the import would hold
        # every sample behind it for most of a second (their rows written late).
        import bridgenav.msgs  # noqa: F401
    lock = threading.Lock()
    stop = threading.Event()
    _stop_on_signals(stop)
    # The session closes (no more callbacks) before the file does.
    with Path(args.out).open("a", buffering=1) as out, \
            zenoh.open(_connect_config(args.config)) as session:

        def writer(topic: str) -> Callable[[Any], None]:
            def on_sample(sample: Any) -> None:
                recv_ns = time.time_ns()
                try:
                    row = _summary(topic, sample.payload.to_bytes())
                except Exception as err:  # a recorder reports what it cannot read, goes on
                    row = {"error": f"{type(err).__name__}: {err}"[:300]}
                row.update(topic=topic, key=str(sample.key_expr), recv_ns=recv_ns)
                with lock:
                    out.write(json.dumps(row) + "\n")

            return on_sample

        subs = []
        for topic in args.topics:
            key = args.key if topic == "raw" else f"bridgenav/{args.robot}/{RECORDABLE[topic]}"
            subs.append(session.declare_subscriber(key, writer(topic)))
        print(f"recording {args.topics} ({args.config})", file=sys.stderr, flush=True)
        stop.wait()
        for s in subs:
            s.undeclare()
    return 0


def _publish(args: argparse.Namespace) -> int:
    import zenoh

    stop = threading.Event()
    _stop_on_signals(stop)
    with zenoh.open(_connect_config(args.config)) as session:
        pub = session.declare_publisher(args.key)
        print(f"publishing on {args.key} ({args.config})", file=sys.stderr, flush=True)
        n = 0
        while not stop.wait(1.0 / args.rate_hz):
            pub.put(f"{n} {time.time_ns()}".encode())
            n += 1
    return 0


def _goal(args: argparse.Namespace) -> int:
    """Publish one mission goal (as an operator would), wait for its route."""
    import zenoh

    from bridgenav.msgs import Header, MissionGoalMsg, Pose2DMsg, RouteMsg, decode, encode, keys
    from bridgenav.services.launcher import wait_until

    with zenoh.open(_connect_config(args.config)) as session:
        routes = session.declare_subscriber(keys.route(args.robot),
                                            zenoh.handlers.FifoChannel(64))
        pub = session.declare_publisher(keys.goal(args.robot),
                                        congestion_control=zenoh.CongestionControl.BLOCK)
        if not wait_until(lambda: pub.matching_status.matching, args.timeout_s):
            print("no subscriber of the goal key", file=sys.stderr, flush=True)
            return 1
        pub.put(encode(MissionGoalMsg(
            header=Header(stamp_ns=time.time_ns(), frame_id="map", seq=0),
            goal_id=args.goal_id, start=Pose2DMsg(x_m=args.x, y_m=args.y, yaw_rad=args.yaw),
            end="farthest", request_frame=True)))
        print(f"goal {args.goal_id} published", file=sys.stderr, flush=True)
        deadline = time.monotonic() + args.timeout_s
        while time.monotonic() < deadline:
            sample = routes.try_recv()
            if sample is None:
                time.sleep(0.01)
                continue
            if decode(sample.payload.to_bytes(), RouteMsg).plan_id == args.goal_id:
                print(f"route of goal {args.goal_id} seen", file=sys.stderr, flush=True)
                return 0
    print(f"no route of goal {args.goal_id} within {args.timeout_s} s", file=sys.stderr)
    return 1


def _watch_status(args: argparse.Namespace) -> int:
    """Ask the door who is alive, again and again, exactly as ``bridgenav status`` does."""
    from bridgenav.services.hub import live_services

    stop = threading.Event()
    _stop_on_signals(stop)
    print(f"watching status through {args.connect}", file=sys.stderr, flush=True)
    with Path(args.out).open("a", buffering=1) as out:
        while not stop.is_set():
            t0 = time.time_ns()
            try:
                report = live_services(args.connect, timeout_s=2.0)
                row: dict[str, Any] = {"services": [s.name for s in report.services],
                                       "errors": list(report.errors)}
            except Exception as err:  # an unreachable door is a row too
                row = {"services": None, "errors": [f"{type(err).__name__}: {err}"[:300]]}
            row.update(topic="status", t0_ns=t0, recv_ns=time.time_ns())
            out.write(json.dumps(row) + "\n")
            stop.wait(args.period_s)
    return 0


def _live(args: argparse.Namespace) -> int:
    """Print the names of the live services as a JSON list, asked with a config file."""
    import zenoh

    with zenoh.open(_connect_config(args.config)) as session:
        names = sorted({str(r.ok.key_expr).rsplit("/", 1)[1]
                        for r in session.liveliness().get(f"bridgenav/{args.robot}/health/*",
                                                          timeout=args.timeout_s)
                        if r.ok is not None})
    print(json.dumps(names))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """The in-namespace tool: ``record``, ``publish``, ``watch-status``, ``goal``, ``live``."""
    parser = argparse.ArgumentParser(prog="_nstool.py")
    sub = parser.add_subparsers(dest="cmd", required=True)
    rec = sub.add_parser("record", help="write received samples as JSON lines")
    rec.add_argument("--config", required=True, help="Zenoh JSON5 config file")
    rec.add_argument("--robot", default="ara1")
    rec.add_argument("--out", required=True)
    rec.add_argument("--key", default="bridgenav/**", help="the key of the 'raw' topic")
    rec.add_argument("topics", nargs="+", choices=[*RECORDABLE, "raw"])
    pub = sub.add_parser("publish", help="publish '<n> <time_ns>' at a fixed rate")
    pub.add_argument("--config", required=True, help="Zenoh JSON5 config file")
    pub.add_argument("--key", required=True)
    pub.add_argument("--rate-hz", type=float, default=20.0)
    watch = sub.add_parser("watch-status", help="poll the door's live services as JSON lines")
    watch.add_argument("--connect", required=True)
    watch.add_argument("--out", required=True)
    watch.add_argument("--period-s", type=float, default=0.02)
    live = sub.add_parser("live", help="print the live services' names (a JSON list)")
    live.add_argument("--config", required=True, help="Zenoh JSON5 config file")
    live.add_argument("--robot", default="ara1")
    live.add_argument("--timeout-s", type=float, default=3.0)
    goal = sub.add_parser("goal", help="publish one mission goal and wait for its route")
    goal.add_argument("--config", required=True, help="Zenoh JSON5 config file")
    goal.add_argument("--robot", default="ara1")
    goal.add_argument("--goal-id", type=int, required=True)
    for name in ("x", "y", "yaw"):
        goal.add_argument(f"--{name}", type=float, required=True)
    goal.add_argument("--timeout-s", type=float, default=60.0)
    args = parser.parse_args(argv)
    tools = {"record": _record, "publish": _publish, "watch-status": _watch_status,
             "goal": _goal, "live": _live}
    return tools[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
