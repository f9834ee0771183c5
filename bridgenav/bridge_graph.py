"""The bridge graph: one structure graph of the whole bridge in ``map``, grown frame by frame.

Each time the steel map grows, its steel is perceived as one structure (the fused map's steel
cells through the 2-D perception, :func:`bridgenav.pipeline.perceive_xy`), and
:func:`grow_bridge_graph` turns that structure into the bridge graph:

- **stable ids**: every cluster (bar or junction) keeps the id it had in the previous bridge
  graph when they are the same piece of steel: bars by the overlap of their centrelines,
  junctions by the distance of their centres. A cluster seen for the first time takes the
  next id of a counter that the mission store persists (:attr:`BridgeGraph.next_id`), so ids
  never repeat, across frames or restarts;
- **frontiers**: a bar end on the edge of the known area is a vertex of kind ``frontier``
  (the steel goes on into space no frame has seen), not a free ``end``; so is a stretch of
  the known area's edge that lies on steel with no bar end near it (a bar the perception cut
  too short to end in a vertex);
- **on the steel only**: an edge the perception drew across ground that the map does not
  show to be steel (two pieces of a bar seen apart, joined) is left out
  (:data:`OFF_STEEL_M`), so no route leads along it; where that ground is unseen the pieces
  end at frontiers instead, where it is seen bare they end;
- **vanished**: a cluster of the previous graph whose centreline now lies on ground the map
  has seen and that no steel covers: the frame contradicts the map, and the mission says so.

Progress is geometric (DESIGN.md, "A bar is *inspected* when ..."): the executed poses in
``map`` are the record. :func:`inspection_progress` derives, for every cluster, the intervals
of its centreline that the reference point passed within ``tolerance_m`` of, and the route
graph whose required edges are exactly the parts not yet inspected. A re-perceived graph
therefore never loses progress: the poses did not move.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import networkx as nx
import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from shapely.geometry import Polygon

from bridgenav.coverage import segments_from_graph
from bridgenav.errors import InvalidInputError
from bridgenav.pipeline import Structure
from bridgenav.progress import Spans, inspected_spans
from bridgenav.structure_graph import Edge, StructureGraph, Vertex

__all__ = [
    "BarProgress",
    "BridgeCluster",
    "BridgeGraph",
    "Progress",
    "frontier_cut",
    "grow_bridge_graph",
    "inspection_progress",
]

ClusterKind = Literal["bar", "junction"]

#: A bar end this close to the edge of the known area is a frontier (metres): the grid's
#: edge bias and the polygon simplification leave a perceived end a few cm inside the cut.
FRONTIER_TOL_M = 0.15
#: A stretch of the known area's edge on steel at least this long is a frontier (metres).
FRONTIER_MIN_M = 0.2
#: The known area's edge within this of the steel is on it (metres): the steel's outline is
#: drawn through the map's cell centres, half a 2 cm cell inside the known area's.
CUT_ON_STEEL_M = 0.03
#: An edge with more than this of its length farther than :data:`ON_STEEL_TOL_M` from the
#: map's steel is not travelled (metres): the perception joined two pieces of steel across
#: ground no frame has shown to be steel.
OFF_STEEL_M = 0.15
#: How far outside the map's steel an edge may pass and still be on it (metres): the
#: cluster outlines lie within ~2 cm of the map's contour at 2 cm cells.
ON_STEEL_TOL_M = 0.05


@dataclass(frozen=True, slots=True)
class BridgeCluster:
    """One bar or junction of the bridge graph.

    Attributes
    ----------
    id : stable cluster id (the ``cluster`` of its graph edges).
    kind : ``"bar"`` or ``"junction"``.
    polygon : its steel, shapely Polygon in ``map``.
    centreline : (K, 2) float64, read-only: a bar's centreline through its graph vertices
        (from one end to the other); a junction's centre, K = 1.
    frontier : the cluster reaches the frontier (it goes on into unknown space): its shape is
        not final, so it is travelled but not yet required (:func:`inspection_progress`).
    """

    id: int
    kind: ClusterKind
    polygon: Polygon
    centreline: NDArray[np.float64]
    frontier: bool

    def __post_init__(self) -> None:
        c = np.array(self.centreline, dtype=np.float64).reshape(-1, 2)
        c.flags.writeable = False
        object.__setattr__(self, "centreline", c)


@dataclass(frozen=True, slots=True)
class BridgeGraph:
    """The bridge's structure graph in ``map`` with stable cluster ids.

    Attributes
    ----------
    graph : StructureGraph
        Vertex ids are this graph's own; kinds ``centre``, ``border``, ``end``, ``frontier``;
        every edge's ``cluster`` is a stable id of :attr:`clusters`.
    clusters : tuple of BridgeCluster, sorted by id.
    frontiers : tuple of int
        Vertex ids of kind ``frontier``, sorted.
    steel : shapely geometry
        The union of the cluster polygons: where the robot may stand (inside the known area).
    known : shapely geometry
        The area the map has observed.
    next_id : int
        The next unused cluster id (persist it: ids never repeat).
    new_ids : tuple of int
        Clusters seen for the first time in this update.
    vanished : tuple of int
        Clusters of the previous graph whose centreline now lies on observed ground without
        steel (a frame contradicts the map).
    cut : shapely MultiLineString
        The frontier: the stretches of ``known``'s edge that lie on steel.
    """

    graph: StructureGraph
    clusters: tuple[BridgeCluster, ...]
    frontiers: tuple[int, ...]
    steel: Any
    known: Any
    next_id: int
    new_ids: tuple[int, ...] = ()
    vanished: tuple[int, ...] = ()
    cut: Any = field(default_factory=shapely.MultiLineString)

    def cluster(self, cluster_id: int) -> BridgeCluster:
        """The cluster with this stable id; :class:`InvalidInputError` when there is none."""
        for c in self.clusters:
            if c.id == cluster_id:
                return c
        raise InvalidInputError(f"cluster {cluster_id} is not in the bridge graph")

    @property
    def bar_ids(self) -> tuple[int, ...]:
        return tuple(c.id for c in self.clusters if c.kind == "bar")


def grow_bridge_graph(
    structure: Structure,
    known: Any,
    *,
    previous: BridgeGraph | None = None,
    next_id: int = 0,
    steel: Any | None = None,
    frontier_tol_m: float = FRONTIER_TOL_M,
    frontier_min_m: float = FRONTIER_MIN_M,
    match_tol_m: float = 0.2,
    min_overlap: float = 0.5,
) -> BridgeGraph:
    """The bridge graph of a structure perceived on the fused map, with stable ids.

    Parameters
    ----------
    structure : Structure
        The perception of the map's steel (:func:`bridgenav.pipeline.perceive_xy` on the
        steel cells), in ``map``.
    known : shapely Polygon or MultiPolygon
        The area the map has observed (steel or not), in ``map``.
    previous : BridgeGraph, optional
        The bridge graph before this update, whose ids are kept.
    next_id : int
        The first id to give a new cluster when ``previous`` is None (else the larger of
        this and ``previous.next_id``): the persisted counter.
    steel : shapely Polygon or MultiPolygon, optional
        The map's steel (:meth:`bridgenav.steel_map.SteelMap.steel_geometry`), the region the
        robot's controller checks motion against. Each cluster polygon is clipped to it: the
        perception's polygons, drawn on the cell grid and simplified, reach up to a few cm
        past the map's contour, and a path planned inside them with the planner's margin was
        then refused by the controller (the grid, at a junction's concave corner). Graph
        edges that leave the clipped clusters (the perception's own steel without ``steel``)
        for more than :data:`OFF_STEEL_M` are left out (module docstring).
    frontier_tol_m : float
        A degree-1 vertex this close to the edge of ``known`` is a frontier.
    frontier_min_m : float
        Shortest stretch of ``known``'s edge on steel that makes a frontier of its own when no
        bar end lies near it.
    match_tol_m : float
        A centreline point of a new bar matches an old bar when this close to its centreline
        (and a new junction an old one when their centres are this close, doubled).
    min_overlap : float
        A new bar keeps an old bar's id when at least this share of the shorter of the two
        centrelines overlaps the other.

    Returns
    -------
    BridgeGraph

    Raises
    ------
    InvalidInputError
        ``structure`` is not a :class:`~bridgenav.pipeline.Structure`, ``known`` is not a
        polygonal geometry, or a parameter is out of range.

    Notes
    -----
    Matching samples each bar centreline every 2 cm and measures, with one vectorised
    ``shapely.distance`` per old bar, how much of it lies near each other: O(B_new x B_old x
    samples); pairs are taken greedily by overlap, each id at most once. A bar that grows
    (its frontier pushed on by the next frame) overlaps its old self over the old length,
    which is all of the shorter one, so it keeps its id.

    Examples
    --------
    >>> from bridgenav.pipeline import perceive_xy
    >>> rng = np.random.default_rng(0)
    >>> s = perceive_xy(rng.uniform([0.0, 0.0], [2.0, 0.6], size=(20_000, 2)))
    >>> b = grow_bridge_graph(s, shapely.box(-1.0, -1.0, 2.0, 1.6))
    >>> b.bar_ids, [b.graph.vertex(v).x_m > 1.8 for v in b.frontiers], b.next_id
    ((0,), [True], 1)
    """
    if not isinstance(structure, Structure):
        raise InvalidInputError(f"structure must be a Structure, got {type(structure).__name__}")
    if not isinstance(known, shapely.Polygon | shapely.MultiPolygon | shapely.GeometryCollection):
        raise InvalidInputError(f"known must be a shapely polygon, got {type(known).__name__}")
    if steel is not None and not isinstance(
            steel, shapely.Polygon | shapely.MultiPolygon | shapely.GeometryCollection):
        raise InvalidInputError(f"steel must be a shapely polygon, got {type(steel).__name__}")
    for name, value in (("frontier_tol_m", frontier_tol_m), ("frontier_min_m", frontier_min_m),
                        ("match_tol_m", match_tol_m)):
        if not (math.isfinite(value) and value > 0):
            raise InvalidInputError(f"{name} = {value!r}; expected a finite value > 0")
    if not 0 < min_overlap <= 1:
        raise InvalidInputError(f"min_overlap = {min_overlap!r}; expected a value in (0, 1]")
    if previous is not None and not isinstance(previous, BridgeGraph):
        raise InvalidInputError(f"previous must be a BridgeGraph, got {type(previous).__name__}")

    polygons = [c.polygon for c in structure.clusters]
    region = structure.steel
    if steel is not None:
        polygons = [_clipped(p, steel) for p in polygons]
        region = shapely.union_all(np.array(polygons, dtype=object))
    cut = frontier_cut(known, structure.steel, min_m=frontier_min_m)
    on_steel = region.buffer(ON_STEEL_TOL_M)
    graph = _on_steel(structure.graph, on_steel)
    graph = _on_steel(_with_frontiers(structure, graph, cut, frontier_tol_m), on_steel)
    lines = _centrelines(graph, structure)
    counter = max(int(next_id), previous.next_id if previous is not None else 0)
    ids, counter, new = _stable_ids(structure, lines, previous, counter, match_tol_m, min_overlap)
    edges = tuple(Edge(e.id, e.u, e.v, e.length_m, None if e.cluster is None
                       else ids[e.cluster]) for e in graph.edges)
    graph = StructureGraph(graph.vertices, edges)
    frontier_vertices = {v.id for v in graph.vertices if v.kind == "frontier"}
    frontier_clusters = {e.cluster for e in graph.edges
                         if e.u in frontier_vertices or e.v in frontier_vertices}
    touching = (shapely.distance(cut, np.array([c.polygon for c in structure.clusters]))
                <= frontier_tol_m if not cut.is_empty else np.zeros(len(structure.clusters), bool))
    clusters = tuple(sorted(
        (BridgeCluster(ids[c.id], c.kind, polygons[k], lines[c.id],
                       ids[c.id] in frontier_clusters or bool(touching[k]))
         for k, c in enumerate(structure.clusters)),
        key=lambda c: c.id,
    ))
    vanished = _vanished(previous, structure.steel, known, set(ids.values()))
    return BridgeGraph(graph, clusters, tuple(sorted(frontier_vertices)), region, known,
                       counter, tuple(sorted(new)), vanished, cut)


def _clipped(polygon: Polygon, steel: Any) -> Polygon:
    """The largest piece of ``polygon`` on ``steel``; the polygon itself when none is (the
    map's steel and its perception disagree wholly there, so there is nothing better)."""
    parts = [g for g in shapely.get_parts(shapely.intersection(polygon, steel))
             if isinstance(g, Polygon) and not g.is_empty]
    return max(parts, key=lambda g: g.area) if parts else polygon


def _on_steel(graph: StructureGraph, region: Any) -> StructureGraph:
    """``graph`` without the edges that leave ``region`` for more than :data:`OFF_STEEL_M`
    and without the vertices that lost every edge that way. The perception of a map seen only in
    pieces may join two pieces across ground no frame has shown: a route along such an edge
    leads the path planner to a leg it cannot plan, frame after frame (measured on the
    girders: a bar joined to a junction 3.5 m away across unseen steel), while without it the
    piece ends at a frontier that a frame can look past. O(E) shapely differences."""
    if not graph.edges:
        return graph
    xy = {v.id: (v.x_m, v.y_m) for v in graph.vertices}
    lines = shapely.linestrings([[xy[e.u], xy[e.v]] for e in graph.edges])
    off = shapely.length(shapely.difference(lines, region)) > OFF_STEEL_M
    if not off.any():
        return graph
    edges = tuple(e for e, bad in zip(graph.edges, off, strict=True) if not bad)
    kept = {e.u for e in edges} | {e.v for e in edges}
    lost = {i for e in graph.edges for i in (e.u, e.v)} - kept
    return StructureGraph(tuple(v for v in graph.vertices if v.id not in lost), edges)


def frontier_cut(known: Any, steel: Any, *, min_m: float = FRONTIER_MIN_M) -> Any:
    """The frontier's cut: the stretches of the known area's edge that lie on steel (within
    :data:`CUT_ON_STEEL_M` of it), each at least ``min_m`` long, where the steel goes on into
    space no frame has seen. ``known`` and ``steel`` are shapely polygons in ``map``; returns
    a MultiLineString (empty: no frontier). O(size of the two outlines).

    Raises
    ------
    InvalidInputError
        ``known`` or ``steel`` is not a shapely geometry, or ``min_m`` is not finite >= 0.
    """
    if not isinstance(known, shapely.Geometry) or not isinstance(steel, shapely.Geometry):
        raise InvalidInputError("known and steel must be shapely geometries")
    if not (math.isfinite(min_m) and min_m >= 0):
        raise InvalidInputError(f"min_m = {min_m!r}; expected a finite value >= 0")
    cut = shapely.intersection(known.boundary, steel.buffer(CUT_ON_STEEL_M))
    if cut.is_empty:
        return shapely.MultiLineString()
    merged = shapely.line_merge(cut) if cut.geom_type != "LineString" else cut
    parts = [g for g in shapely.get_parts(merged)
             if g.geom_type == "LineString" and g.length >= min_m]
    return shapely.MultiLineString(parts)


def _with_frontiers(structure: Structure, graph: StructureGraph, cut: Any,
                    tol_m: float) -> StructureGraph:
    """``graph`` with its ends near the frontier ``cut`` made frontiers, and a frontier vertex
    added for each piece of the cut that no end is near."""
    degree: dict[int, int] = {}
    for e in graph.edges:
        degree[e.u] = degree.get(e.u, 0) + 1
        degree[e.v] = degree.get(e.v, 0) + 1
    xy = graph.xy
    near = (shapely.distance(cut, shapely.points(xy)) <= tol_m if len(xy) and not cut.is_empty
            else np.zeros(len(xy), dtype=bool))
    vertices = [
        Vertex(v.id, v.x_m, v.y_m, "frontier")
        if v.kind == "frontier" or (degree.get(v.id, 0) == 1 and bool(near[i])) else v
        for i, v in enumerate(graph.vertices)
    ]
    edges = list(graph.edges)
    where = {v.id: np.array([v.x_m, v.y_m]) for v in vertices}
    marked = np.array([(v.x_m, v.y_m) for v in vertices if v.kind == "frontier"]).reshape(-1, 2)
    next_vertex = max((v.id for v in vertices), default=-1) + 1
    next_edge = max((e.id for e in edges), default=-1) + 1
    for piece in shapely.get_parts(cut):
        mid = piece.interpolate(0.5, normalized=True)
        p = np.array([mid.x, mid.y])
        if len(marked) and (shapely.distance(piece, shapely.points(marked)) <= tol_m).any():
            continue
        owner = min(structure.clusters, key=lambda c: c.polygon.distance(mid))
        own = [e for e in edges if e.cluster == owner.id]
        ends = {e.u for e in own} | {e.v for e in own} | ({owner.id} & where.keys())
        if not ends:
            continue  # every edge of the owner ran off the steel: nothing to anchor it to
        anchor = min(ends, key=lambda i: float(np.hypot(*(where[i] - p))))
        length = float(np.hypot(*(where[anchor] - p)))
        vertices.append(Vertex(next_vertex, float(p[0]), float(p[1]), "frontier"))
        where[next_vertex] = p
        edges.append(Edge(next_edge, anchor, next_vertex, length, owner.id))
        marked = np.vstack([marked, p])
        next_vertex += 1
        next_edge += 1
    return StructureGraph(tuple(vertices), tuple(edges))


def _centrelines(graph: StructureGraph, structure: Structure) -> dict[int, NDArray[np.float64]]:
    """Per perceived cluster id: a bar's vertex chain from end to end (the longest path of
    its edges), a junction's centre."""
    out: dict[int, NDArray[np.float64]] = {}
    for c in structure.clusters:
        if c.kind != "bar":
            out[c.id] = np.asarray(c.centroid_xy, dtype=np.float64).reshape(1, 2)
            continue
        g = nx.Graph()
        g.add_weighted_edges_from((e.u, e.v, e.length_m) for e in graph.edges if e.cluster == c.id)
        if g.number_of_nodes() < 2:
            out[c.id] = np.asarray(c.centroid_xy, dtype=np.float64).reshape(1, 2)
            continue
        dist = dict(nx.all_pairs_dijkstra_path_length(g))
        a, b = max(((u, v) for u in dist for v in dist[u]), key=lambda uv: dist[uv[0]][uv[1]])
        order = nx.dijkstra_path(g, min(a, b), max(a, b))
        out[c.id] = np.array([[graph.vertex(v).x_m, graph.vertex(v).y_m] for v in order])
    return out


def _samples(line: NDArray[np.float64], step_m: float) -> NDArray[np.float64]:
    if len(line) < 2:
        return line
    seg = np.hypot(*np.diff(line, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], max(2, math.ceil(s[-1] / step_m) + 1))
    return np.column_stack([np.interp(t, s, line[:, 0]), np.interp(t, s, line[:, 1])])


def _geometry(line: NDArray[np.float64]) -> Any:
    return shapely.points(line[0]) if len(line) < 2 else shapely.linestrings(line)


def _stable_ids(
    structure: Structure, lines: dict[int, NDArray[np.float64]], previous: BridgeGraph | None,
    counter: int, tol_m: float, min_overlap: float,
) -> tuple[dict[int, int], int, list[int]]:
    """Perceived cluster id -> stable id, the advanced counter, and the new ids."""
    pairs: list[tuple[float, int, int]] = []  # (score, perceived id, old id)
    if previous is not None:
        for c in structure.clusters:
            mine = _samples(lines[c.id], 0.02)
            for old in previous.clusters:
                if old.kind != c.kind:
                    continue
                if c.kind == "junction":
                    gap = float(np.hypot(*(mine[0] - old.centreline[0])))
                    if gap <= 2 * tol_m:
                        pairs.append((1.0 - gap, c.id, old.id))
                    continue
                theirs = _samples(old.centreline, 0.02)
                a = float((shapely.distance(_geometry(old.centreline),
                                            shapely.points(mine)) <= tol_m).mean())
                b = float((shapely.distance(_geometry(lines[c.id]),
                                            shapely.points(theirs)) <= tol_m).mean())
                len_mine = _length(lines[c.id])
                len_theirs = _length(old.centreline)
                share = a if len_mine <= len_theirs else b
                if share >= min_overlap:
                    pairs.append((share * min(len_mine, len_theirs), c.id, old.id))
    ids: dict[int, int] = {}
    taken: set[int] = set()
    for _, mine_id, old_id in sorted(pairs, key=lambda p: (-p[0], p[1], p[2])):
        if mine_id in ids or old_id in taken:
            continue
        ids[mine_id] = old_id
        taken.add(old_id)
    new: list[int] = []
    for c in structure.clusters:
        if c.id not in ids:
            ids[c.id] = counter
            new.append(counter)
            counter += 1
    return ids, counter, new


def _length(line: NDArray[np.float64]) -> float:
    return float(np.hypot(*np.diff(line, axis=0).T).sum()) if len(line) > 1 else 0.0


def _vanished(previous: BridgeGraph | None, steel: Any, known: Any, kept: set[int]
              ) -> tuple[int, ...]:
    """Old clusters not kept whose centreline lies mostly on seen ground without steel."""
    if previous is None:
        return ()
    seen_empty = shapely.difference(known, steel.buffer(0.05))
    shapely.prepare(seen_empty)
    out = []
    for old in previous.clusters:
        if old.id in kept:
            continue
        pts = _samples(old.centreline, 0.05)
        if shapely.contains_xy(seen_empty, pts[:, 0], pts[:, 1]).mean() > 0.5:
            out.append(old.id)
    return tuple(sorted(out))


# --------------------------------------------------------------------------------------------
# Progress: inspected intervals from the executed poses


@dataclass(frozen=True, slots=True)
class BarProgress:
    """Inspection progress of one cluster, derived from the executed poses.

    Attributes
    ----------
    cluster_id : stable id.
    kind : ``"bar"`` or ``"junction"``.
    length_m : centreline length.
    inspected_m : tuple of (start_m, end_m)
        Intervals of the centreline's inspectable part (arc length from its first point)
        within the tolerance of the executed path, sorted, disjoint.
    fraction : share of the inspectable centreline (free ends and frontiers trimmed) inside
        those intervals; 1.0 when nothing is inspectable.
    inspected : every inspectable point is inside them.
    complete : inspected and not ending in a frontier (nothing of it is left unseen).
    """

    cluster_id: int
    kind: ClusterKind
    length_m: float
    inspected_m: tuple[tuple[float, float], ...]
    fraction: float
    inspected: bool
    complete: bool


@dataclass(frozen=True, slots=True)
class Progress:
    """Result of :func:`inspection_progress`.

    Attributes
    ----------
    clusters : tuple of BarProgress, by cluster id.
    route_graph : StructureGraph
        The bridge graph with each edge split where its inspected part begins or ends
        (added vertices are of kind ``border``: points inside a cluster the walk passes); an
        edge's ``cluster`` is kept.
    required_edges : tuple of int
        Edges of ``route_graph`` not yet inspected, of clusters whose shape is final (not
        reaching the frontier): the required edges of the next route. A cluster that
        reaches the frontier is travelled on the way there and required once the next
        frames have shown all of it, less what the poses already inspected.
    """

    clusters: tuple[BarProgress, ...]
    route_graph: StructureGraph
    required_edges: tuple[int, ...]

    def of(self, cluster_id: int) -> BarProgress:
        """Progress of one cluster; :class:`InvalidInputError` when it is not there."""
        for p in self.clusters:
            if p.cluster_id == cluster_id:
                return p
        raise InvalidInputError(f"cluster {cluster_id} has no progress entry")

    @property
    def bars_inspected(self) -> int:
        return sum(p.inspected for p in self.clusters if p.kind == "bar")

    @property
    def bars_known(self) -> int:
        return sum(p.kind == "bar" for p in self.clusters)


def inspection_progress(
    bridge: BridgeGraph,
    executed_xy: ArrayLike,
    *,
    tolerance_m: float = 0.1,
    end_margin_m: float = 0.3,
    spacing_m: float = 0.01,
    min_piece_m: float = 0.05,
    max_step_m: float = 0.25,
    inspect_partial: bool = False,
) -> Progress:
    """What the executed path has inspected of the bridge graph, and what is left.

    Parameters
    ----------
    bridge : BridgeGraph
    executed_xy : (N, 2) array_like
        The executed path of the robot's reference point in ``map`` (N >= 0: none yet).
    tolerance_m, end_margin_m : float
        DESIGN.md's rule: a centreline point is inspected when within ``tolerance_m`` of the
        path; the last ``end_margin_m`` before a free end (and before a frontier, which the
        body cannot pass either) need not be.
    spacing_m : float
        Sampling step along each edge.
    min_piece_m : float
        An uninspected stretch of an edge shorter than this is not split off as a required
        piece (the path passes within the tolerance of nearly all of it already), and a
        covered stretch shorter than this does not split an edge.
    max_step_m : float
        Consecutive poses farther apart are a gap in the record, never inspected
        (:func:`bridgenav.progress.executed_runs`).
    inspect_partial : bool
        False: a cluster reaching the frontier is only travelled until the next frames show
        all of it. True: its known part is required too (only the edges to frontier vertices
        are travel), so the robot inspects as it goes and comes back less.

    Returns
    -------
    Progress

    Raises
    ------
    InvalidInputError
        A malformed path or parameter.

    Notes
    -----
    The covered stretches of every edge come from :func:`bridgenav.progress.inspected_spans`
    (the inspection rule of :mod:`bridgenav.coverage`, every edge sampled every
    ``spacing_m``, all samples tested at once: O(S log N) for S samples and N poses); a
    cluster's intervals are its edges' stretches mapped onto its centreline's arc length.

    Examples
    --------
    >>> g = StructureGraph.from_edges({0: (0.0, 0.0), 1: (2.0, 0.0)}, [(0, 1)])
    >>> g = StructureGraph(g.vertices, (Edge(0, 0, 1, 2.0, 5),))
    >>> b = BridgeGraph(g, (BridgeCluster(5, "bar", shapely.box(0, -0.3, 2, 0.3),
    ...                                   [[0.0, 0.0], [2.0, 0.0]], False),),
    ...                 (), shapely.box(0, -0.3, 2, 0.3), shapely.box(-1, -1, 3, 1), 6)
    >>> poses = np.column_stack([np.linspace(0.0, 1.0, 51), np.zeros(51)])  # 2 cm steps
    >>> p = inspection_progress(b, poses)
    >>> p.of(5).inspected_m, round(p.of(5).fraction, 2), len(p.required_edges)
    (((0.3, 1.1),), 0.57, 1)
    """
    if not isinstance(bridge, BridgeGraph):
        raise InvalidInputError(f"bridge must be a BridgeGraph, got {type(bridge).__name__}")
    try:
        path = np.asarray(executed_xy, dtype=np.float64).reshape(-1, 2)
    except (TypeError, ValueError) as err:
        raise InvalidInputError(f"executed_xy must be a numeric (N, 2) array: {err}") from err
    if not np.isfinite(path).all():
        raise InvalidInputError("executed_xy holds NaN or Inf")
    for name, value in (("tolerance_m", tolerance_m), ("spacing_m", spacing_m),
                        ("min_piece_m", min_piece_m)):
        if not (math.isfinite(value) and value > 0):
            raise InvalidInputError(f"{name} = {value!r}; expected a finite value > 0")
    if not (math.isfinite(end_margin_m) and end_margin_m >= 0):
        raise InvalidInputError(f"end_margin_m = {end_margin_m!r}; expected >= 0")

    g = bridge.graph
    xy = {v.id: np.array([v.x_m, v.y_m]) for v in g.vertices}
    if not g.edges:
        return Progress(tuple(BarProgress(c.id, c.kind, _length(c.centreline), (), 1.0, True,
                                          not c.frontier) for c in bridge.clusters), g, ())
    # degree-1 vertices (free ends and frontiers) are trimmed: the body cannot pass either
    spans = inspected_spans(segments_from_graph(g), path, tolerance_m=tolerance_m,
                            end_margin_m=end_margin_m, spacing_m=spacing_m,
                            max_step_m=max_step_m)
    frontier = set(bridge.frontiers)
    unsettled = {c.id for c in bridge.clusters if c.frontier}

    def travel_only(e: Edge) -> bool:
        if inspect_partial:
            return e.u in frontier or e.v in frontier
        return e.cluster in unsettled

    todo = [() if travel_only(e) else _left(spans.inspectable[i], spans.spans[i], min_piece_m)
            for i, e in enumerate(g.edges)]
    route_graph, required = _split(g, xy, todo, min_piece_m)
    clusters = tuple(_cluster_progress(c, g, xy, spans) for c in bridge.clusters)
    return Progress(clusters, route_graph, required)


def _left(inspectable: NDArray[np.float64], spans: NDArray[np.float64], min_piece_m: float
          ) -> tuple[tuple[float, float], ...]:
    """The parts of the inspectable interval ``[lo, hi]`` outside the covered ``spans``,
    each at least ``min_piece_m`` long (gaps between them shorter than that are bridged)."""
    lo, hi = float(inspectable[0]), float(inspectable[1])
    if hi <= lo:
        return ()
    out: list[list[float]] = []
    at = lo
    for s0, s1 in np.asarray(spans).reshape(-1, 2).tolist():
        if s0 > at:
            out.append([at, min(s0, hi)])
        at = max(at, s1)
    if at < hi:
        out.append([at, hi])
    merged: list[list[float]] = []
    for p0, p1 in out:
        if merged and p0 - merged[-1][1] < min_piece_m:
            merged[-1][1] = p1
        else:
            merged.append([p0, p1])
    return tuple((p0, p1) for p0, p1 in merged if p1 - p0 >= min_piece_m)


def _split(
    g: StructureGraph, xy: dict[int, NDArray[np.float64]],
    todo: Sequence[tuple[tuple[float, float], ...]], min_piece_m: float,
) -> tuple[StructureGraph, tuple[int, ...]]:
    """Split each edge at the ends of its parts still to inspect; those parts are required."""
    vertices = list(g.vertices)
    edges: list[Edge] = []
    required: list[int] = []
    next_vertex = max((v.id for v in g.vertices), default=-1) + 1
    next_edge = 0
    for e, pieces in zip(g.edges, todo, strict=True):
        length = float(np.hypot(*(xy[e.v] - xy[e.u])))
        if not pieces:
            edges.append(Edge(next_edge, e.u, e.v, e.length_m, e.cluster))
            next_edge += 1
            continue
        # a piece that nearly reaches a vertex is snapped onto it
        snapped = [(0.0 if p0 < min_piece_m else p0,
                    length if length - p1 < min_piece_m else p1) for p0, p1 in pieces]
        cuts = sorted({0.0, length} | {c for p in snapped for c in p})
        direction = (xy[e.v] - xy[e.u]) / max(length, 1e-12)
        ids = []
        for c in cuts:
            if c == 0.0:
                ids.append(e.u)
            elif c == length:
                ids.append(e.v)
            else:
                q = xy[e.u] + c * direction
                vertices.append(Vertex(next_vertex, float(q[0]), float(q[1]), "border"))
                ids.append(next_vertex)
                next_vertex += 1
        wanted = set(snapped)
        for (c0, c1), (v0, v1) in zip(itertools.pairwise(cuts), itertools.pairwise(ids),
                                      strict=True):
            edges.append(Edge(next_edge, v0, v1, float(c1 - c0), e.cluster))
            if (c0, c1) in wanted:
                required.append(next_edge)
            next_edge += 1
    return StructureGraph(tuple(vertices), tuple(edges)), tuple(required)


def _cluster_progress(c: BridgeCluster, g: StructureGraph, xy: dict[int, NDArray[np.float64]],
                      spans: Spans) -> BarProgress:
    mine = [i for i, e in enumerate(g.edges) if e.cluster == c.id]
    width = np.array([max(0.0, spans.inspectable[i, 1] - spans.inspectable[i, 0]) for i in mine])
    done = np.array([spans.fraction[i] for i in mine])
    fraction = float((width * done).sum() / width.sum()) if width.sum() > 0 else 1.0
    inspected = bool(spans.inspected[mine].all()) if mine else True
    intervals: tuple[tuple[float, float], ...] = ()
    if len(c.centreline) >= 2 and mine:
        cl = shapely.linestrings(c.centreline)
        ends = []
        for i in mine:
            e = g.edges[i]
            a = xy[e.u]
            d = (xy[e.v] - a) / max(float(np.hypot(*(xy[e.v] - a))), 1e-12)
            for s0, s1 in spans.spans[i].tolist():
                t = shapely.line_locate_point(cl, shapely.points([a + s0 * d, a + s1 * d]))
                ends.append((round(float(t.min()), 3), round(float(t.max()), 3)))
        intervals = _union(ends)
    return BarProgress(c.id, c.kind, _length(c.centreline), intervals, fraction, inspected,
                       inspected and not c.frontier)


def _union(intervals: Sequence[tuple[float, float]], gap_m: float = 0.01
           ) -> tuple[tuple[float, float], ...]:
    """Sorted union of intervals, joining those less than ``gap_m`` apart."""
    out: list[list[float]] = []
    for a, b in sorted(intervals):
        if out and a - out[-1][1] <= gap_m:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return tuple((a, b) for a, b in out)
