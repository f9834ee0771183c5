"""The path planner process: a route + the structure it was planned on -> a footprint-safe path.

Inputs: ``plan/route`` (every route counts), ``perception/structure`` and ``mission/bridge``
(a whole-bridge mission's bridge graph; the last few kept, so a route finds the structure it
names by ``structure_stamp_ns`` whatever order the two arrive in) and ``state/pose`` (the
newest). The waypoints are the route walk's vertex
positions without the ones it passes straight through
(:func:`bridgenav.planning.route_waypoints`); :func:`bridgenav.rrt.plan_path` plans from the
robot's current pose over the perceived steel shrunk by ``planner.margin_m`` (the options
``bridgenav plan`` uses too, :class:`bridgenav.rrt.PlannerOptions`); the result goes out on
``plan/path`` with the route's ``plan_id``.

A whole-bridge route to a frontier (``face_xy`` set, on the bridge graph the mission
published on ``mission/bridge``) is planned over that graph's clusters where the newest
``map/steel`` also has steel (and under the robot's feet, where it stands): the controller
refuses a path that leaves the map's steel, and the clusters' outlines carry no holes,
which the map's steel at a junction seen askew can have (measured on the grid: 9 paths in
a row refused there). So the planner takes in the map too (zlib-compressed cells, tens of
kB, on change; outlined in a worker thread).

A whole-bridge route whose leg fails near the frontier (the known area's edge on steel:
what stops it may be steel no frame has shown yet) gets a path that *stops short*
(``PathMsg.stops_short``, the reason; :func:`bridgenav.frontier.stop_short`): as far as the
planner got, no foot within 10 cm of the cut, for the mission to drive and look again from
there (when that is at least 5 cm). Any other infeasible leg is
a typed error (``NoPathError`` or ``TurnImpossibleError``, naming the leg) on
``events/path_planner``, which the mission turns into a FAILED status with that reason (or,
on a whole-bridge route, into a re-plan without the cluster it heads into);
a route whose structure or a fresh pose does not arrive in time is a
``MissingInputError``. Nothing is ever silently dropped.
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np
import shapely

from bridgenav.bridge_graph import frontier_cut
from bridgenav.config import PathPlannerSettings
from bridgenav.errors import NoPathError
from bridgenav.frontier import STOP_SHORT_MIN_M, face_frontier, stop_short
from bridgenav.msgs import PathMsg, RobotPoseMsg, RouteMsg, StructureMsg, keys
from bridgenav.planning import route_waypoints
from bridgenav.robot import RobotModel
from bridgenav.rrt import PartialPath, path_length_m, plan_path
from bridgenav.services import runner
from bridgenav.services.common import Latest, Waiting, drain, steel_of
from bridgenav.services.common import walk_xy as route_xy
from bridgenav.services.known_steel import KnownSteel

__all__ = ["run"]

_POLL_S = 0.02
_KEEP_STRUCTURES = 8
_POSE_FRESH_S = 1.0


def run(settings: PathPlannerSettings) -> None:
    """Serve until SIGTERM/SIGINT."""
    robot = settings.robot.model()
    with runner.service(settings) as svc:
        rid = svc.robot_id
        routes = svc.subscriber(keys.route(rid), RouteMsg)
        structures = svc.subscriber(keys.structure(rid), StructureMsg)
        bridges = svc.subscriber(keys.bridge(rid), StructureMsg)
        pose = Latest(svc, keys.pose(rid), RobotPoseMsg)
        out = svc.publisher(keys.path(rid), PathMsg)
        recent: deque[StructureMsg] = deque(maxlen=_KEEP_STRUCTURES)
        mapped = KnownSteel(svc, prepare=False, known=True).start()
        bridge_stamps: deque[int] = deque(maxlen=_KEEP_STRUCTURES)
        waiting = Waiting[RouteMsg](svc, str(routes.key_expr), settings.structure_wait_s)
        options = settings.planner.options()

        def answer(route: RouteMsg) -> str | None:
            structure = _structure_for(route, recent)
            if structure is None:
                return f"route {route.plan_id}: no structure stamped {route.structure_stamp_ns}"
            if pose.value is None or pose.age_s() >= _POSE_FRESH_S:
                return f"route {route.plan_id}: no pose on {pose.key} for {pose.age_s():.1f} s"
            t0 = time.perf_counter()
            here = pose.value.pose.as_array()
            steel = steel_of(structure)
            if (route.face_xy is not None and structure.header.stamp_ns in bridge_stamps
                    and mapped.geometry is not None):
                feet = robot.footprint(here).buffer(options.margin_m + 0.005, join_style="mitre")
                both = shapely.intersection(steel, shapely.union(mapped.geometry, feet))
                steel = shapely.union_all([g for g in shapely.get_parts(both)
                                           if isinstance(g, shapely.Polygon)])
                if steel.is_empty:
                    raise NoPathError(f"route {route.plan_id}: the bridge graph's clusters and "
                                      f"{mapped.source} share no steel")
            waypoints = route_waypoints(route_xy(structure, route.walk))
            try:
                path = plan_path(steel, waypoints, here, robot=robot, seed=settings.seed,
                                 options=options)
            except NoPathError as err:
                short = _stops_short(route, err, steel, mapped.known, robot)
                if short is None:
                    raise
                out.put(PathMsg(header=out.header("map"), plan_id=route.plan_id,
                                poses=np.ascontiguousarray(short),
                                length_m=path_length_m(short), stops_short=str(err)[:2000]))
                svc.log.warning("route %d: path stops short after %.2f m, near the frontier: "
                                "%s", route.plan_id, path_length_m(short), err)
                return None
            poses = path.poses
            if route.face_xy is not None:  # a whole-bridge route: end looking at the frontier
                poses = face_frontier(poses, route.face_xy, steel, robot=robot,
                                      margin_m=options.margin_m)
            took = time.perf_counter() - t0
            out.put(PathMsg(header=out.header("map"), plan_id=route.plan_id,
                            poses=np.ascontiguousarray(poses), length_m=path_length_m(poses)))
            methods = [leg.method for leg in path.legs]
            svc.log.info("route %d: path of %d poses, %.2f m, %d legs (%d searched), %.2f s",
                         route.plan_id, len(path.poses), path.length_m, len(path.legs),
                         methods.count("rrt-connect"), took)
            return None

        # a restarted planner takes up the current structure (perception's is latched)
        latched = svc.fetch(keys.structure(rid), StructureMsg)
        recent.extend([latched] if latched is not None else [])
        svc.ready()
        for _ in svc.every(_POLL_S):
            recent.extend(drain(svc, structures, StructureMsg))
            for bridge in drain(svc, bridges, StructureMsg):
                recent.append(bridge)
                bridge_stamps.append(bridge.header.stamp_ns)
            pose.poll()
            waiting.add(drain(svc, routes, RouteMsg))
            waiting.serve(answer)


def _stops_short(route: RouteMsg, err: NoPathError, steel: shapely.Geometry,
                 known: shapely.Geometry | None, robot: RobotModel) -> np.ndarray | None:
    """The poses of a whole-bridge route's path that stops short
    (:func:`bridgenav.frontier.stop_short` with :func:`bridgenav.bridge_graph.frontier_cut`
    of the newest map's known area and the steel planned on), or None when there is none
    worth driving (not a whole-bridge route, no map yet, the failed leg's waypoint far from
    the cut, shorter than :data:`~bridgenav.frontier.STOP_SHORT_MIN_M`): the failure is then
    reported as it is."""
    if route.face_xy is None or known is None or not isinstance(err.partial, PartialPath):
        return None
    poses = stop_short(err.partial, frontier_cut(known, steel), robot=robot)
    return poses if poses is not None and path_length_m(poses) >= STOP_SHORT_MIN_M else None


def _structure_for(route: RouteMsg, recent: deque[StructureMsg]) -> StructureMsg | None:
    if route.structure_stamp_ns is None:
        return recent[-1] if recent else None
    return next((s for s in reversed(recent)
                 if s.header.stamp_ns == route.structure_stamp_ns), None)
