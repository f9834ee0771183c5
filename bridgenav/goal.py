"""Goal resolution: a mission goal on a structure graph -> the arguments of the route.

A goal names where the route starts (a vertex, or the robot's position), where it ends (a
vertex, a position, or a policy: ``"farthest"`` along the structure, or back at the
``"start"``), and which bars are already inspected. :func:`resolve_goal` turns it into the
start and end vertex and the edges still to travel, the arguments of
:func:`bridgenav.postman.inspection_route`. Both the ``route_planner`` service and
:func:`bridgenav.planning.plan_frame` (``bridgenav plan``) call it, so the stack and the CLI
resolve a goal the same way.

A *bar* is a steel member: a cluster of kind ``"bar"``, named by its cluster id; its
centreline is the chain of graph edges whose ``edge.cluster`` is that id (see
:mod:`bridgenav.coverage`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

import networkx as nx
import numpy as np
from numpy.typing import ArrayLike

from bridgenav.errors import InvalidInputError, NoRouteError
from bridgenav.structure_graph import StructureGraph

__all__ = [
    "END_POLICIES",
    "EndPolicy",
    "RouteGoal",
    "required_edges",
    "resolve_goal",
    "route_endpoints",
]

EndPolicy = Literal["farthest", "start"]
#: The valid :data:`EndPolicy` values.
END_POLICIES: tuple[str, ...] = ("farthest", "start")


@dataclass(frozen=True, slots=True)
class RouteGoal:
    """A goal resolved on one graph: the arguments of :func:`~bridgenav.postman.inspection_route`.

    Attributes
    ----------
    start, end : int
        Vertex ids where the route begins and ends.
    required : tuple of int or None
        Edge ids the route must travel, sorted; None when that is every edge of the graph.
    """

    start: int
    end: int
    required: tuple[int, ...] | None


def resolve_goal(
    graph: StructureGraph,
    start: int | ArrayLike,
    end: int | ArrayLike | EndPolicy = "farthest",
    *,
    inspected_bars: Iterable[int] = (),
    required: Iterable[int] | None = None,
) -> RouteGoal:
    """The route arguments answering a goal on ``graph``.

    Parameters
    ----------
    graph : StructureGraph
        The structure graph in ``map``.
    start, end
        As in :func:`route_endpoints`.
    inspected_bars, required
        As in :func:`required_edges`.

    Returns
    -------
    RouteGoal

    Raises
    ------
    InvalidInputError
        What :func:`route_endpoints` and :func:`required_edges` raise for bad input.
    NoRouteError
        Every required edge lies on a bar already inspected.

    Notes
    -----
    O(V + E log V): see :func:`route_endpoints` and :func:`required_edges`.

    Examples
    --------
    >>> g = StructureGraph.from_edges({0: (0, 0), 1: (1, 0), 2: (1, 2)}, [(0, 1), (1, 2)])
    >>> resolve_goal(g, (0.1, 0.2, 0.0))
    RouteGoal(start=0, end=2, required=None)
    """
    s, t = route_endpoints(graph, start, end)
    left = required_edges(graph, inspected_bars=inspected_bars, required=required)
    return RouteGoal(s, t, None if len(left) == len(graph.edges) else left)


def _nearest_vertex(graph: StructureGraph, xy: ArrayLike, ids: list[int]) -> int:
    p = np.asarray(xy, dtype=np.float64).reshape(-1)
    if p.shape != (2,) or not np.isfinite(p).all():
        raise InvalidInputError(f"expected a finite (x, y) position, got {xy!r}")
    pts = np.array([[graph.vertex(i).x_m, graph.vertex(i).y_m] for i in ids])
    return ids[int(np.argmin(np.hypot(pts[:, 0] - p[0], pts[:, 1] - p[1])))]


def route_endpoints(
    graph: StructureGraph,
    start: int | ArrayLike,
    end: int | ArrayLike | EndPolicy = "farthest",
) -> tuple[int, int]:
    """The start and end vertex of an inspection route for a goal.

    Parameters
    ----------
    graph : StructureGraph
        The structure graph in ``map``.
    start : int or (2,) / (3,) array_like
        A vertex id, or the robot's position ``(x_m, y_m[, yaw_rad])``: the nearest vertex
        that has an edge.
    end : int, (2,) / (3,) array_like, "farthest" or "start"
        A vertex id; a position (nearest vertex); ``"farthest"``: the vertex farthest from
        the start along the structure (shortest-path length; ties to the lowest id), where a
        next frame would begin; ``"start"``: the start itself (a closed tour).

    Returns
    -------
    (start_id, end_id) : tuple of int

    Raises
    ------
    InvalidInputError
        A graph with no edges, an unknown vertex id, a malformed position or an unknown
        policy.

    Notes
    -----
    O(V) for a nearest vertex, O(E log V) (Dijkstra) for ``"farthest"``.

    Examples
    --------
    >>> g = StructureGraph.from_edges({0: (0, 0), 1: (1, 0), 2: (1, 2)}, [(0, 1), (1, 2)])
    >>> route_endpoints(g, (0.1, 0.2, 0.0))
    (0, 2)
    >>> route_endpoints(g, 1, "start")
    (1, 1)
    """
    ids = sorted({e.u for e in graph.edges} | {e.v for e in graph.edges})
    if not ids:
        raise InvalidInputError("the structure graph has no edges: nothing to inspect")

    def resolve(which: str, value: int | ArrayLike) -> int:
        if isinstance(value, int | np.integer) and not isinstance(value, bool):
            if int(value) not in graph:
                raise InvalidInputError(f"{which} vertex {int(value)} is not in the graph")
            return int(value)
        p = np.asarray(value, dtype=np.float64).reshape(-1)
        return _nearest_vertex(graph, p[:2] if p.shape == (3,) else p, ids)

    s = resolve("start", start)
    if isinstance(end, str):
        if end not in END_POLICIES:
            raise InvalidInputError(f"end policy {end!r}; expected one of {list(END_POLICIES)}")
        if end == "start":
            return s, s
        g = nx.Graph()
        g.add_nodes_from(ids)
        g.add_weighted_edges_from((e.u, e.v, e.length_m) for e in graph.edges)
        dist = nx.single_source_dijkstra_path_length(g, s)
        far = max(dist.values())
        return s, min(v for v, d in dist.items() if d >= far - 1e-9)
    return s, resolve("end", end)


def required_edges(
    graph: StructureGraph,
    *,
    inspected_bars: Iterable[int] = (),
    required: Iterable[int] | None = None,
) -> tuple[int, ...]:
    """Edge ids a route must still travel: ``required`` (default all), less inspected bars.

    Parameters
    ----------
    graph : StructureGraph
    inspected_bars : iterable of int
        Bars (cluster ids) already inspected; their edges (``edge.cluster``) need not be
        travelled.
    required : iterable of int, optional
        Edge ids to travel; default every edge of the graph.

    Returns
    -------
    tuple of int, sorted.

    Raises
    ------
    InvalidInputError
        ``required`` names an edge that is not in the graph.
    NoRouteError
        Nothing is left to inspect.

    Notes
    -----
    O(E).

    Examples
    --------
    >>> g = StructureGraph.from_edges({0: (0, 0), 1: (1, 0), 2: (1, 2)}, [(0, 1), (1, 2)])
    >>> g = StructureGraph(g.vertices, tuple(e.__class__(e.id, e.u, e.v, e.length_m, e.id)
    ...                                       for e in g.edges))
    >>> required_edges(g, inspected_bars=[0])
    (1,)
    """
    by_id = {e.id: e for e in graph.edges}
    wanted = set(by_id) if required is None else {int(i) for i in required}
    unknown = sorted(wanted - set(by_id))
    if unknown:
        raise InvalidInputError(f"required edges {unknown} are not in the graph")
    done = {int(b) for b in inspected_bars}
    left = tuple(sorted(i for i in wanted if by_id[i].cluster not in done))
    if not left:
        raise NoRouteError("every required edge lies on a bar already inspected")
    return left
