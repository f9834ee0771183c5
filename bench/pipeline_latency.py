"""End-to-end latency: a cloud published -> the first velocity command, through the services.

Usage: ``python bench/pipeline_latency.py [--quick] [--shape cross]``

The stack is the demo's (hub + perception, route planner, path planner, motion controller
as separate processes on loopback, each a Zenoh client of the hub); this script plays the
robot and the mission: it publishes the robot's pose at 50 Hz, a goal asking for a frame,
then one cloud (captured once, outside the timer, re-stamped each round), and times the
arrival of the structure, route, path, trajectory and first velocity command of that goal at
its own observer (one process, one monotonic clock).

Baseline, same process, same inputs: the library calls in sequence with no transport
(``perceive`` -> ``route_endpoints`` + ``inspection_route`` -> ``plan_path`` ->
``time_parameterize`` -> the first ``TrackingController.command``). The ratio is what the
distributed stack costs over calling the functions directly (serialisation, the hub hop,
process scheduling on a shared machine, the services' 20 ms polling).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import threading
import time
from importlib.metadata import version

import numpy as np
import zenoh

from bridgenav.config import ZenohSettings
from bridgenav.control import TrackingController
from bridgenav.goal import route_endpoints
from bridgenav.msgs import (
    Header,
    MissionGoalMsg,
    PointCloudMsg,
    Pose2DMsg,
    RigidTransformMsg,
    RobotPoseMsg,
    encode,
    keys,
)
from bridgenav.pipeline import perceive
from bridgenav.postman import inspection_route
from bridgenav.robot import RobotModel
from bridgenav.rrt import PlannerOptions, plan_path
from bridgenav.services.launcher import Stack, free_door
from bridgenav.services.observer import Observer
from bridgenav.services.runner import zenoh_config
from bridgenav.sim.camera import DepthCamera
from bridgenav.sim.structures import make_structure
from bridgenav.trajectory import time_parameterize

SEED = 0
STAGES = ("structure", "route", "path", "trajectory", "first cmd_vel")
_TOPICS = ("perception/structure", "plan/route", "plan/path", "control/trajectory")


def _in_process(points: np.ndarray, cloud: PointCloudMsg, pose: np.ndarray, seed: int
                ) -> list[float]:
    """Cumulative seconds at the end of each stage, calling the library directly."""
    robot = RobotModel()
    t0 = time.perf_counter()
    st = perceive(points, transform=cloud.map_from_camera())
    t1 = time.perf_counter()
    a, b = route_endpoints(st.graph, pose)
    route = inspection_route(st.graph, a, b)
    t2 = time.perf_counter()
    xy = {v.id: (v.x_m, v.y_m) for v in st.graph.vertices}
    path = plan_path(st.steel, np.array([xy[v] for v in route.walk]), pose, robot=robot,
                     seed=seed, options=PlannerOptions())  # the path planner's options
    t3 = time.perf_counter()
    traj = time_parameterize(path.poses, robot, limit_fraction=0.9)
    traj.sample(rate_hz=50.0)  # the controller publishes the samples
    t4 = time.perf_counter()
    TrackingController(robot).command(traj.at_time(0.0), pose)
    t5 = time.perf_counter()
    return [t - t0 for t in (t1, t2, t3, t4, t5)]


def bench_end_to_end(*, shape: str = "cross", rounds: int = 5, seed: int = SEED
                     ) -> list[tuple[str, float, float, float, float]]:
    """Rows ``(stage, stack median s, stack best s, in-process median s, ratio)``;
    times are cumulative from the cloud's publication."""
    structure = make_structure(shape, seed=seed)
    frame = DepthCamera().capture(structure, structure.view_pose, seed=seed)
    pose = np.asarray(structure.view_pose, dtype=np.float64)
    pose2d = Pose2DMsg(x_m=float(pose[0]), y_m=float(pose[1]), yaw_rad=float(pose[2]))
    extrinsic = RigidTransformMsg.from_transform(frame.extrinsic)
    template = PointCloudMsg(header=Header.now("camera"), points=frame.points, robot_pose=pose2d,
                          camera_extrinsic=extrinsic)
    base = [_in_process(frame.points, template, pose, seed) for _ in range(rounds)]

    door = free_door()
    stack_rows: list[list[float]] = []
    with tempfile.TemporaryDirectory(prefix="bench-pipeline-") as wd, \
            Stack(wd, door=door, log_level="WARNING") as stack:
        stack.start("hub")
        for name in ("perception", "route_planner", "path_planner", "motion_controller"):
            stack.start(name, **({"seed": seed} if name == "path_planner" else {}))
        stack.wait_live(["hub", "perception", "route_planner", "path_planner",
                         "motion_controller"], timeout_s=60.0)
        obs = stack.observer()
        session = zenoh.open(zenoh_config(ZenohSettings(mode="client", connect=(door,))))
        stop = threading.Event()

        def publish_pose() -> None:
            while not stop.wait(0.02):
                session.put(keys.pose(), encode(RobotPoseMsg(
                    header=Header.now("map"), x_m=pose2d.x_m, y_m=pose2d.y_m,
                    yaw_rad=pose2d.yaw_rad)))

        poser = threading.Thread(target=publish_pose, daemon=True)
        poser.start()
        try:
            for goal_id in range(rounds):
                stack_rows.append(_one_round(session, obs, template, pose2d, goal_id))
        finally:
            stop.set()
            poser.join(1.0)
            session.close()
    rows = []
    for k, stage in enumerate(STAGES):
        runs = [r[k] for r in stack_rows]
        ref = statistics.median(b[k] for b in base)
        med = statistics.median(runs)
        rows.append((stage, med, min(runs), ref, med / ref if ref > 0 else float("nan")))
    return rows


def _one_round(session: zenoh.Session, obs: Observer, template: PointCloudMsg, pose2d: Pose2DMsg,
               goal_id: int) -> list[float]:
    goal = MissionGoalMsg(header=Header.now("map"), goal_id=goal_id, start=pose2d,
                       request_frame=True)
    session.put(keys.goal(), encode(goal))
    time.sleep(0.1)  # the route planner holds the goal before the frame comes
    cloud = template.model_copy(update={"header": Header.now("camera", seq=goal_id)})
    data = encode(cloud)
    n_cmd = len(obs.arrival_times("control/cmd_vel"))
    t0 = time.monotonic()
    session.put(keys.cloud(), data)

    def got(o: Observer) -> bool:
        tr = o.last("control/trajectory")
        return (tr is not None and tr.msg.plan_id == goal_id
                and any(t > tr.t_s for t in o.arrival_times("control/cmd_vel")[n_cmd:]))

    if not obs.wait_for(got, 60.0):
        raise RuntimeError(f"round {goal_id}: no velocity command within 60 s")
    stamps = []
    for topic in _TOPICS:
        r = next(r for r in obs.received(topic) if r.t_s >= t0
                 and getattr(r.msg, "plan_id", None) in (None, goal_id))
        stamps.append(r.t_s - t0)
    traj_t = t0 + stamps[-1]
    first_cmd = next(t for t in obs.arrival_times("control/cmd_vel")[n_cmd:]
                     if t > traj_t)
    stamps.append(first_cmd - t0)
    return stamps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 rounds (< 60 s)")
    ap.add_argument("--shape", default="cross")
    ap.add_argument("--rounds", type=int, default=None)
    args = ap.parse_args()
    rounds = args.rounds or (3 if args.quick else 7)
    print(f"bench/pipeline_latency.py  shape={args.shape}  seed={SEED}  rounds={rounds}  "
          f"cpus={os.cpu_count()}  python {platform.python_version()}  "
          f"zenoh {version('eclipse-zenoh')}  numpy {np.__version__}  "
          f"shapely {version('shapely')}  ruckig {version('ruckig')}")
    print_table(bench_end_to_end(shape=args.shape, rounds=rounds))


def print_table(rows: list[tuple[str, float, float, float, float]]) -> None:
    print("\ncloud published -> each stage's output arrives (cumulative, seconds)")
    print(f"{'stage':<16}{'stack median':>14}{'stack best':>12}{'in-process':>12}{'ratio':>8}")
    for stage, med, best, ref, ratio in rows:
        print(f"{stage:<16}{med:>14.3f}{best:>12.3f}{ref:>12.3f}{ratio:>8.2f}")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
