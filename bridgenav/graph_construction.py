"""Graph construction (Bui & La, Algorithm 2): the structure graph of one segmented frame.

Vertices are cluster centres, midpoints of the borders between neighbouring clusters and bar
ends (where a bar's axis leaves its boundary, kept when farther than :data:`D_MIN_M` from
every other vertex); edges join a centre to its border midpoints and bar ends, weighted by
their Euclidean length. The graph type is :class:`bridgenav.structure_graph.StructureGraph`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from bridgenav.errors import InvalidInputError
from bridgenav.occupancy import check_view
from bridgenav.segmentation import border_length_m
from bridgenav.structure_graph import Edge, StructureGraph, Vertex, VertexKind

__all__ = ["D_MIN_M", "build_structure_graph"]

#: Bar ends closer than this to an existing vertex are not added (metres): 0.3 x the robot's
#: 0.58 m body. A shorter edge gives the route nothing to inspect (the camera already sees
#: that stretch and the robot cannot place its body on it), and an axis that leaves a bar
#: piece through its border with a junction lands right on that border's midpoint.
D_MIN_M = 0.174


def build_structure_graph(
    polygons: Sequence[Any],
    kinds: Sequence[str],
    *,
    neighbours: Iterable[tuple[int, int]] | None = None,
    axes: Sequence[tuple[ArrayLike, ArrayLike] | None] | None = None,
    d_min_m: float = D_MIN_M,
    border_pair_m: float = 0.03,
    border_min_length_m: float = 0.25,
    view: Any | None = None,
    frontier_m: float = 0.05,
) -> StructureGraph:
    """Build the structure graph of a segmented frame (Bui & La, Algorithm 2).

    Parameters
    ----------
    polygons : sequence of shapely.Polygon
        One boundary per cluster (cluster id = position), metres in the steel plane.
    kinds : sequence of {"bar", "junction"}
        Per cluster.
    neighbours : iterable of (int, int), optional
        Neighbouring cluster pairs. None computes them from the polygons: the border of ``a``
        and ``b`` is ``a``'s outline within ``border_pair_m`` of ``b``, and they are neighbours
        when it is at least ``border_min_length_m`` long.
    axes : sequence of (point (2,), direction (2,)) or None, optional
        Per cluster, the bar axis in point + direction form (any direction: vertical bars
        work). None, or None for a bar: the line from its border midpoint through its
        centre (one neighbour), through its two border midpoints (two), else the principal
        axis of its polygon's area.
    d_min_m : float
        A bar end is added only when farther than this from every existing vertex
        (default :data:`D_MIN_M`).
    border_pair_m, border_min_length_m : float
        See ``neighbours``.
    view : shapely Polygon or MultiPolygon, optional
        The region seen (the camera's view footprint, the known part of a map), metres in
        the steel plane. A bar's axis leaving its polygon within ``frontier_m`` of the
        view's edge leaves the view, not the bar: that vertex is a ``frontier``, kept
        whenever it is farther than ``d_min_m`` from every vertex but its own bar's centre
        (a frontier says the steel goes on; dropping it would make the bar look ended).
        A junction whose outline runs along the view's edge for ``border_min_length_m``
        gets a frontier at the middle of that contact (steel goes on beyond it). None:
        everything is seen, and no vertex is a frontier.
    frontier_m : float
        How close to the view's edge a bar's exit is a frontier (about two grid cells).

    Returns
    -------
    StructureGraph
        A junction's centre is the least-squares meeting point of its neighbouring bars'
        axes (given in ``axes``), where the members' centrelines meet, so routes follow
        them on acute junctions too; its centroid when the axes are near parallel, meet
        outside it, or none is given. Vertex ids: cluster centres first (vertex id =
        cluster id, kind ``centre``), then border midpoints (``border``), then bar ends
        (``end`` or ``frontier``). Edges: centre -- border midpoint for each neighbour pair
        (one per side, ``cluster`` = the centre's cluster) and centre -- bar end; lengths
        are Euclidean. A single bar gives its centre and its two ends: one bar, the path
        end -- centre -- end.

    Raises
    ------
    InvalidInputError
        Lengths of ``polygons``, ``kinds``, ``axes`` differ; an unknown kind; a neighbour
        pair that names an unknown cluster; a non-polygon; ``d_min_m`` < 0; a view that is
        not a non-empty polygon; ``frontier_m`` < 0.

    Notes
    -----
    O(C^2) polygon predicates for C clusters when ``neighbours`` is None (C is tens), else
    O(C + P) for P pairs. Unlike the published code, every edge length is computed from its
    own two vertices, bar ends are created, and lines are point + direction, never y = ax + b.

    Examples
    --------
    >>> from shapely.geometry import box
    >>> g = build_structure_graph([box(0.0, 0.0, 0.6, 2.0)], ["bar"])
    >>> [v.kind for v in g.vertices], [round(e.length_m, 2) for e in g.edges]
    (['centre', 'end', 'end'], [1.0, 1.0])
    """
    from shapely.geometry import Polygon

    n = len(polygons)
    if len(kinds) != n:
        raise InvalidInputError(f"{n} polygons but {len(kinds)} kinds")
    if axes is not None and len(axes) != n:
        raise InvalidInputError(f"{n} polygons but {len(axes)} axes")
    if not (np.isfinite(d_min_m) and d_min_m >= 0):
        raise InvalidInputError(f"d_min_m must be >= 0, got {d_min_m!r}")
    if not (np.isfinite(frontier_m) and frontier_m >= 0):
        raise InvalidInputError(f"frontier_m must be >= 0, got {frontier_m!r}")
    edge = None if view is None else check_view(view).boundary
    for k, (p, kind) in enumerate(zip(polygons, kinds, strict=True)):
        if not isinstance(p, Polygon) or p.is_empty:
            raise InvalidInputError(f"cluster {k}: expected a non-empty shapely Polygon")
        if kind not in ("bar", "junction"):
            raise InvalidInputError(f"cluster {k} has kind {kind!r}; expected 'bar' or 'junction'")

    if neighbours is None:
        pairs = _polygon_neighbours(polygons, border_pair_m, border_min_length_m)
    else:
        pairs = sorted({(min(a, b), max(a, b)) for a, b in neighbours})
        for a, b in pairs:
            if not (0 <= a < n and 0 <= b < n) or a == b:
                raise InvalidInputError(f"neighbour pair ({a}, {b}) is not two clusters of {n}")

    xy: list[tuple[float, float]] = []
    kind_of: list[VertexKind] = []
    edges: list[tuple[int, int, int]] = []  # (u, v, cluster)
    for p in polygons:
        c = p.centroid
        if not p.contains(c):
            c = p.point_on_surface()
        xy.append((c.x, c.y))
        kind_of.append("centre")
    if axes is not None:
        for k, kind in enumerate(kinds):
            if kind != "junction":
                continue
            lines = [axes[b] for pair in pairs if k in pair
                     for b in pair if b != k and kinds[b] == "bar" and axes[b] is not None]
            meet = _meeting_point(lines, polygons[k])
            if meet is not None:
                xy[k] = meet
    borders_of: dict[int, list[tuple[float, float]]] = {}
    for a, b in pairs:
        mid = _border_midpoint(polygons[a], polygons[b], border_pair_m)
        vid = len(xy)
        xy.append(mid)
        kind_of.append("border")
        edges.append((a, vid, a))
        edges.append((b, vid, b))
        borders_of.setdefault(a, []).append(mid)
        borders_of.setdefault(b, []).append(mid)
    for k, (p, kind) in enumerate(zip(polygons, kinds, strict=True)):
        if kind != "bar":
            continue
        axis = axes[k] if axes is not None else None
        if axis is None:
            point, direction = _default_axis(p, np.asarray(xy[k]), borders_of.get(k, []))
        else:
            point, direction = axis
        for end in _axis_exits(p, np.asarray(point, float), np.asarray(direction, float), xy[k]):
            gaps = np.hypot(*(np.asarray(xy) - end).T)
            cut = edge is not None and edge.distance(shapely.Point(end)) <= frontier_m
            if cut:
                gaps[k] = np.inf
            if gaps.min() > d_min_m:
                xy.append((float(end[0]), float(end[1])))
                kind_of.append("frontier" if cut else "end")
                edges.append((k, len(xy) - 1, k))
    if edge is not None:
        # A junction on the view's edge: steel goes on beyond it into what is not seen,
        # though no bar piece of it is in view. Its contact with the edge, if at least a
        # border long, is a frontier (the unseen is a neighbour like any other).
        band = edge.buffer(frontier_m)
        for k, (p, kind) in enumerate(zip(polygons, kinds, strict=True)):
            if kind != "junction":
                continue
            contact = _longest_line(p.boundary.intersection(band))
            if contact is None or contact.length < border_min_length_m:
                continue
            on = contact.interpolate(0.5, normalized=True)
            gaps = np.hypot(*(np.asarray(xy) - (on.x, on.y)).T)
            gaps[k] = np.inf
            if gaps.min() > d_min_m:
                xy.append((float(on.x), float(on.y)))
                kind_of.append("frontier")
                edges.append((k, len(xy) - 1, k))
    vertices = tuple(Vertex(i, x, y, kind_of[i]) for i, (x, y) in enumerate(xy))
    pts = np.asarray(xy)
    out = tuple(
        Edge(i, u, v, float(np.hypot(*(pts[u] - pts[v]))), cluster)
        for i, (u, v, cluster) in enumerate(edges)
    )
    return StructureGraph(vertices, out)


def _polygon_neighbours(
    polygons: Sequence[Any], pair_m: float, min_length_m: float
) -> list[tuple[int, int]]:

    arr = np.array(polygons, dtype=object)
    tree = shapely.STRtree(arr)
    left, right = tree.query(arr, predicate="dwithin", distance=pair_m)
    pairs = []
    for a, b in zip(left.tolist(), right.tolist(), strict=True):
        if a >= b:
            continue
        border = polygons[a].boundary.intersection(polygons[b].buffer(pair_m, join_style="mitre"))
        if border_length_m(shapely.get_coordinates(border)) >= min_length_m:
            pairs.append((a, b))
    return sorted(pairs)


#: Axes closer to parallel than this do not fix a meeting point: the junction's centroid is
#: used (a straight bar through a junction with nothing crossing it, say).
_PARALLEL_DEG = 15.0


def _meeting_point(
    lines: Sequence[tuple[ArrayLike, ArrayLike] | None], poly: Any
) -> tuple[float, float] | None:
    """The least-squares meeting point of bar axes ``(point, direction)``: the point with the
    least sum of squared distances to the lines, ``sum(I - d d^T) x = sum(I - d d^T) p``.

    None when the axes are near parallel (the system's smaller eigenvalue is that of two
    lines less than :data:`_PARALLEL_DEG` apart) or the point lies more than 5 cm outside the
    junction ``poly`` (the axes do not meet there). O(lines).
    """
    a = np.zeros((2, 2))
    b = np.zeros(2)
    for line in lines:
        if line is None:
            continue
        point, direction = (np.asarray(v, dtype=np.float64) for v in line)
        d = direction / np.hypot(*direction)
        m = np.eye(2) - np.outer(d, d)
        a += m
        b += m @ point
    if np.linalg.eigvalsh(a)[0] < 1.0 - np.cos(np.deg2rad(_PARALLEL_DEG)):
        return None
    x = np.linalg.solve(a, b)
    if poly.distance(shapely.Point(x)) > 0.05:
        return None
    return (float(x[0]), float(x[1]))


def _longest_line(geom: Any) -> Any | None:
    """The longest connected line of a (multi)line geometry, None when it has none."""
    lines = [g for g in shapely.get_parts(geom) if g.geom_type == "LineString"]
    merged = shapely.line_merge(shapely.multilinestrings(lines)) if lines else None
    parts = [g for g in shapely.get_parts(merged) if g.length > 0] if merged is not None else []
    return max(parts, key=lambda g: g.length) if parts else None


def _border_midpoint(a: Any, b: Any, pair_m: float) -> tuple[float, float]:
    """The middle of the border between two polygons, on the border itself."""

    border = a.boundary.intersection(b.buffer(pair_m, join_style="mitre"))
    pts = shapely.get_coordinates(border)
    if pts.shape[0] == 0:  # neighbours by decree with no shared outline: nearest points
        p, q = shapely.shortest_line(a, b).coords
        return (0.5 * (p[0] + q[0]), 0.5 * (p[1] + q[1]))
    # The border is the shared outline plus two stubs of ``pair_m`` along the neighbouring
    # sides; merged into one path, its middle is the middle of the shared part.
    lines = [g for g in shapely.get_parts(border) if g.geom_type == "LineString"]
    merged = shapely.line_merge(shapely.multilinestrings(lines)) if lines else None
    parts = [g for g in shapely.get_parts(merged) if g.length > 0] if merged is not None else []
    if not parts:
        return (float(pts[0, 0]), float(pts[0, 1]))
    longest = max(parts, key=lambda g: g.length)
    on = longest.interpolate(0.5, normalized=True)
    return (float(on.x), float(on.y))


def _default_axis(
    poly: Any, centre: NDArray[np.float64], borders: list[tuple[float, float]]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A bar's axis when none is given: through its centre and away from its border with a
    junction (one border), or through its two borders; else its area's principal axis. A
    short piece is wider than long, so its principal axis would run across the bar."""
    if len(borders) == 1:
        d = centre - np.asarray(borders[0])
        if np.hypot(*d) > 1e-9:
            return centre, d / np.hypot(*d)
    if len(borders) == 2:
        d = np.asarray(borders[1]) - np.asarray(borders[0])
        if np.hypot(*d) > 1e-9:
            return centre, d / np.hypot(*d)
    return _polygon_axis(poly)


def _polygon_axis(poly: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Centroid and principal direction of a polygon's area (exact second moments)."""

    sxx = syy = sxy = area = cx = cy = 0.0
    oriented = shapely.orient_polygons(poly)
    for ring in (oriented.exterior, *oriented.interiors):
        xy = np.asarray(ring.coords)
        x0, y0 = xy[:-1, 0], xy[:-1, 1]
        x1, y1 = xy[1:, 0], xy[1:, 1]
        cross = x0 * y1 - x1 * y0
        area += cross.sum() / 2.0
        cx += ((x0 + x1) * cross).sum() / 6.0
        cy += ((y0 + y1) * cross).sum() / 6.0
        sxx += ((x0 * x0 + x0 * x1 + x1 * x1) * cross).sum() / 12.0
        syy += ((y0 * y0 + y0 * y1 + y1 * y1) * cross).sum() / 12.0
        sxy += ((x0 * y1 + 2 * x0 * y0 + 2 * x1 * y1 + x1 * y0) * cross).sum() / 24.0
    centre = np.array([cx, cy]) / area
    cov = np.array([[sxx, sxy], [sxy, syy]]) / area - np.outer(centre, centre)
    _, vecs = np.linalg.eigh(cov)
    return centre, vecs[:, -1]


def _axis_exits(
    poly: Any, point: NDArray[np.float64], direction: NDArray[np.float64],
    centre: tuple[float, float],
) -> list[NDArray[np.float64]]:
    """Where the line ``point + t * direction`` leaves the polygon, either side of the centre.

    The line is cut by the polygon; the piece nearest the cluster centre gives the two exits.
    """
    from shapely.geometry import LineString, Point

    d = direction / np.hypot(*direction)
    x0, y0, x1, y1 = poly.bounds
    reach = 2.0 * float(np.hypot(x1 - x0, y1 - y0)) + float(np.hypot(*(point - centre)))
    line = LineString([point - reach * d, point + reach * d])
    inside = poly.intersection(line)
    parts = [g for g in shapely.get_parts(inside) if isinstance(g, LineString) and g.length > 0]
    if not parts:
        return []
    c = Point(centre)
    best = min(parts, key=lambda g: g.distance(c))
    coords = np.asarray(best.coords)
    return [coords[0], coords[-1]]
