"""The route to the next frame: inspect what is known and not yet inspected, end at a frontier.

After each frame the robot knows more of the bridge. :func:`next_frame_route` plans the walk
over the bridge graph (:mod:`bridgenav.bridge_graph`) whose required edges are the parts of
known bars not inspected yet (:attr:`bridgenav.bridge_graph.Progress.required_edges`), from
where the robot stands to the frontier chosen by a policy, where the next frame is taken (the
paper: "the ending point is selected to make the next inspection convenient"). The walk is
the exact open postman with ``required=`` (:func:`bridgenav.postman.inspection_route`).

Policies (:data:`POLICIES`):

- ``"nearest"``: the frontier nearest the robot along the graph (the classic exploration
  rule; it ignores what must be inspected on the way);
- ``"cheapest"``: the frontier whose postman route (required edges, then the frontier) is
  shortest, so the route ends where inspecting the rest left the robot anyway;
- ``"lookahead"``: the route plus the distance from the frontier to the nearest other
  frontier, so the robot does not end where it will only have to come back from.

When a route's path fails on a leg near the frontier, :func:`stop_short` says how far the
robot still drives towards it, to look again from there.

With no frontier left, the route covers what remains and ends wherever that is shortest; with
nothing left either, the mission is complete. Clusters that cannot be reached are reported
with the reason (:class:`Unreachable`), never dropped silently: those in a part of the graph
that no known steel joins to the robot's (a gap), and those the caller excludes (a turn the
path planner found impossible, with its message).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import networkx as nx
import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from bridgenav.bridge_graph import BridgeGraph, Progress
from bridgenav.errors import InvalidInputError
from bridgenav.pibc import (
    as_steel_region,
    densify_poses,
    motion_safe,
    poses_safe,
    prepare_steel,
)
from bridgenav.postman import Route, inspection_route
from bridgenav.robot import RobotModel, as_poses
from bridgenav.rrt import PartialPath
from bridgenav.structure_graph import Edge, StructureGraph, Vertex

__all__ = ["CUT_CLEARANCE_M", "LOOK_CLOSER_M", "POLICIES", "STOP_SHORT_MIN_M",
           "FrontierCandidate", "FrontierPolicy", "NextRoute", "Unreachable", "face_frontier",
           "next_frame_route", "stop_short"]

FrontierPolicy = Literal["nearest", "cheapest", "lookahead"]
POLICIES: tuple[str, ...] = ("nearest", "cheapest", "lookahead")

#: The robot's position joins the graph on the nearest edge when this close to it (metres).
START_SNAP_M = 0.3
#: Frames taken within ``stale_m`` of a frontier's approach, whatever their heading, after
#: which it is stale (:func:`next_frame_route`).
STALE_LOOKS = 3
#: A failed leg whose waypoint lies this close to the frontier drives as far towards it as
#: its search reached (metres; :func:`stop_short`).
LOOK_CLOSER_M = 0.6
#: How close to the frontier's cut a foot may come on a path that stops short (metres): the
#: map's edge is as far off as the localisation (4-10 cm on the grid).
CUT_CLEARANCE_M = 0.10
#: A path that stops short after less than this is not driven (metres): it shows the camera
#: nothing new, and the failure stands.
STOP_SHORT_MIN_M = 0.05
#: Within this of the edge (the inspection tolerance), the joined vertex is the robot's own
#: position rather than its projection on the edge (metres).
_ON_EDGE_M = 0.1


@dataclass(frozen=True, slots=True)
class FrontierCandidate:
    """One frontier vertex and what the policy made of it.

    Attributes
    ----------
    vertex : vertex id in :attr:`NextRoute.graph`.
    x_m, y_m : its position in ``map``.
    distance_m : shortest distance from the start along the graph (inf: not reachable).
    route_m : length of the postman route ending there (NaN when the policy did not need it).
    score_m : the policy's score (lowest wins).
    """

    vertex: int
    x_m: float
    y_m: float
    distance_m: float
    route_m: float
    score_m: float


@dataclass(frozen=True, slots=True)
class Unreachable:
    """A cluster with parts left to inspect that the route cannot reach, and why.
    ``stale``: the reason is a frontier that frames taken at it did not see past (nothing a
    route can change), not a part the robot cannot get to."""

    cluster_id: int
    reason: str
    stale: bool = False


@dataclass(frozen=True, slots=True)
class NextRoute:
    """Result of :func:`next_frame_route`.

    Attributes
    ----------
    route : Route or None
        The walk on :attr:`graph`; None when the mission is complete (nothing reachable is
        left to inspect and no frontier is left) or nothing reachable remains.
    graph : StructureGraph
        The graph the route walks: the progress's route graph, with the robot's position
        joined to it as a vertex (kind ``border``) when it lies on an edge.
    start : vertex id where the walk begins (None when every edge was excluded).
    frontier : vertex id of the chosen frontier, or None (no frontier reachable).
    policy : the policy used.
    required : edge ids of :attr:`graph` the walk must travel.
    candidates : every reachable frontier with its score, best first.
    unreachable : clusters left to inspect (or behind a frontier) that cannot be reached.
    look_at_xy : where the chosen frontier meets the unknown (its vertex before the approach
        moved it back): the next frame should look there (:func:`face_frontier`).
    """

    route: Route | None
    graph: StructureGraph
    start: int | None
    frontier: int | None
    policy: str
    required: tuple[int, ...]
    candidates: tuple[FrontierCandidate, ...]
    unreachable: tuple[Unreachable, ...]
    look_at_xy: tuple[float, float] | None = None

    @property
    def complete(self) -> bool:
        """Nothing reachable left: no required edge and no frontier."""
        return self.route is None


def next_frame_route(
    bridge: BridgeGraph,
    progress: Progress,
    position_xy: ArrayLike,
    *,
    policy: FrontierPolicy = "cheapest",
    excluded: Mapping[int, str] | None = None,
    start_snap_m: float = START_SNAP_M,
    robot: RobotModel | None = None,
    margin_m: float = 0.03,
    looked_from: ArrayLike | None = None,
    stale_m: float = 0.25,
) -> NextRoute:
    """The route over the uninspected parts of known bars, ending at the next frame's frontier.

    Parameters
    ----------
    bridge : BridgeGraph
        The bridge graph (``map``); its frontier vertices are the candidate ends.
    progress : Progress
        :func:`bridgenav.bridge_graph.inspection_progress` of ``bridge``: its route graph
        and required edges.
    position_xy : (2,) or (3,) array_like
        The robot's position in ``map`` (a yaw, if given, is ignored).
    policy : {"nearest", "cheapest", "lookahead"}
        How the frontier is chosen (module docstring).
    excluded : mapping cluster id -> reason, optional
        Clusters not to travel nor inspect (a turn into them is impossible in mobile mode):
        reported as unreachable with the reason.
    start_snap_m : float
        The position joins the nearest edge when this close to it, else the walk starts at
        the nearest vertex.
    robot, margin_m
        Feet (DESIGN.md defaults) and their margin inside ``bridge.steel``: each frontier
        vertex is moved back along its edge to the farthest position where the robot,
        heading along the edge, stands safely (PIBC), less :data:`FRONTIER_BACKOFF_M`: the
        next frame is taken there. A frontier with no such position is not a candidate
        (reported in ``unreachable``).
    looked_from : (F, 3) array_like, optional
        Poses frames were already taken from (``map``). A frontier whose approach lies within
        ``stale_m`` of one that faced it (heading within 60 degrees of it), or of
        :data:`STALE_LOOKS` of them whatever their heading, is not a candidate: frames from
        there did not see past it (reported in ``unreachable``). The second rule ends the
        loop where the robot cannot turn to face a frontier at a bar's end (measured on the
        truss at 4x: a turn impossible there, and frames 16 to 21 all taken at it).

    Returns
    -------
    NextRoute

    Raises
    ------
    InvalidInputError
        An unknown policy, a malformed position, progress of another graph, an empty graph.

    Notes
    -----
    One Dijkstra from the start; ``"nearest"`` then solves one postman, ``"cheapest"`` and
    ``"lookahead"`` one per reachable frontier (F postman solves, each a sparse-blossom
    T-join: milliseconds on bridge graphs of ~100 edges), and with no frontier one per
    candidate end (the vertices of the required edges).

    Examples
    --------
    >>> import shapely
    >>> from bridgenav.bridge_graph import BridgeCluster, inspection_progress
    >>> g = StructureGraph((Vertex(0, 0.0, 0.0, "end"), Vertex(1, 2.0, 0.0, "frontier")),
    ...                    (Edge(0, 0, 1, 2.0, 0),))
    >>> bar = BridgeCluster(0, "bar", shapely.box(0, -0.3, 2, 0.3), [[0, 0], [2, 0]], True)
    >>> b = BridgeGraph(g, (bar,), (1,), bar.polygon, shapely.box(-1, -1, 2, 1), 1)
    >>> nxt = next_frame_route(b, inspection_progress(b, np.zeros((0, 2))), (0.5, 0.0))
    >>> nxt.graph.vertex(nxt.frontier).kind, round(nxt.route.length_m, 2)  # stops 0.42 m short
    ('frontier', 1.08)
    """
    if policy not in POLICIES:
        raise InvalidInputError(f"policy {policy!r}; expected one of {list(POLICIES)}")
    if not isinstance(bridge, BridgeGraph) or not isinstance(progress, Progress):
        raise InvalidInputError("expected a BridgeGraph and its Progress")
    p = np.asarray(position_xy, dtype=np.float64).reshape(-1)
    if p.shape not in ((2,), (3,)) or not np.isfinite(p).all():
        raise InvalidInputError(f"position_xy must be a finite (x, y[, yaw]), got {position_xy!r}")
    if not (math.isfinite(start_snap_m) and start_snap_m >= 0):
        raise InvalidInputError(f"start_snap_m = {start_snap_m!r}; expected >= 0")
    excluded = dict(excluded or {})
    base = progress.route_graph
    if not base.edges:
        raise InvalidInputError("the bridge graph has no edges")
    frontier_ids = {v.id for v in base.vertices if v.kind == "frontier"}
    if frontier_ids != set(bridge.frontiers):
        raise InvalidInputError("progress was not computed on this bridge graph")

    looked = np.asarray([] if looked_from is None else looked_from,
                        dtype=np.float64).reshape(-1, 3)
    keep = tuple(e for e in base.edges if e.cluster not in excluded)
    kept = StructureGraph(base.vertices, keep)
    if not keep:
        gone = tuple(Unreachable(c, r) for c, r in sorted(excluded.items()))
        return NextRoute(None, kept, None, None, policy, (), (), gone)
    approached = _approach(kept, frontier_ids, bridge.steel, robot or RobotModel(), margin_m)
    lost: dict[int, str] = {}
    stale: set[int] = set()
    dropped: set[int] = set()
    for f in sorted(frontier_ids):
        v = kept.vertex(f)
        if f in approached and not _stale(approached.vertex(f), v, looked, stale_m):
            continue
        dropped.add(f)
        cluster = next((e.cluster for e in keep if f in (e.u, e.v)), None)
        if cluster is None:
            continue
        where = f"the frontier at ({v.x_m:.2f}, {v.y_m:.2f})"
        if f not in approached:
            lost[cluster] = f"{where}: no safe pose on its edge to take the next frame from"
        else:
            lost[cluster] = f"{where}: the frames taken at it did not see past it"
            stale.add(cluster)
    frontier_ids -= dropped
    graph, start, required_set = _join_start(approached, p[:2], start_snap_m,
                                             set(progress.required_edges))
    g = nx.Graph()
    g.add_nodes_from(v.id for v in graph.vertices)
    for e in graph.edges:
        if not g.has_edge(e.u, e.v) or g[e.u][e.v]["weight"] > e.length_m:
            g.add_edge(e.u, e.v, weight=e.length_m)
    dist = nx.single_source_dijkstra_path_length(g, start)
    reach = set(dist)

    required = tuple(sorted(e.id for e in graph.edges if e.id in required_set
                            and e.u in reach and e.v in reach))
    unreachable = _unreachable(graph, base, required_set, {**lost, **excluded}, reach,
                               frontier_ids, stale - set(excluded))
    frontiers = sorted(f for f in frontier_ids if f in reach and f in graph)
    sub = StructureGraph(tuple(v for v in graph.vertices if v.id in reach),
                         tuple(e for e in graph.edges if e.u in reach))

    def postman(t: int) -> Route:
        return inspection_route(sub, start, t, required=required)

    candidates: list[FrontierCandidate] = []
    routes: dict[int, Route] = {}
    for f in frontiers:
        v = graph.vertex(f)
        if policy == "nearest":
            route_m, score = math.nan, dist[f]
        else:
            routes[f] = postman(f)
            route_m = routes[f].length_m
            others = [_dist(g, f, o) for o in frontiers if o != f]
            score = route_m + (min(others) if policy == "lookahead" and others else 0.0)
        candidates.append(FrontierCandidate(f, v.x_m, v.y_m, dist[f], route_m, score))
    candidates.sort(key=lambda c: (c.score_m, c.vertex))
    if candidates:
        chosen = candidates[0].vertex
        route = routes.get(chosen) or postman(chosen)
        cut = kept.vertex(chosen)
        return NextRoute(route, graph, start, chosen, policy, required, tuple(candidates),
                         unreachable, (cut.x_m, cut.y_m))
    if not required:
        return NextRoute(None, graph, start, None, policy, required, (), unreachable)
    ends = sorted({start} | {e.u for e in sub.edges if e.id in required_set}
                  | {e.v for e in sub.edges if e.id in required_set})
    route = min((postman(t) for t in ends), key=lambda r: (r.length_m, r.end))
    return NextRoute(route, graph, start, None, policy, required, (), unreachable)


def _stale(approach: Vertex, cut: Vertex, looked: np.ndarray, stale_m: float) -> bool:
    """A frame was taken within ``stale_m`` of the approach facing the frontier's cut, or
    :data:`STALE_LOOKS` frames were taken there."""
    if not len(looked):
        return False
    near = np.hypot(looked[:, 0] - approach.x_m, looked[:, 1] - approach.y_m) <= stale_m
    bearing = np.arctan2(cut.y_m - looked[:, 1], cut.x_m - looked[:, 0])
    off = np.abs((bearing - looked[:, 2] + math.pi) % (2 * math.pi) - math.pi)
    return bool((near & (off <= math.radians(60.0))).any() or near.sum() >= STALE_LOOKS)


def _dist(g: nx.Graph, a: int, b: int) -> float:
    """Shortest distance along ``g`` (edge attribute ``weight``), inf when not connected."""
    try:
        return float(nx.dijkstra_path_length(g, a, b))
    except nx.NetworkXNoPath:
        return math.inf


#: How far short of the farthest safe pose the next frame is taken. Known steel may end at a
#: frontier exactly where a true bar ends just outside the last view; there the map's edge
#: was up to 2.6 cm and the pose up to 2 cm off, and a robot driven to the margin's limit put
#: a foot corner off the bar's end. The camera sees a metre ahead: 10 cm costs no view.
FRONTIER_BACKOFF_M = 0.10


def _approach(graph: StructureGraph, frontier_ids: set[int], steel: object,
              robot: RobotModel, margin_m: float, step_m: float = 0.02,
              reach_m: float = 1.0) -> StructureGraph:
    """Each frontier vertex moved back to where the next frame is taken: the farthest safe
    pose along its edge heading along it, less :data:`FRONTIER_BACKOFF_M` where the edge is
    safe there too; failing that, the safe position nearest to it (5 cm grid within
    ``reach_m``, any of 16 headings within 60 degrees of facing it). Frontiers with neither
    (and their edges) are dropped."""
    if not frontier_ids:
        return graph
    try:
        region = prepare_steel(steel, margin_m=margin_m)
    except InvalidInputError:
        return StructureGraph(graph.vertices, tuple(e for e in graph.edges
                                                    if e.u not in frontier_ids
                                                    and e.v not in frontier_ids))
    xy = {v.id: np.array([v.x_m, v.y_m]) for v in graph.vertices}
    moved: dict[int, np.ndarray] = {}
    for e in graph.edges:
        f = e.v if e.v in frontier_ids else e.u if e.u in frontier_ids else None
        if f is None:
            continue
        a = xy[e.u if f == e.v else e.v]
        d = xy[f] - a
        length = float(np.hypot(*d))
        n = max(2, math.ceil(length / step_m) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        poses = np.column_stack([a + t * d, np.full(n, math.atan2(d[1], d[0]))])
        ok = poses_safe(region, poses)
        safe = np.flatnonzero(ok)
        if len(safe) and length > 1e-9:
            back = int(safe[-1]) - round(FRONTIER_BACKOFF_M / (length / (n - 1)))
            moved[f] = poses[back if back >= 0 and ok[back] else int(safe[-1]), :2]
            continue
        spot = _nearest_safe(region, xy[f], robot, reach_m)
        if spot is not None:
            moved[f] = spot
    vertices = tuple(Vertex(v.id, float(moved[v.id][0]), float(moved[v.id][1]), v.kind)
                     if v.id in moved else v for v in graph.vertices
                     if v.id not in frontier_ids or v.id in moved)
    pos = {v.id: np.array([v.x_m, v.y_m]) for v in vertices}
    edges = tuple(
        Edge(e.id, e.u, e.v, float(np.hypot(*(pos[e.u] - pos[e.v]))), e.cluster)
        if (e.u in moved or e.v in moved) else e
        for e in graph.edges if e.u in pos and e.v in pos
    )
    return StructureGraph(vertices, edges)


def _nearest_safe(region: object, target: np.ndarray, robot: RobotModel, reach_m: float,
                  grid_m: float = 0.05, n_headings: int = 16) -> np.ndarray | None:
    """The safe position nearest ``target`` with a heading within 60 degrees of facing it."""
    k = np.arange(-reach_m, reach_m + 1e-9, grid_m)
    gx, gy = np.meshgrid(target[0] + k, target[1] + k)
    pos = np.column_stack([gx.ravel(), gy.ravel()])
    gap = np.hypot(*(pos - target).T)
    pos, gap = pos[gap <= reach_m], gap[gap <= reach_m]
    bearing = np.arctan2(target[1] - pos[:, 1], target[0] - pos[:, 0])
    offsets = np.linspace(-math.radians(60.0), math.radians(60.0), n_headings)
    poses = np.column_stack([np.repeat(pos, n_headings, axis=0),
                             (bearing[:, None] + offsets[None, :]).ravel()])
    ok = poses_safe(region, poses, robot).reshape(len(pos), n_headings).any(axis=1)
    if not ok.any():
        return None
    return pos[np.flatnonzero(ok)[int(np.argmin(gap[ok]))]]


def _join_start(graph: StructureGraph, p: np.ndarray, snap_m: float, required: set[int]
                ) -> tuple[StructureGraph, int, set[int]]:
    """The graph with the position joined as a vertex on its nearest edge (split there; both
    halves of a required edge are required), or the nearest vertex with an edge when no edge
    is within ``snap_m``; the start vertex; the required edge ids."""
    xy = {v.id: np.array([v.x_m, v.y_m]) for v in graph.vertices}
    used = sorted({e.u for e in graph.edges} | {e.v for e in graph.edges})
    if not used:
        raise InvalidInputError("no edge is left once the excluded clusters are removed")
    best: tuple[float, Edge, float] | None = None
    for e in graph.edges:
        a, b = xy[e.u], xy[e.v]
        ab = b - a
        t = float(np.clip((p - a) @ ab / max(float(ab @ ab), 1e-18), 0.0, 1.0))
        d = float(np.hypot(*(a + t * ab - p)))
        if best is None or d < best[0]:
            best = (d, e, t)
    assert best is not None
    d, e, t = best
    length = float(np.hypot(*(xy[e.v] - xy[e.u])))
    if d <= snap_m and 0.02 < t * length < length - 0.02:
        vid = max(xy) + 1
        q = xy[e.u] + t * (xy[e.v] - xy[e.u])
        if d <= _ON_EDGE_M:
            # the walk starts where the robot stands: a first leg to a point beside it
            # would need a turn in place, which the unknown ground around may not allow
            q = p
        nid = max(x.id for x in graph.edges) + 1
        edges = (*(x for x in graph.edges if x.id != e.id),
                 Edge(e.id, e.u, vid, float(np.hypot(*(q - xy[e.u]))), e.cluster),
                 Edge(nid, vid, e.v, float(np.hypot(*(xy[e.v] - q))), e.cluster))
        joined = StructureGraph(
            (*graph.vertices, Vertex(vid, float(q[0]), float(q[1]), "border")), edges)
        return joined, vid, required | ({nid} if e.id in required else set())
    near = np.array([xy[i] for i in used])
    return graph, used[int(np.argmin(np.hypot(*(near - p).T)))], required


def _unreachable(
    graph: StructureGraph, base: StructureGraph, required_set: set[int],
    excluded: Mapping[int, str], reach: set[int], frontier_ids: set[int], stale: set[int],
) -> tuple[Unreachable, ...]:
    out: dict[int, str] = {}
    for cid, reason in excluded.items():
        if any(e.cluster == cid for e in base.edges):
            out[cid] = reason  # a frontier lost or a cluster excluded
    for e in graph.edges:
        if e.cluster is None or e.cluster in out:
            continue
        left = e.id in required_set or e.u in frontier_ids or e.v in frontier_ids
        if left and (e.u not in reach or e.v not in reach):
            out[e.cluster] = ("no known steel joins it to the robot's position (a gap in "
                              "mobile mode)")
    return tuple(Unreachable(c, r, c in stale) for c, r in sorted(out.items()))


def face_frontier(
    poses: ArrayLike,
    look_at_xy: ArrayLike,
    steel: object,
    *,
    robot: RobotModel | None = None,
    margin_m: float = 0.03,
    before: ArrayLike | None = None,
    max_back_m: float = 4.0,
) -> NDArray[np.float64]:
    """A path made to end facing ``look_at_xy``, for a camera that looks forwards.

    When the path arrives backwards (more than 90 degrees off the bearing to the point), a
    turn in place at its end is appended if it is safe; else the robot goes back along the
    path (and ``before`` it: the poses driven before, ending at ``poses[0]``) to the nearest
    pose where the half turn is safe, turns, and comes forwards again along the same
    positions. The feet are symmetric front to back, so every pose turned by pi is exactly
    as safe as the pose itself: only the turns need checking.

    Parameters
    ----------
    poses : (M, 3) array_like
        A rotate-translate path in ``map`` (M >= 1).
    look_at_xy : (2,) array_like
        The point to face (a frontier's cut).
    steel : shapely geometry or SteelRegion
        What the path was planned on (shrunk by ``margin_m`` when raw polygons).
    robot, margin_m : feet and their margin.
    before : (K, 3) array_like, optional
        The path driven before ``poses``.
    max_back_m : float
        Longest way back to a turning spot.

    Returns
    -------
    (M', 3) float64: ``poses`` unchanged (already facing, or no safe way found), or with the
    turn (and the way back and forth) appended.

    Raises
    ------
    InvalidInputError
        Malformed poses or point.

    Examples
    --------
    >>> import shapely
    >>> bar = shapely.box(-1.0, -0.4, 3.0, 0.4)  # wide enough to turn on
    >>> out = face_frontier([[1.0, 0.0, 0.0], [0.5, 0.0, 0.0]], (-1.0, 0.0), bar)
    >>> round(abs(float(out[-1, 2])), 3), out[-1, :2].tolist()  # turned by a half turn
    (3.142, [0.5, 0.0])
    """
    path = as_poses(poses, name="poses")
    target = np.asarray(look_at_xy, dtype=np.float64).reshape(-1)
    if target.shape != (2,) or not np.isfinite(target).all():
        raise InvalidInputError(f"look_at_xy must be a finite (x, y), got {look_at_xy!r}")
    robot = RobotModel() if robot is None else robot
    last = path[-1]
    bearing = math.atan2(target[1] - last[1], target[0] - last[0])
    off = (bearing - last[2] + math.pi) % (2 * math.pi) - math.pi
    if abs(off) <= math.pi / 2:
        return path
    region = as_steel_region(steel, margin_m)
    turned = np.vstack([path, [last[0], last[1], last[2] + off]])
    if motion_safe(region, turned[-2:], robot):
        return turned
    prior = as_poses(before, name="before") if before is not None and len(before) else path[:0]
    track = np.vstack([prior[:-1], path]) if len(prior) else path
    back = 0.0
    for j in range(len(track) - 2, -1, -1):
        back += float(np.hypot(*(track[j + 1, :2] - track[j, :2])))
        if back > max_back_m:
            break
        for half in (math.pi, -math.pi):
            spin = np.array([track[j], [track[j, 0], track[j, 1], track[j, 2] + half]])
            if motion_safe(region, spin, robot):
                tail = track[j:]
                forward = tail + np.array([0.0, 0.0, half])
                return np.vstack([path, tail[::-1][1:], spin[1:], forward[1:]])
    return path


def stop_short(partial: PartialPath, unseen: shapely.Geometry, *,
               robot: RobotModel | None = None, near_m: float = LOOK_CLOSER_M,
               clear_m: float = CUT_CLEARANCE_M) -> NDArray[np.float64] | None:
    """How far a route whose path failed near the frontier still takes the robot.

    When the failed leg's waypoint lies within ``near_m`` of ``unseen`` (the frontier's cut,
    :func:`bridgenav.bridge_graph.frontier_cut`), what stops the leg may be steel no frame
    has shown yet (a bar seen along half its width, a junction at the edge of the view): the
    robot drives towards it as far as the search reached, but no foot nearer the cut than
    ``clear_m``, or than the start's feet when they are nearer already (the map's edge there
    is as far off as the localisation: on the grid at 4x a foot went off the true steel
    without this), and looks again from there (measured in ``simulate_mission``: a half-seen
    outer bar of the grid failed every leg into it for 55 frames). Elsewhere the map is
    complete around the waypoint and a look from closer shows nothing new (on the girders,
    driving there stranded the robot in a junction's corner): None.

    Parameters
    ----------
    partial : PartialPath
        :attr:`bridgenav.errors.NoPathError.partial` of :func:`bridgenav.rrt.plan_path`.
    unseen : shapely geometry
        The frontier's cut in ``map`` (empty: none).
    robot : feet (DESIGN.md defaults).
    near_m : how close to the cut the waypoint must lie (m).
    clear_m : how close to it a foot may come (m).

    Returns
    -------
    (K, 3) float64 rotate-translate poses from the start: ``partial.reached`` up to where a
    foot would come nearer the cut than allowed (that segment ends at its last pose that does
    not; K = 1 when that is the start); None when the waypoint is not near the cut. O(P)
    foot distances, P the poses of ``reached`` at 1 cm and 2 degrees, in one shapely call
    per segment.

    Raises
    ------
    InvalidInputError
        ``partial`` is not a PartialPath or ``unseen`` not a shapely geometry.
    """
    if not isinstance(partial, PartialPath):
        raise InvalidInputError(f"expected a PartialPath, got {type(partial).__name__}")
    if not isinstance(unseen, shapely.Geometry):
        raise InvalidInputError(f"unseen must be a shapely geometry, got {type(unseen).__name__}")
    if unseen.is_empty or float(shapely.distance(
            unseen, shapely.points(partial.waypoint_xy))) > near_m:
        return None
    robot = RobotModel() if robot is None else robot
    poses = as_poses(partial.reached, name="partial.reached")

    def clearance(q: NDArray[np.float64]) -> NDArray[np.float64]:
        feet = shapely.polygons(robot.footprint_corners(q).reshape(-1, 4, 2))
        return shapely.distance(unseen, feet).reshape(-1, 2).min(axis=1)

    allowed = min(clear_m, float(clearance(poses[:1])[0])) - 1e-9
    for k in range(len(poses) - 1):
        dense = densify_poses(poses[k:k + 2])
        bad = clearance(dense) < allowed
        if bad.any():
            last = int(np.argmax(bad)) - 1
            # a turn's or a move's safe beginning, as one pose: the trajectory runs each
            # pose-to-pose piece from rest to rest
            tail = dense[last][None] if last > 0 else dense[:0]
            return np.vstack([poses[:k + 1], tail])
    return poses
