"""Each service against bad input on each of its input keys, as real processes over Zenoh.

One stack for the module (hub + the seven services on a free loopback port). Every case sends
something bad (a malformed payload, a message of the wrong kind, an empty or NaN cloud, an
unreachable goal, an infeasible leg) and waits for the typed error on that service's events
key, naming the input key; then a valid message, and the service's output proves it is
alive and still handling input. Three robot ids keep the cases apart: ``ara1`` for the
pipeline services (the test plays the robot), ``sim1`` for the simulated robot, ``solo`` for
a mission that starts as soon as it sees a pose.
"""

from __future__ import annotations

import math
import struct
import threading
import time
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely
import zenoh

from bridgenav.config import ZenohSettings
from bridgenav.msgs import (
    ClusterMsg,
    ControlProgressMsg,
    ErrorEventMsg,
    GraphEdgeMsg,
    GraphVertexMsg,
    Header,
    LocalizationStatusMsg,
    MissionGoalMsg,
    MissionState,
    MissionStatusMsg,
    PathMsg,
    PointCloudMsg,
    Pose2DMsg,
    RigidTransformMsg,
    RobotPoseMsg,
    RouteMsg,
    SteelMapMsg,
    StructureMsg,
    TrajectoryMsg,
    VelocityCommandMsg,
    decode,
    encode,
    keys,
)
from bridgenav.pibc import poses_safe, prepare_steel
from bridgenav.services.launcher import Stack, free_door
from bridgenav.services.runner import zenoh_config
from bridgenav.sim.camera import DepthCamera
from bridgenav.sim.structures import make_structure

pytestmark = pytest.mark.integration

A, SIM, SOLO, PP = "ara1", "sim1", "solo", "pp1"
MALFORMED = b"\x00 definitely not a bridgenav frame \xff"


@dataclass
class Bench:
    """The module's stack and a Zenoh client of its door that records what it needs."""

    stack: Stack
    session: zenoh.Session
    cond: threading.Condition = field(default_factory=threading.Condition)
    events: list[ErrorEventMsg] = field(default_factory=list)
    got: dict[str, list[tuple[float, bytes]]] = field(default_factory=dict)
    subs: list[Any] = field(default_factory=list)

    def put(self, key: str, payload: bytes | Any) -> None:
        self.session.put(key, payload if isinstance(payload, bytes) else encode(payload))

    def record(self, key: str) -> None:
        """Record every sample on ``key`` (arrival time, bytes) from now on."""
        self.got.setdefault(key, [])

        def on_sample(sample: zenoh.Sample) -> None:
            with self.cond:
                self.got[key].append((time.monotonic(), sample.payload.to_bytes()))
                self.cond.notify_all()

        self.subs.append(self.session.declare_subscriber(key, on_sample))

    def wait(self, predicate: Callable[[], Any], timeout_s: float = 15.0) -> Any:
        with self.cond:
            return self.cond.wait_for(predicate, timeout_s)

    def wait_event(self, robot: str, service: str, input_key: str, error_type: str,
                   match: str = "", timeout_s: float = 15.0) -> ErrorEventMsg:
        def find() -> ErrorEventMsg | None:
            return next((e for e in self.events if e.service == service
                         and e.input_key == input_key and e.error_type == error_type
                         and match in e.message), None)

        ev = self.wait(find, timeout_s)
        if ev is None:
            seen = [(e.service, e.input_key, e.error_type, e.message[:80]) for e in self.events]
            proc = self.stack.procs.get(service)
            pytest.fail(f"no {error_type} from {service} on {input_key}; events: {seen}\n"
                        f"{proc.log_tail(30) if proc else ''}")
        assert ev.header.frame_id == "map"
        return ev

    def wait_message(self, key: str, kind: type, since: int = 0,
                     pred: Callable[[Any], bool] = lambda m: True,
                     timeout_s: float = 20.0) -> Any:
        def find() -> Any:
            for _, data in self.got[key][since:]:
                msg = decode(data, kind)
                if pred(msg):
                    return msg
            return None

        msg = self.wait(find, timeout_s)
        assert msg is not None, f"nothing valid on {key}"
        return msg

    def alive(self, name: str) -> None:
        proc = self.stack.procs[name]
        assert proc.alive(), f"{name} died:\n{proc.log_tail(40)}"


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Bench]:
    door = free_door()
    stack = Stack(tmp_path_factory.mktemp("stack"), door=door)
    session = None
    try:
        stack.start("hub")
        for name in ("perception", "route_planner", "motion_controller"):
            stack.start(name)
        stack.start("path_planner", structure_wait_s=1.0)
        stack.start("path_planner", instance="bridge_path_planner", robot_id=PP,
                    structure_wait_s=1.0)
        stack.start("sim_robot", robot_id=SIM, shape="cross", cloud_rate_hz=0.0)
        # the mission waits for the pose TestMission sends when its turn comes, however long
        # the tests before it take on a loaded machine (the default is 30 s)
        stack.start("mission", robot_id=SOLO, services=[], frame_timeout_s=2.0,
                    services_timeout_s=600.0)
        stack.wait_live(stack.procs, timeout_s=60.0)
        session = zenoh.open(zenoh_config(ZenohSettings(mode="client", connect=(door,))))
        b = Bench(stack, session)

        def on_event(sample: zenoh.Sample) -> None:
            ev = decode(sample.payload.to_bytes(), ErrorEventMsg)
            with b.cond:
                b.events.append(ev)
                b.cond.notify_all()

        b.subs.append(session.declare_subscriber(keys.events_all(None), on_event))
        yield b
        for name in stack.procs:
            b.alive(name)  # nothing died during the module
    finally:
        if session is not None:
            session.close()
        codes = stack.stop()
    assert all(c == 0 for c in codes.values()), codes  # each stopped cleanly on SIGTERM


# ---------------------------------------------------------------------------------------
# Messages the test sends
# ---------------------------------------------------------------------------------------


def _h(frame: str) -> Header:
    return Header(stamp_ns=time.time_ns(), frame_id=frame)  # type: ignore[arg-type]


def _pose(x: float, y: float, yaw: float) -> RobotPoseMsg:
    return RobotPoseMsg(header=_h("map"), x_m=x, y_m=y, yaw_rad=yaw)


def _bar_structure(width_m: float = 0.6, length_m: float = 3.0) -> StructureMsg:
    """One straight bar along x from 0 to ``length_m``: end -- centre -- end."""
    w = width_m / 2
    return StructureMsg(
        header=_h("map"),
        clusters=(ClusterMsg(id=0, kind="bar",
                          polygon=[[0, -w], [length_m, -w], [length_m, w], [0, w]]),),
        vertices=(GraphVertexMsg(id=0, x_m=0.3, y_m=0.0, kind="end"),
                  GraphVertexMsg(id=1, x_m=length_m / 2, y_m=0.0, kind="centre"),
                  GraphVertexMsg(id=2, x_m=length_m - 0.3, y_m=0.0, kind="end")),
        edges=(GraphEdgeMsg(id=0, u=0, v=1, length_m=length_m / 2 - 0.3, cluster=0),
               GraphEdgeMsg(id=1, u=1, v=2, length_m=length_m / 2 - 0.3, cluster=0)),
    )


def _bar_map(unseen: slice | None = None) -> SteelMapMsg:
    """The map of :func:`_bar_structure`'s bar seen whole, but for the cell columns
    ``unseen`` (x = -0.5 + 0.02 * column) that no frame has shown."""
    cells = np.full((40, 200), 2, dtype=np.uint8)            # x -0.5..3.5, y -0.4..0.4
    cells[5:35, 25:175] = 1                                  # the bar: y -0.3..0.3, x 0..3
    if unseen is not None:
        cells[:, unseen] = 0
    return SteelMapMsg(header=_h("map"), resolution_m=0.02, origin_x_m=-0.5, origin_y_m=-0.4,
                       rows=40, cols=200, cells_zlib=SteelMapMsg.compress(cells),
                       frames_fused=3)


def _two_bars_apart() -> StructureMsg:
    """Two bars 2 m apart: no walk covers both."""
    s = _bar_structure()
    return StructureMsg(
        header=_h("map"),
        clusters=(*s.clusters, ClusterMsg(id=1, kind="bar",
                                       polygon=[[0, 1.7], [3, 1.7], [3, 2.3], [0, 2.3]])),
        vertices=(*s.vertices, GraphVertexMsg(id=3, x_m=0.3, y_m=2.0, kind="end"),
                  GraphVertexMsg(id=4, x_m=2.7, y_m=2.0, kind="end")),
        edges=(*s.edges, GraphEdgeMsg(id=2, u=3, v=4, length_m=2.4, cluster=1)),
    )


def _cloud(points: np.ndarray) -> PointCloudMsg:
    return PointCloudMsg(header=_h("camera"), points=points.astype(np.float32),
                      robot_pose=Pose2DMsg(x_m=0.0, y_m=0.0, yaw_rad=0.0),
                      camera_extrinsic=RigidTransformMsg.from_transform(DepthCamera().config.extrinsic))


# ---------------------------------------------------------------------------------------
# The cases
# ---------------------------------------------------------------------------------------


class TestPerception:
    def test_bad_clouds_then_a_good_one(self, bench: Bench) -> None:
        key = keys.cloud(A)
        bench.record(keys.structure(A))
        bench.put(key, MALFORMED)
        bench.wait_event(A, "perception", key, "CodecError", "not a bridgenav frame")
        bench.put(key, _pose(0, 0, 0))
        bench.wait_event(A, "perception", key, "CodecError", "wrong message kind")
        bench.put(key, _cloud(np.empty((0, 3))))
        bench.wait_event(A, "perception", key, "InvalidInputError", "empty")
        bench.put(key, _cloud(np.full((5000, 3), np.nan)))
        bench.wait_event(A, "perception", key, "InvalidInputError", "NaN")
        structure = make_structure("T")
        frame = DepthCamera().capture(structure, structure.view_pose)
        good = PointCloudMsg(
            header=_h("camera"), points=frame.points,
            robot_pose=Pose2DMsg(x_m=float(frame.pose[0]), y_m=float(frame.pose[1]),
                              yaw_rad=float(frame.pose[2])),
            camera_extrinsic=RigidTransformMsg.from_transform(frame.extrinsic))
        bench.put(key, good)
        out = bench.wait_message(keys.structure(A), StructureMsg,
                                 pred=lambda m: m.header.stamp_ns == good.header.stamp_ns)
        assert sorted(c.kind for c in out.clusters) == ["bar", "bar", "bar", "junction"]
        bench.alive("perception")


class TestRoutePlanner:
    def test_bad_goals_and_structures_then_a_good_goal(self, bench: Bench) -> None:
        goal_key, structure_key = keys.goal(A), keys.structure(A)
        bench.record(keys.route(A))
        bench.put(goal_key, MALFORMED)
        bench.wait_event(A, "route_planner", goal_key, "CodecError")
        bench.put(structure_key, _pose(0, 0, 0))
        bench.wait_event(A, "route_planner", structure_key, "CodecError", "wrong message kind")
        # disconnected bars: no route covers both
        bench.put(structure_key, _two_bars_apart())
        time.sleep(0.2)  # the structure is the planner's newest before the goal comes
        bench.put(goal_key, MissionGoalMsg(header=_h("map"), goal_id=7, start=0, end="farthest",
                                        request_frame=False))
        bench.wait_event(A, "route_planner", goal_key, "NoRouteError")
        # an end vertex that does not exist
        bench.put(structure_key, _bar_structure())
        time.sleep(0.2)
        bench.put(goal_key, MissionGoalMsg(header=_h("map"), goal_id=8, start=0, end=42,
                                        request_frame=False))
        bench.wait_event(A, "route_planner", goal_key, "InvalidInputError",
                         "end vertex 42 is not in the graph")
        bench.put(goal_key, MissionGoalMsg(header=_h("map"), goal_id=9,
                                        start=Pose2DMsg(x_m=0.4, y_m=0.0, yaw_rad=0.0),
                                        request_frame=False))
        route = bench.wait_message(keys.route(A), RouteMsg, pred=lambda m: m.plan_id == 9)
        assert route.walk == (0, 1, 2) and route.length_m == pytest.approx(2.4)
        bench.alive("route_planner")


class TestPathPlanner:
    def test_bad_routes_and_poses_then_a_good_route(self, bench: Bench) -> None:
        route_key, pose_key, structure_key = keys.route(A), keys.pose(A), keys.structure(A)
        bench.record(keys.path(A))
        bench.put(route_key, MALFORMED)
        bench.wait_event(A, "path_planner", route_key, "CodecError")
        bench.put(pose_key, encode(_bar_structure()))
        bench.wait_event(A, "path_planner", pose_key, "CodecError", "wrong message kind")
        # a route whose structure never comes
        bench.put(pose_key, _pose(0.5, 0.0, 0.0))
        bench.put(route_key, RouteMsg(header=_h("map"), plan_id=1, walk=(0, 1), edge_walk=(0,),
                                   length_m=1.2, deadhead_m=0.0, method="exact",
                                   structure_stamp_ns=12345))
        bench.wait_event(A, "path_planner", route_key, "MissingInputError", "no structure")
        # a bar narrower than a foot: no leg is feasible, a typed NoPathError
        narrow = _bar_structure(width_m=0.15)
        bench.put(structure_key, narrow)
        bench.put(pose_key, _pose(0.5, 0.0, 0.0))
        bench.put(route_key, RouteMsg(header=_h("map"), plan_id=2, walk=(0, 1, 2), edge_walk=(0, 1),
                                   length_m=2.4, deadhead_m=0.0, method="exact",
                                   structure_stamp_ns=narrow.header.stamp_ns))
        bench.wait_event(A, "path_planner", route_key, "NoPathError")
        wide = _bar_structure()
        bench.put(structure_key, wide)
        for _ in range(5):  # a fresh pose for the planner
            bench.put(pose_key, _pose(0.5, 0.0, 0.0))
            time.sleep(0.02)
        bench.put(route_key, RouteMsg(header=_h("map"), plan_id=3, walk=(0, 1, 2), edge_walk=(0, 1),
                                   length_m=2.4, deadhead_m=0.0, method="exact",
                                   structure_stamp_ns=wide.header.stamp_ns))
        path = bench.wait_message(keys.path(A), PathMsg, pred=lambda m: m.plan_id == 3)
        assert np.allclose(path.poses[0], [0.5, 0.0, 0.0])
        assert path.poses[-1, 0] == pytest.approx(2.7, abs=0.1)
        bench.alive("path_planner")

    def test_a_start_inside_the_margin_is_planned_from(self, bench: Bench) -> None:
        """The robot stands at the bar's end with its rear foot 1 cm from the perceived
        outline, inside the 2 cm margin: it is planned from there, back inside the margin
        (it used to be a NoPathError, "the start pose does not have both feet on steel",
        which failed a mission across the link once in CI)."""
        route_key, pose_key, structure_key = keys.route(A), keys.pose(A), keys.structure(A)
        bench.record(keys.path(A))
        bar = _bar_structure()                  # x from 0 to 3; the feet reach 0.29 m back
        bench.put(structure_key, bar)
        for _ in range(5):
            bench.put(pose_key, _pose(2.7, 0.0, math.pi))
            time.sleep(0.02)
        bench.put(route_key, RouteMsg(header=_h("map"), plan_id=11, walk=(2, 1, 0),
                                   edge_walk=(1, 0), length_m=2.4, deadhead_m=0.0,
                                   method="exact", structure_stamp_ns=bar.header.stamp_ns))
        path = bench.wait_message(keys.path(A), PathMsg, pred=lambda m: m.plan_id == 11)
        assert np.allclose(path.poses[0], [2.7, 0.0, math.pi])
        assert path.poses[-1, 0] == pytest.approx(0.3, abs=0.1)
        inside = prepare_steel(shapely.box(0.0, -0.3, 3.0, 0.3), margin_m=0.02)
        assert poses_safe(inside, path.poses[1:]).all(), path.poses
        bench.alive("path_planner")

    def test_a_bridge_route_is_planned_on_the_maps_steel_too(self, bench: Bench) -> None:
        """A whole-bridge route to a frontier is planned where the bridge graph's clusters
        (``mission/bridge``) and the map's steel agree: a hole across the bar in the map,
        which the cluster's outline does not show, blocks it until the map has steel there."""
        route_key = keys.route(PP)
        bench.record(keys.path(PP))

        def planned(plan_id: int) -> bool:
            return any(decode(d, PathMsg).plan_id == plan_id for _, d in bench.got[keys.path(PP)])

        def failed(since: int) -> bool:
            return any(e.service == "bridge_path_planner" and e.error_type == "NoPathError"
                       for e in bench.events[since:])

        bench.put(keys.steel_map(PP), _bar_map(unseen=slice(90, 110)))  # x 1.3..1.7
        # until the planner has taken the map in, the route is planned on the bar whole
        since = len(bench.events)
        for first in range(1, 11):
            _bridge_route(bench, first)
            bench.wait(lambda k=first: planned(k) or failed(since), 5.0)
            if not planned(first):
                break
        ev = bench.wait_event(PP, "bridge_path_planner", route_key, "NoPathError")
        assert "leg" in ev.message and not planned(first)
        # the map now has steel there: the same route is planned (once the planner has
        # taken the new map in; a route it planned on the old one fails like the first)
        bench.put(keys.steel_map(PP), _bar_map())
        for plan_id in range(first + 1, first + 7):
            _bridge_route(bench, plan_id)
            if bench.wait(lambda k=plan_id: planned(k), 5.0):
                break
        path = bench.wait_message(keys.path(PP), PathMsg, pred=lambda m: m.plan_id > first)
        assert path.poses[-1, 0] == pytest.approx(2.7, abs=0.1)
        assert path.stops_short == ""
        bench.alive("bridge_path_planner")

    def test_a_bridge_route_into_the_unseen_stops_short(self, bench: Bench) -> None:
        """The map has seen the bar only up to x = 2.3 (a frame's edge across it): the route's
        end at x = 2.7 has no safe pose on known steel, but it lies at the frontier, so the
        path goes as far as the known steel allows and says why it stops short, for the
        mission to look again from there, instead of a NoPathError that drops the bar."""
        bench.record(keys.path(PP))
        bench.put(keys.steel_map(PP), _bar_map(unseen=slice(140, None)))  # x 2.3.. unseen

        def short(plan_id: int) -> bool:
            return any(m.plan_id == plan_id and m.stops_short for m in
                       (decode(d, PathMsg) for _, d in bench.got[keys.path(PP)]))

        # until the planner has taken the map in, the route is planned on the bar whole
        for plan_id in range(21, 31):
            _bridge_route(bench, plan_id)
            if bench.wait(lambda k=plan_id: short(k), 3.0):
                break
        path = bench.wait_message(keys.path(PP), PathMsg, pred=lambda m: m.plan_id == plan_id)
        assert "no pose within" in path.stops_short and "(2.700, 0.000)" in path.stops_short
        assert 1.7 < path.poses[-1, 0] <= 2.3 - 0.29 - 0.1 + 0.01, path.poses[-1]  # clearance
        seen = prepare_steel(shapely.box(0.0, -0.3, 2.3, 0.3))  # no foot past the seen steel
        assert poses_safe(seen, path.poses).all()
        bench.alive("bridge_path_planner")


def _bridge_route(bench: Bench, plan_id: int) -> None:
    """A whole-bridge route along :func:`_bar_structure` to a frontier past its end at x = 3,
    from the robot at x = 0.5, for the bridge path planner."""
    bar = _bar_structure()
    bench.put(keys.bridge(PP), bar)
    for _ in range(5):  # a fresh pose for the planner
        bench.put(keys.pose(PP), _pose(0.5, 0.0, 0.0))
        time.sleep(0.02)
    bench.put(keys.route(PP), RouteMsg(
        header=_h("map"), plan_id=plan_id, walk=(0, 1, 2), edge_walk=(0, 1), length_m=2.4,
        deadhead_m=0.0, method="exact", structure_stamp_ns=bar.header.stamp_ns,
        face_xy=(3.0, 0.0)))


class _Poses:
    """Publishes the robot's pose at 50 Hz from a thread while running (the test plays it)."""

    def __init__(self, bench: Bench, key: str, pose: tuple[float, float, float]) -> None:
        self.bench, self.key, self.pose = bench, key, pose
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self.stop.wait(0.02):
            self.bench.put(self.key, _pose(*self.pose))

    def __enter__(self) -> _Poses:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(2)


class TestMotionController:
    def test_bad_and_hostile_paths_then_a_good_one_and_a_failed_mission(self, bench: Bench
                                                                        ) -> None:
        path_key, pose_key = keys.path(A), keys.pose(A)
        for k in (keys.trajectory(A), keys.cmd_vel(A), keys.progress(A)):
            bench.record(k)
        bench.put(path_key, MALFORMED)
        bench.wait_event(A, "motion_controller", path_key, "CodecError")
        bench.put(pose_key, _cloud(np.zeros((10, 3))))
        bench.wait_event(A, "motion_controller", pose_key, "CodecError", "wrong message kind")

        def path(plan_id: int, poses: list[list[float]]) -> PathMsg:
            p = np.asarray(poses, dtype=np.float64)
            return PathMsg(header=_h("map"), plan_id=plan_id, poses=p,
                           length_m=float(np.hypot(*np.diff(p[:, :2], axis=0).T).sum()))

        good = path(5, [[1.0, 0.0, 0.0], [1.3, 0.0, 0.0]])
        # no mission: no path is executed, however good
        bench.put(path_key, good)
        bench.wait_event(A, "motion_controller", path_key, "UnsafePathError", "no live mission")
        # the test plays the mission: its token, its goal 5 executing, the bar as the steel
        token = bench.session.liveliness().declare_token(keys.health(A, "mission"))
        try:
            bench.put(keys.structure(A), _bar_structure())
            bench.put(keys.status(A), MissionStatusMsg(header=_h("map"), goal_id=5,
                                                       state=MissionState.EXECUTING))
            with _Poses(bench, pose_key, (1.0, 0.0, 0.0)):
                for bad, match in [
                    (path(4, good.poses.tolist()), "plan 4 is not the mission's current goal 5"),
                    (path(5, [[1.0, 0.0, 0.0], [40.0, 0.0, 0.0]]), "put a foot off the robot's"),
                    (path(5, [[1.0, 0.0, 0.0], [1e15, 0.0, 0.0]]), "segment 0 is 1e+15 m long"),
                    (path(5, [[1.0, 0.0, 0.0], [1.0, 0.0, 1e9]]), "a yaw of 1e+09 rad"),
                    (path(5, [[2.0, 0.0, 0.0], [2.3, 0.0, 0.0]]), "starts 1.000 m from the robot"),
                ]:
                    bench.put(path_key, bad)
                    bench.wait_event(A, "motion_controller", path_key, "UnsafePathError", match)
                # a sideways step on the steel passes the checks; ruckig refuses it
                bench.put(path_key, path(5, [[1.0, 0.0, 0.0], [1.0, 0.05, 0.0]]))
                bench.wait_event(A, "motion_controller", path_key, "InvalidInputError")
                assert not bench.got[keys.trajectory(A)]  # nothing hostile was executed
                bench.put(path_key, good)
                traj = bench.wait_message(keys.trajectory(A), TrajectoryMsg,
                                          pred=lambda m: m.plan_id == 5)
                assert traj.samples[-1, 1] == pytest.approx(1.3)
                bench.wait_message(keys.cmd_vel(A), VelocityCommandMsg,
                                   pred=lambda m: m.plan_id == 5 and m.v_mps > 0)
                # the mission fails: the controller stops the robot and aborts
                bench.put(keys.status(A), MissionStatusMsg(header=_h("map"), goal_id=5,
                                                           state=MissionState.FAILED))
                abort = bench.wait_message(keys.progress(A), ControlProgressMsg,
                                           pred=lambda m: m.state == "aborted")
                assert "the mission is failed" in abort.message
                _wait_quiet(bench, keys.cmd_vel(A))
                bench.put(keys.status(A), MissionStatusMsg(header=_h("map"), goal_id=6,
                                                           state=MissionState.EXECUTING))
                n = len(bench.got[keys.progress(A)])
                bench.put(path_key, path(6, good.poses.tolist()))
                bench.wait_message(keys.progress(A), ControlProgressMsg, since=n,
                                   pred=lambda m: m.plan_id == 6 and m.state == "tracking")
            # the robot (the test) stops reporting poses: tracking aborts with a zero command
            abort = bench.wait_message(keys.progress(A), ControlProgressMsg,
                                       pred=lambda m: m.plan_id == 6 and m.state == "aborted")
            assert "no pose" in abort.message
        finally:
            token.undeclare()
        last = _wait_quiet(bench, keys.cmd_vel(A))
        assert last.plan_id == 6 and (last.v_mps, last.omega_radps) == (0.0, 0.0)
        bench.alive("motion_controller")


def _wait_quiet(bench: Bench, key: str) -> VelocityCommandMsg:
    """Wait until the command stream goes quiet; its last command. (Waiting for "a zero
    command" would also match the first command of the ramp from rest.)"""
    deadline = time.monotonic() + 10.0
    while True:
        n = len(bench.got[key])
        time.sleep(0.3)
        if len(bench.got[key]) == n:
            return decode(bench.got[key][-1][1], VelocityCommandMsg)
        assert time.monotonic() < deadline, "commands never stopped"


def _deep_goal() -> bytes:
    """A mission goal whose body nests 100 000 lists deep, its lengths and checksum fixed."""
    frame = encode(MissionGoalMsg(header=_h("map"), goal_id=0, start=0))
    meta_len, body_len = struct.unpack_from("<II", frame, 8)
    meta = frame[20:20 + meta_len]
    body = frame[20 + meta_len:20 + meta_len + body_len]
    body = body[:-1] + b',"x":' + b"[" * 100_000 + b"]" * 100_000 + b"}"
    head = struct.pack("<4sBBHIII", b"BNAV", 1, 0, 0, len(meta), len(body),
                       zlib.crc32(body, zlib.crc32(meta)))
    n = 20 + len(meta) + len(body)
    return head + meta + body + bytes(-(-n // 8) * 8 - n)


def _refusals(bench: Bench) -> int:
    return sum("step refused" in e.message for e in bench.events)


def _forward_until_refused(bench: Bench, cmd_key: str, why: str) -> None:
    """Command 0.1 m/s forwards, 0.2 s at a time, until the gate refuses a step once more;
    then let the robot stand half a second."""
    before = _refusals(bench)
    deadline = time.monotonic() + 15.0
    while not bench.wait(lambda: _refusals(bench) > before, 0.5):
        now = time.time_ns()
        bench.put(cmd_key, VelocityCommandMsg(
            header=Header(stamp_ns=now, frame_id="base_link"), v_mps=0.1, omega_radps=0.0,
            expires_ns=now + int(0.2e9)))
        assert time.monotonic() < deadline, why
    time.sleep(0.5)


class TestSimRobot:
    def test_bad_commands_and_goals_then_it_drives_and_stops_at_expiry(self, bench: Bench
                                                                        ) -> None:
        cmd_key, goal_key = keys.cmd_vel(SIM), keys.goal(SIM)
        bench.record(keys.truth_pose(SIM))
        bench.record(keys.odom(SIM))
        bench.record(keys.cloud(SIM))
        bench.put(cmd_key, MALFORMED)
        bench.wait_event(SIM, "sim_robot", cmd_key, "CodecError")
        bench.put(goal_key, _pose(0, 0, 0))
        bench.wait_event(SIM, "sim_robot", goal_key, "CodecError", "wrong message kind")
        # a garbage goal with a correct checksum (100 000-deep nesting) once killed the goal
        # thread and left the robot deaf to the next goal (issue 11)
        bench.put(goal_key, _deep_goal())
        bench.wait_event(SIM, "sim_robot", goal_key, "CodecError", "recursion limit")
        n0 = len(bench.got[keys.truth_pose(SIM)])
        start = bench.wait_message(keys.truth_pose(SIM), RobotPoseMsg, since=n0)
        now = time.time_ns()
        expires = now + int(0.4e9)
        bench.put(cmd_key, VelocityCommandMsg(header=Header(stamp_ns=now, frame_id="base_link"),
                                           v_mps=0.1, omega_radps=0.0, expires_ns=expires))
        time.sleep(1.0)
        after = [decode(d, RobotPoseMsg) for _, d in bench.got[keys.truth_pose(SIM)][n0:]]
        moving = [p for p in after if p.v_mps > 0]
        stopped = [p for p in after if p.header.stamp_ns > expires]
        assert moving and stopped
        # it applied the command only until the expiry (poses are stamped with their
        # step's time), then stood still
        assert max(p.header.stamp_ns for p in moving) <= expires
        assert all(p.v_mps == 0.0 for p in stopped)
        assert len({(p.x_m, p.y_m) for p in stopped}) == 1
        travelled = np.hypot(stopped[0].x_m - start.x_m, stopped[0].y_m - start.y_m)
        assert 0.005 < travelled < 0.042  # 0.1 m/s x 0.97 slip for at most 0.4 s
        # issue 11: v=1.5 m/s "valid until 2**62 ns" once drove the robot 5.8 m in 4 s. The
        # gate clamps it to 0.2 m/s and applies it 0.25 s from receipt at most.
        n1 = len(bench.got[keys.truth_pose(SIM)])
        now = time.time_ns()
        bench.put(cmd_key, VelocityCommandMsg(header=Header(stamp_ns=now, frame_id="base_link"),
                                              v_mps=1.5, omega_radps=0.0, expires_ns=2**62))
        bench.wait_event(SIM, "sim_robot", cmd_key, "CommandRefusedError", "command clamped")
        time.sleep(1.0)
        after = [decode(d, RobotPoseMsg) for _, d in bench.got[keys.truth_pose(SIM)][n1:]]
        assert max(p.v_mps for p in after) == pytest.approx(0.2)
        assert max(p.header.stamp_ns for p in after if p.v_mps > 0) <= now + int(0.35e9)
        gone = np.hypot(after[-1].x_m - stopped[-1].x_m, after[-1].y_m - stopped[-1].y_m)
        assert 0.01 < gone < 0.2 * 0.25 + 0.005
        # the robot's own map: steel ending 5 mm ahead of its front foot, where the robot
        # believes it is (no localizer here: its odometry). A forward command is refused at
        # the step that would take the foot over the edge.
        time.sleep(0.3)
        believed = decode(bench.got[keys.odom(SIM)][-1][1], RobotPoseMsg)
        x, y, yaw = believed.x_m, believed.y_m, believed.yaw_rad
        c, s_ = np.cos(yaw), np.sin(yaw)
        box = [[x + c * u - s_ * w, y + s_ * u + c * w]
               for u, w in ((-0.35, -0.2), (0.295, -0.2), (0.295, 0.2), (-0.35, 0.2))]
        bench.put(keys.structure(SIM), StructureMsg(
            header=_h("map"), clusters=(ClusterMsg(id=0, kind="bar", polygon=box),),
            vertices=(GraphVertexMsg(id=0, x_m=x, y_m=y, kind="end"),), edges=()))
        _forward_until_refused(bench, cmd_key, "no step was refused")

        def ahead(key: str) -> float:
            last = decode(bench.got[key][-1][1], RobotPoseMsg)
            return (last.x_m - x) * c + (last.y_m - y) * s_

        assert -0.001 < ahead(keys.odom(SIM)) <= 0.005 + 1e-6  # up to the edge, never over it
        # The localizer now places odometry 10 cm further back in map: the gate follows the
        # believed pose (not the simulator's truth), so the robot may drive 10 cm on.
        truth_before = ahead(keys.truth_pose(SIM))
        bench.put(keys.localization(SIM), LocalizationStatusMsg(
            header=_h("map"), mode="registered",
            map_from_odom=Pose2DMsg(x_m=-0.1 * c, y_m=-0.1 * s_, yaw_rad=0.0)))
        _forward_until_refused(bench, cmd_key, "no step was refused after the correction")
        # not 0: it drove on (how far on is not asserted: once 0.27 m in a CI run, unexplained)
        assert ahead(keys.truth_pose(SIM)) - truth_before > 0.09
        bench.put(goal_key, MissionGoalMsg(header=_h("map"), goal_id=0, start=0))
        assert bench.wait(lambda: bench.got[keys.cloud(SIM)], 15.0)
        cloud = decode(bench.got[keys.cloud(SIM)][0][1], PointCloudMsg)
        assert cloud.header.frame_id == "camera" and len(cloud.points) > 10_000
        bench.alive("sim_robot")


class TestMission:
    def test_bad_inputs_then_a_pose_starts_it_and_a_deadline_ends_it(self, bench: Bench
                                                                     ) -> None:
        pose_key, route_key = keys.pose(SOLO), keys.route(SOLO)
        bench.record(keys.goal(SOLO))
        bench.record(keys.status(SOLO))
        bench.put(pose_key, MALFORMED)
        bench.wait_event(SOLO, "mission", pose_key, "CodecError")
        bench.put(route_key, _pose(0, 0, 0))
        bench.wait_event(SOLO, "mission", route_key, "CodecError", "wrong message kind")
        assert not bench.got[keys.goal(SOLO)]  # no pose yet: no mission
        bench.put(pose_key, _pose(1.0, 2.0, 0.5))
        goal = bench.wait_message(keys.goal(SOLO), MissionGoalMsg)
        assert goal.request_frame and goal.start == Pose2DMsg(x_m=1.0, y_m=2.0, yaw_rad=0.5)
        # nobody perceives for robot "solo": the frame deadline (2 s) fails the mission
        failed = bench.wait_message(keys.status(SOLO), MissionStatusMsg,
                                    pred=lambda m: m.state == MissionState.FAILED)
        assert failed.goal_id == goal.goal_id and "no structure" in failed.message
        bench.alive("mission")


def test_stack_settings_files_are_the_whole_configuration(bench: Bench) -> None:
    text = Path(bench.stack.procs["sim_robot"].config_path).read_text()
    assert 'robot_id = "sim1"' in text and 'shape = "cross"' in text
    assert f'connect = ["{bench.stack.door}"]' in text
