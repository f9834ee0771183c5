"""A whole-bridge mission in one process: frame after frame until the bridge is inspected.

:func:`simulate_mission` runs the loop the distributed stack runs, with the transport and the
clock taken out, so that policies can be compared on whole missions in seconds:

1. a frame: the true steel inside the camera's view footprint at the robot's pose, sampled
   at the map's cell centres, is fused into the steel map
   (:class:`bridgenav.steel_map.SteelMap`, with the footprint as the view; ideal
   localisation: the stack's localiser registers each frame to the map instead);
2. the map's steel cells are perceived with its known area as the view
   (:func:`bridgenav.pipeline.perceive_xy`) and grown into the bridge graph
   (:func:`bridgenav.bridge_graph.grow_bridge_graph`, stable ids);
3. progress from the executed poses (:func:`bridgenav.bridge_graph.inspection_progress`) and
   the route to the next frame (:func:`bridgenav.frontier.next_frame_route`);
4. the path over the known steel only (:func:`bridgenav.rrt.plan_path`: the robot never
   drives on ground no frame has seen), its jerk-limited trajectory at the motion
   controller's share of the limits; the executed poses are the trajectory sampled at 50 Hz
   (ideal tracking), and the camera's frames along it (``frame_rate_hz``) are fused too;
5. repeat at the route's end until no frontier and nothing reachable is left.

A leg with no footprint-safe path near the frontier's cut drives as far as its search got
(:func:`bridgenav.frontier.stop_short`), as the stack's path planner does; elsewhere the legs
before it are driven, and when they take the robot nowhere the failed leg excludes the
cluster it heads into, with the planner's message as the reason, and the frame is re-planned
without it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from bridgenav.bridge_graph import BridgeGraph, Progress, grow_bridge_graph, inspection_progress
from bridgenav.coverage import inspected_segments, segments_from_graph
from bridgenav.errors import InvalidInputError, NoPathError, SegmentationError
from bridgenav.frontier import (
    STOP_SHORT_MIN_M,
    FrontierPolicy,
    NextRoute,
    Unreachable,
    face_frontier,
    next_frame_route,
    stop_short,
)
from bridgenav.pibc import poses_safe, prepare_steel
from bridgenav.pipeline import perceive_xy
from bridgenav.planning import route_waypoints
from bridgenav.robot import RobotModel, as_poses
from bridgenav.rrt import PlannerOptions, path_length_m, plan_path
from bridgenav.sim.camera import DepthCamera
from bridgenav.sim.structures import SteelStructure
from bridgenav.steel_map import STEEL, UNKNOWN, SteelMap
from bridgenav.trajectory import TRACKING_LIMIT_FRACTION, time_parameterize

__all__ = ["PLANNER", "FrameRecord", "MissionRun", "entry_pose", "lower_bound_s", "plan_far",
           "simulate_mission", "steel_cells"]


#: The path planner's options in simulated missions (see :func:`simulate_mission`).
PLANNER = PlannerOptions(margin_m=0.03, time_budget_s=60.0, max_iterations=3000)


@dataclass(frozen=True, slots=True)
class FrameRecord:
    """One frame of a simulated mission.

    Attributes
    ----------
    index : frame number from 0.
    pose : (3,) where it was taken, ``map`` (the route to the next frame starts there).
    bars_known, bars_inspected, frontiers : after the frame (progress lines).
    route_m, path_m, drive_s : the route to the next frame, its path and trajectory time.
    turn_s : the part of ``drive_s`` spent turning in place.
    stops : rest-to-rest pieces of the trajectory (each starts and ends at rest).
    compute_s : perception, bridge graph, route and path planning wall time.
    """

    index: int
    pose: NDArray[np.float64]
    bars_known: int
    bars_inspected: int
    frontiers: int
    route_m: float
    path_m: float
    drive_s: float
    turn_s: float
    stops: int
    compute_s: float


@dataclass(frozen=True, slots=True)
class MissionRun:
    """Result of :func:`simulate_mission`.

    Attributes
    ----------
    structure : the true structure's name and seed (``"truss/1"``).
    policy : frontier policy.
    complete : the loop ended with nothing left to inspect and no frontier, nothing reported
        unreachable (not stopped by ``max_frames`` or by a frame that changed nothing).
    frames : tuple of FrameRecord.
    executed : (N, 3) executed poses ``[x_m, y_m, yaw_rad]`` in ``map``, read-only.
    distance_m : path length driven.
    drive_s : trajectory time (the robot moving).
    compute_s : wall time of perception and planning, summed over frames.
    lower_bound_s : :func:`lower_bound_s` of the structure.
    true_inspected : (M,) bool per true member, by the inspection rule on the truth graph.
    true_fraction : (M,) float per true member.
    off_steel_poses : executed poses with a foot corner off the true steel.
    bridge : the final bridge graph; progress : its final progress.
    unreachable : clusters reported unreachable at the end.
    """

    structure: str
    policy: str
    complete: bool
    frames: tuple[FrameRecord, ...]
    executed: NDArray[np.float64]
    distance_m: float
    drive_s: float
    compute_s: float
    lower_bound_s: float
    true_inspected: NDArray[np.bool_]
    true_fraction: NDArray[np.float64]
    off_steel_poses: int
    bridge: BridgeGraph
    progress: Progress
    unreachable: tuple[Unreachable, ...] = field(default=())

    @property
    def mission_s(self) -> float:
        """Drive time plus compute time (frames are taken while stopped)."""
        return self.drive_s + self.compute_s

    @property
    def ratio(self) -> float:
        """Mission time over the lower bound."""
        return self.mission_s / self.lower_bound_s


def entry_pose(structure: SteelStructure, robot: RobotModel | None = None,
               *, margin_m: float = 0.05) -> NDArray[np.float64]:
    """Where a whole-bridge mission starts: on the first member that has a free end, just
    inside that end, heading along the member into the structure (the camera looks along
    the bridge; a robot set down across a bar, as a single frame's view pose may be, can
    neither drive along it nor turn before the ground around is known).

    Raises
    ------
    InvalidInputError
        No member with a free end has a safe pose there.
    """
    robot = RobotModel() if robot is None else robot
    kinds = {v.id: v.kind for v in structure.graph.vertices}
    region = prepare_steel(structure.steel)
    for m in structure.members:
        for free in (m.u, m.v):
            if kinds.get(free) != "end":
                continue
            a = m.centreline[0] if free == m.u else m.centreline[1]
            b = m.centreline[1] if free == m.u else m.centreline[0]
            d = (b - a) / max(float(np.hypot(*(b - a))), 1e-12)
            reach = robot.foot_spacing_m / 2 + robot.foot_length_m / 2 + margin_m
            pose = np.array([*(a + reach * d), math.atan2(d[1], d[0])])
            if poses_safe(region, pose[None], robot)[0]:
                return pose
    raise InvalidInputError(f"{structure.name}: no free bar end with a safe pose beside it")


def lower_bound_s(structure: SteelStructure, robot: RobotModel | None = None,
                  *, end_margin_m: float = 0.3) -> float:
    """Time to drive every bar once at the speed limit: the inspectable length of the true
    members (centrelines less ``end_margin_m`` at each free end) over ``max_speed_mps``."""
    robot = RobotModel() if robot is None else robot
    bars = segments_from_graph(structure.graph)
    length = np.hypot(*(bars.segments[:, 1] - bars.segments[:, 0]).T)
    need = np.maximum(length - end_margin_m * bars.free_ends.sum(axis=1), 0.0)
    return float(need.sum() / robot.max_speed_mps)


def simulate_mission(
    structure: SteelStructure,
    *,
    policy: FrontierPolicy = "cheapest",
    start_pose: ArrayLike | None = None,
    camera: DepthCamera | None = None,
    robot: RobotModel | None = None,
    resolution_m: float = 0.02,
    planner: PlannerOptions | None = None,
    max_frames: int = 80,
    max_replans: int = 8,
    frame_rate_hz: float = 1.0,
    seed: int = 0,
    tolerance_m: float = 0.08,
    inspect_partial: bool = False,
) -> MissionRun:
    """Run a whole-bridge mission on a simulated structure (module docstring).

    Parameters
    ----------
    structure : SteelStructure
        The true bridge.
    policy : {"nearest", "cheapest", "lookahead"}
        Frontier policy (:mod:`bridgenav.frontier`).
    start_pose : (3,) array_like, optional
        Default :func:`entry_pose`.
    camera, robot : optional
        Default camera (``mast`` mount) and robot.
    resolution_m : float
        Steel map cell size.
    planner : PlannerOptions, optional
        Default :data:`PLANNER`: a 3 cm margin inside the perceived steel (the outline of the
        map's cells lies up to ~2 cm outside the true one at 2 cm cells), and an iteration
        bound that ends a search before the wall-time budget does, so a run repeats for a
        seed whatever the machine's load.
    max_frames : int
        Stop after this many frames (``complete`` is then False).
    frame_rate_hz : float
        Frames fused while driving (the camera streams; the localiser fuses every frame):
        the views at the trajectory's poses this often join the known area. 0: only the
        frames taken at the routes' ends.
    max_replans : int
        Re-plans of one frame after legs with no safe path, each without the cluster the
        failed leg heads into (for this frame only: the next frame may show a way).
    tolerance_m : float
        The inspection tolerance the mission plans with: tighter than the rule's 0.1 m by
        what perception may be off (the perceived centrelines are within ~2 cm of the true
        ones), so that what the mission calls inspected is inspected on the true bars.
    inspect_partial : bool
        Require the known parts of clusters that reach the frontier too
        (:func:`bridgenav.bridge_graph.inspection_progress`).
    seed : int
        Path planner seed (frame k plans with ``seed + k``).

    Returns
    -------
    MissionRun

    Raises
    ------
    InvalidInputError
        A start pose off the steel, or bad parameters.
    SegmentationError
        The first frame shows no steel that can be perceived.
    """
    camera = DepthCamera() if camera is None else camera
    planner = PLANNER if planner is None else planner
    margin_m = planner.margin_m
    robot = RobotModel() if robot is None else robot
    if not (math.isfinite(resolution_m) and resolution_m > 0) or max_frames < 1:
        raise InvalidInputError("resolution_m must be > 0 and max_frames >= 1")
    pose = as_poses(entry_pose(structure, robot) if start_pose is None
                    else start_pose)[0].copy()
    truth = prepare_steel(structure.steel)
    if not poses_safe(truth, pose[None])[0]:
        raise InvalidInputError(f"the start pose {pose.tolist()} is off the steel")
    footprint = camera.footprint()
    steel_map = SteelMap(resolution_m=resolution_m)
    executed: list[NDArray[np.float64]] = [pose[None].copy()]
    driven: list[NDArray[np.float64]] = [pose[None].copy()]  # path poses, rotate-translate
    frames: list[FrameRecord] = []
    bridge: BridgeGraph | None = None
    progress: Progress | None = None
    nxt: NextRoute | None = None
    complete = False
    distance = drive = compute = 0.0
    # the frames at the ends of whole paths (and the first) are the looks at a frontier, as
    # in the stack (WholeBridge): a frame where a path stopped short or partway is not
    looks: list[NDArray[np.float64]] = []
    arrived = True
    for index in range(max_frames):
        t0 = time.perf_counter()
        frame_pose = pose.copy()
        if arrived:
            looks.append(frame_pose)
        cells_before = steel_map.frames_fused and _known_cells(steel_map)
        _fuse(steel_map, structure.steel, _placed(footprint, pose), resolution_m)
        known = steel_map.known_geometry()
        try:
            perceived = perceive_xy(steel_cells(steel_map), view=known)
        except SegmentationError:
            if bridge is None:
                raise
            break
        bridge = grow_bridge_graph(perceived, known, previous=bridge,
                                   steel=steel_map.steel_geometry())
        done_xy = np.concatenate(executed)[:, :2]
        progress = inspection_progress(bridge, done_xy, tolerance_m=tolerance_m,
                                       inspect_partial=inspect_partial)
        route_m = path_m = drive_s = turn_s = 0.0
        stops = 0
        excluded: dict[int, str] = {}
        for _ in range(max_replans + 1):
            nxt = next_frame_route(bridge, progress, pose, policy=policy, excluded=excluded,
                                   robot=robot, margin_m=margin_m, looked_from=looks)
            if nxt.route is None:
                break
            walk = [(nxt.graph.vertex(v).x_m, nxt.graph.vertex(v).y_m) for v in nxt.route.walk]
            # the steel under the feet is known steel: the robot stands on it
            standing = shapely.union(bridge.steel, robot.footprint(pose).buffer(margin_m + 0.005))
            poses, failed = plan_far(standing, route_waypoints(walk), pose, robot=robot,
                                     seed=seed + index, options=planner, unseen=bridge.cut)
            if failed is not None and path_length_m(poses) < STOP_SHORT_MIN_M:
                excluded[_blamed(nxt, failed)] = f"{type(failed).__name__}: {failed}"
                continue
            if failed is None and nxt.look_at_xy is not None:
                poses = face_frontier(poses, nxt.look_at_xy, standing, robot=robot,
                                      margin_m=margin_m, before=np.vstack(driven))
            driven.append(poses[1:])
            traj = time_parameterize(poses, robot, limit_fraction=TRACKING_LIMIT_FRACTION)
            turn_s = sum(g.duration_s for g in traj.segments if g.kind == "turn")
            stops = len(traj.segments)
            samples = traj.sample(50.0)[:, 1:4]
            executed.append(samples)
            if frame_rate_hz > 0:
                every = max(1, round(50.0 / frame_rate_hz))
                for q in samples[every::every]:
                    _fuse(steel_map, structure.steel, _placed(footprint, q), resolution_m)
            route_m, path_m, drive_s = nxt.route.length_m, path_length_m(poses), traj.duration_s
            pose = np.asarray(poses[-1], dtype=np.float64).copy()
            arrived = failed is None
            break
        took = time.perf_counter() - t0
        compute += took
        distance += path_m
        drive += drive_s
        frames.append(FrameRecord(index, _ro(frame_pose), progress.bars_known,
                                  progress.bars_inspected, len(bridge.frontiers), route_m,
                                  path_m, drive_s, turn_s, stops, took))
        if nxt is None or nxt.route is None:
            complete = not nxt.unreachable if nxt is not None else False
            break
        if path_m < 0.01 and _known_cells(steel_map) == cells_before:
            break  # nowhere to go that a new frame could change
    assert bridge is not None and progress is not None
    done = np.concatenate(executed)
    final = inspection_progress(bridge, done[:, :2])
    cov = inspected_segments(segments_from_graph(structure.graph), done[:, :2])
    off = int((~poses_safe(truth, done)).sum())
    return MissionRun(
        f"{structure.name}/{structure.seed}", policy, complete, tuple(frames), _ro(done),
        distance, drive, compute, lower_bound_s(structure, robot), cov.inspected.copy(),
        cov.covered_fraction.copy(), off, bridge, final,
        () if nxt is None else nxt.unreachable,
    )


def plan_far(
    steel: shapely.Geometry, waypoints_xy: NDArray[np.float64], start_pose: ArrayLike, *,
    robot: RobotModel, seed: int, options: PlannerOptions, unseen: shapely.Geometry,
) -> tuple[NDArray[np.float64], NoPathError | None]:
    """:func:`bridgenav.rrt.plan_path`, and when it fails, the poses to drive: the legs
    planned before the failed one, and that leg as far as its search reached when its
    waypoint lies near ``unseen``, the frontier's cut (:func:`bridgenav.frontier.stop_short`);
    with the failure (None when every leg was planned)."""
    try:
        path = plan_path(steel, waypoints_xy, start_pose, robot=robot, seed=seed,
                         options=options)
    except NoPathError as err:
        if err.partial is None:
            return as_poses(start_pose)[:1], err
        short = stop_short(err.partial, unseen, robot=robot)
        return (err.partial.planned if short is None else short), err
    return path.poses, None


def _ro(a: NDArray[np.float64]) -> NDArray[np.float64]:
    a.flags.writeable = False
    return a


def _placed(footprint: shapely.Polygon, pose: NDArray[np.float64]) -> shapely.Polygon:
    """The ``base_link`` footprint placed at ``pose`` in ``map``."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return shapely.affinity.affine_transform(footprint, [c, -s, s, c, pose[0], pose[1]])


def _fuse(steel_map: SteelMap, steel: shapely.Geometry, view: shapely.Polygon,
          resolution_m: float) -> None:
    """Fuse one ideal frame: the true steel's cell centres inside ``view``."""
    seen = shapely.intersection(steel, view)
    pts = np.zeros((0, 2))
    if not seen.is_empty:
        x0, y0, x1, y1 = seen.bounds
        gx = (np.arange(math.floor(x0 / resolution_m), math.ceil(x1 / resolution_m)) + 0.5)
        gy = (np.arange(math.floor(y0 / resolution_m), math.ceil(y1 / resolution_m)) + 0.5)
        xx, yy = np.meshgrid(gx * resolution_m, gy * resolution_m)
        pts = np.column_stack([xx.ravel(), yy.ravel()])
        pts = pts[shapely.contains_xy(seen, pts[:, 0], pts[:, 1])]
    steel_map.fuse(pts, np.asarray(view.exterior.coords)[:-1])


def _known_cells(steel_map: SteelMap) -> int:
    return int((steel_map.states().states != UNKNOWN).sum())


def steel_cells(steel_map: SteelMap) -> NDArray[np.float64]:
    """(N, 2) centres of the map's steel cells in ``map``: the points the bridge is
    perceived from."""
    grid = steel_map.states()
    xs, ys = grid.cell_centres()
    rows, cols = np.nonzero(grid.states == STEEL)
    return np.column_stack([xs[cols], ys[rows]])


def _blamed(nxt: NextRoute, err: NoPathError) -> int:
    """The cluster a failed leg heads into: the route edge nearest the leg's waypoint, named
    in the planner's message ``"... -> (x, y))"``."""
    import re

    found = re.findall(r"-> \((-?[\d.]+), (-?[\d.]+)\)\)", str(err))
    g = nxt.graph
    assert nxt.route is not None
    edges = [e for e in g.edges if e.id in set(nxt.route.edge_walk)]
    if not found:
        return int(edges[-1].cluster if edges[-1].cluster is not None else -1)
    p = np.array([float(found[0][0]), float(found[0][1])])

    def gap(e: object) -> float:
        a = np.array([g.vertex(e.u).x_m, g.vertex(e.u).y_m])  # type: ignore[attr-defined]
        b = np.array([g.vertex(e.v).x_m, g.vertex(e.v).y_m])  # type: ignore[attr-defined]
        ab = b - a
        t = float(np.clip((p - a) @ ab / max(float(ab @ ab), 1e-18), 0.0, 1.0))
        return float(np.hypot(*(a + t * ab - p)))

    best = min(edges, key=gap)
    return int(best.cluster if best.cluster is not None else -1)
