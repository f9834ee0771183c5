"""Structures of the user's own: a GeoJSON layout of member centrelines -> a steel structure.

A layout is a GeoJSON FeatureCollection (RFC 7946 in shape; coordinates are metres in
``map``, not longitude/latitude). Each feature is one member: a ``LineString`` along its
centreline with a ``width_m`` property (0.2-2 m), optionally an ``id`` or a ``name`` property
by which errors name it. The collection may carry a top-level ``"start_pose": [x_m, y_m,
yaw_rad]`` (default: the middle of the first member, heading along it) and ``"name"``::

    {"type": "FeatureCollection", "start_pose": [1.0, 0.0, 0.0],
     "features": [
       {"type": "Feature", "properties": {"width_m": 0.6},
        "geometry": {"type": "LineString", "coordinates": [[0, 0], [6, 0]]}},
       {"type": "Feature", "properties": {"width_m": 0.55, "name": "post"},
        "geometry": {"type": "LineString", "coordinates": [[3, 0], [3, 2]]}}]}

Members meet where their endpoints (or any vertices) coincide within 1 mm, or where a vertex
of one lies within 1 mm of another's centreline: that member is split there (above, the post
splits the first member into two pieces at a T junction). Members that cross or overlap
anywhere else are an error, as are widths out of range, zero-length members and a start pose
with a foot off the steel. The junction steel is built exactly as for the built-in shapes
(:func:`bridgenav.sim.structures.build_structure`); the structure graph has one edge per
piece, and a piece's ``beam`` is the index of the feature it came from.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray

from bridgenav.errors import InvalidInputError
from bridgenav.pibc import poses_safe
from bridgenav.robot import RobotModel
from bridgenav.sim.structures import (
    SteelStructure,
    StructureGeometryError,
    StructureLayout,
    build_structure,
)

__all__ = [
    "MAX_WIDTH_M",
    "MIN_WIDTH_M",
    "NODE_TOLERANCE_M",
    "LayoutError",
    "load_layout",
    "parse_layout",
    "structure_to_layout",
]

MIN_WIDTH_M = 0.2
MAX_WIDTH_M = 2.0
#: Vertices closer than this are one node; a vertex this close to a centreline splits it.
NODE_TOLERANCE_M = 1e-3
# Interior vertices of one member whose two sides turn by less than this are not junctions.
_STRAIGHT_RAD = math.radians(0.5)


class LayoutError(InvalidInputError):
    """An invalid layout file.

    Attributes
    ----------
    features : indices of the features at fault (empty when the file as a whole is).
    """

    def __init__(self, message: str, features: Sequence[int] = ()) -> None:
        super().__init__(message)
        self.features = tuple(int(f) for f in features)


def load_layout(path: str | Path, *, robot: RobotModel | None = None) -> SteelStructure:
    """Read a layout file (GeoJSON) and build its structure: :func:`parse_layout` on its JSON.

    The structure is named for the file's stem unless the file has a top-level ``name``.

    Raises
    ------
    LayoutError
        The file cannot be read, is not JSON, or is not a valid layout (see
        :func:`parse_layout`).
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except OSError as err:
        raise LayoutError(f"layout {p}: cannot read it: {err}") from err
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise LayoutError(f"layout {p}: not GeoJSON (not JSON: {err})") from err
    try:
        return parse_layout(data, name=p.stem, robot=robot)
    except LayoutError as err:
        raise LayoutError(f"layout {p}: {err}", err.features) from err


def parse_layout(data: Any, *, name: str = "layout",
                 robot: RobotModel | None = None) -> SteelStructure:
    """Build the steel structure of a layout (a parsed GeoJSON FeatureCollection).

    Parameters
    ----------
    data : mapping
        The layout (see the module docstring).
    name : str
        The structure's name when the layout has no top-level ``name``.
    robot : RobotModel, optional
        Feet that the start pose must keep on the steel (DESIGN.md defaults).

    Returns
    -------
    SteelStructure
        Seed 0; :attr:`~bridgenav.sim.structures.SteelStructure.view_pose` is the start pose.

    Raises
    ------
    LayoutError
        Naming the feature (index, and its ``id`` or ``name`` when it has one): not a GeoJSON
        FeatureCollection of LineString features; ``width_m`` missing or outside 0.2-2 m; a
        member of zero length (under 1 mm); two members crossing or overlapping without a
        shared node; a junction whose steel cannot be built (members meeting at too sharp an
        angle, a member swallowed by its junctions); a malformed start pose or one with a
        foot corner off the steel.

    Notes
    -----
    Nodes are merged greedily within 1 mm; every node is then tested against every piece
    (one vectorised point-segment distance per node) and splits the pieces it lies on;
    crossings are found with an STR tree. O(V P) for V vertices and P pieces, then
    :func:`~bridgenav.sim.structures.build_structure`.

    Examples
    --------
    >>> t = parse_layout({"type": "FeatureCollection", "features": [
    ...     {"type": "Feature", "properties": {"width_m": 0.6},
    ...      "geometry": {"type": "LineString", "coordinates": [[0, 0], [4, 0]]}},
    ...     {"type": "Feature", "properties": {"width_m": 0.6},
    ...      "geometry": {"type": "LineString", "coordinates": [[2, 0], [2, 2]]}}]})
    >>> len(t.members), len(t.junctions), t.view_pose.tolist()
    (3, 1, [2.0, 0.0, 0.0])
    """
    if not isinstance(data, Mapping) or data.get("type") != "FeatureCollection":
        kind = data.get("type") if isinstance(data, Mapping) else type(data).__name__
        raise LayoutError(f"not a GeoJSON FeatureCollection (type {kind!r})")
    features = data.get("features")
    if not isinstance(features, list) or not features:
        raise LayoutError("not a GeoJSON FeatureCollection: 'features' must be a non-empty list")
    labels = [_label(i, f) for i, f in enumerate(features)]
    lines = [_polyline(f, labels[i], i) for i, f in enumerate(features)]
    widths = [_width(f, labels[i], i) for i, f in enumerate(features)]
    nodes, pieces = _pieces(lines)
    pieces = _split_at_nodes(nodes, pieces)
    _check_crossings(nodes, pieces, labels)
    nodes, pieces = _merge_straight(nodes, pieces, widths, labels)
    layout = StructureLayout(nodes, tuple((a, b, widths[f], f) for a, b, f in pieces))
    title = data.get("name", name)
    start = _start_pose(data.get("start_pose"), lines[0])
    try:
        structure = build_structure(layout, name=str(title), view_pose=start)
    except StructureGeometryError as err:
        bad = sorted({pieces[p][2] for p in err.pieces})
        raise LayoutError(f"{', '.join(labels[f] for f in bad)}: {err}", bad) from err
    if not poses_safe(structure.steel, start[None, :], robot)[0]:
        raise LayoutError(
            f"start pose ({start[0]:.3f}, {start[1]:.3f}, {start[2]:.3f}) has a foot off the "
            "steel" + ("" if "start_pose" in data else f" (the default, the middle of {labels[0]})")
        )
    return structure


def structure_to_layout(structure: SteelStructure) -> dict[str, Any]:
    """A structure as a layout (one feature per member, its start pose its view pose).

    The inverse of :func:`parse_layout` up to piece ids: parsing the result rebuilds the same
    steel and graph. Useful to start a layout of one's own from a built-in shape.

    Examples
    --------
    >>> from bridgenav.sim.structures import make_structure
    >>> d = structure_to_layout(make_structure("T"))
    >>> len(d["features"]), d["features"][0]["properties"]["width_m"]
    (3, 0.6)
    """
    return {
        "type": "FeatureCollection",
        "name": structure.name,
        "start_pose": [float(v) for v in structure.view_pose],
        "features": [
            {"type": "Feature", "id": m.id,
             "properties": {"width_m": m.width_m, "beam": m.beam},
             "geometry": {"type": "LineString", "coordinates": m.centreline.tolist()}}
            for m in structure.members
        ],
    }


# --------------------------------------------------------------------------------------------
# Validation of one feature


def _label(index: int, feature: Any) -> str:
    tag = None
    if isinstance(feature, Mapping):
        props = feature.get("properties")
        tag = feature.get("id")
        if tag is None and isinstance(props, Mapping):
            tag = props.get("name")
    return f"feature {index}" + ("" if tag is None else f" ({tag!r})")


def _polyline(feature: Any, label: str, index: int) -> NDArray[np.float64]:
    """(K >= 2, 2) vertices of a LineString feature, repeated vertices (within 1 mm) dropped."""
    if not isinstance(feature, Mapping) or feature.get("type") != "Feature":
        raise LayoutError(f"{label}: not a GeoJSON Feature", [index])
    geom = feature.get("geometry")
    if not isinstance(geom, Mapping) or geom.get("type") != "LineString":
        kind = geom.get("type") if isinstance(geom, Mapping) else geom
        raise LayoutError(f"{label}: geometry must be a LineString, got {kind!r}", [index])
    coords = geom.get("coordinates")
    try:
        xy = np.array([list(c)[:2] for c in coords], dtype=np.float64)
        if any(len(c) not in (2, 3) for c in coords):
            raise ValueError("positions must have 2 or 3 numbers")
    except (TypeError, ValueError) as err:
        raise LayoutError(f"{label}: malformed LineString coordinates ({err})", [index]) from err
    if xy.ndim != 2 or len(xy) < 2 or not np.isfinite(xy).all():
        raise LayoutError(f"{label}: a LineString needs at least two finite positions", [index])
    keep = np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > NODE_TOLERANCE_M])
    xy = xy[keep]
    if len(xy) < 2 or float(np.hypot(*np.diff(xy, axis=0).T).sum()) <= NODE_TOLERANCE_M:
        raise LayoutError(f"{label}: zero-length member (under {NODE_TOLERANCE_M * 1e3:g} mm)",
                          [index])
    return xy


def _width(feature: Mapping[str, Any], label: str, index: int) -> float:
    props = feature.get("properties")
    w = props.get("width_m") if isinstance(props, Mapping) else None
    if isinstance(w, bool) or not isinstance(w, int | float) or not math.isfinite(w):
        raise LayoutError(f"{label}: properties.width_m must be a number of metres, got {w!r}",
                          [index])
    if not MIN_WIDTH_M <= w <= MAX_WIDTH_M:
        raise LayoutError(f"{label}: width_m = {w:g} m, outside {MIN_WIDTH_M:g}-{MAX_WIDTH_M:g} m",
                          [index])
    return float(w)


def _start_pose(value: Any, first: NDArray[np.float64]) -> NDArray[np.float64]:
    if value is None:
        seg = np.hypot(*np.diff(first, axis=0).T)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        half = s[-1] / 2.0
        k = min(int(np.searchsorted(s, half, side="right")) - 1, len(seg) - 1)
        d = (first[k + 1] - first[k]) / seg[k]
        xy = first[k] + (half - s[k]) * d
        return np.array([xy[0], xy[1], math.atan2(d[1], d[0])])
    try:
        pose = np.array(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as err:
        raise LayoutError(f"start_pose {value!r}: expected [x_m, y_m, yaw_rad]") from err
    if pose.shape != (3,) or not np.isfinite(pose).all():
        raise LayoutError(
            f"start_pose {value!r}: expected three finite numbers [x_m, y_m, yaw_rad]")
    return pose


# --------------------------------------------------------------------------------------------
# Topology: nodes, pieces, splits, crossings


def _pieces(lines: Sequence[NDArray[np.float64]]
            ) -> tuple[NDArray[np.float64], list[tuple[int, int, int]]]:
    """Merge vertices within the tolerance into nodes; one piece (a, b, feature) per segment."""
    nodes: list[NDArray[np.float64]] = []
    pieces: list[tuple[int, int, int]] = []
    for f, line in enumerate(lines):
        ids = []
        for p in line:
            if nodes:
                d = np.hypot(*(np.asarray(nodes) - p).T)
                k = int(np.argmin(d))
                if d[k] <= NODE_TOLERANCE_M:
                    ids.append(k)
                    continue
            nodes.append(p.copy())
            ids.append(len(nodes) - 1)
        pieces += [(a, b, f) for a, b in itertools.pairwise(ids) if a != b]
    return np.asarray(nodes), pieces


def _split_at_nodes(nodes: NDArray[np.float64], pieces: list[tuple[int, int, int]]
                    ) -> list[tuple[int, int, int]]:
    """Split every piece at each node lying on it (within the tolerance, off its ends)."""
    out = list(pieces)
    for n, p in enumerate(nodes):
        ends = np.array([(a, b) for a, b, _f in out])
        a_xy, b_xy = nodes[ends[:, 0]], nodes[ends[:, 1]]
        d = b_xy - a_xy
        t = np.clip(((p - a_xy) * d).sum(axis=1) / (d * d).sum(axis=1), 0.0, 1.0)
        dist = np.hypot(*(a_xy + t[:, None] * d - p).T)
        hit = np.flatnonzero((dist <= NODE_TOLERANCE_M) & (ends[:, 0] != n) & (ends[:, 1] != n))
        for k in sorted(hit, reverse=True):
            a, b, f = out[k]
            out[k:k + 1] = [(a, n, f), (n, b, f)]
    return out


def _check_crossings(nodes: NDArray[np.float64], pieces: list[tuple[int, int, int]],
                     labels: Sequence[str]) -> None:
    segs = shapely.linestrings(np.stack([nodes[[a for a, _b, _f in pieces]],
                                         nodes[[b for _a, b, _f in pieces]]], axis=1))
    left, right = shapely.STRtree(segs).query(segs, predicate="intersects")
    for i, j in zip(left.tolist(), right.tolist(), strict=True):
        if i >= j:
            continue
        shared = set(pieces[i][:2]) & set(pieces[j][:2])
        inter = shapely.intersection(segs[i], segs[j])
        if shared and inter.geom_type == "Point":
            continue
        fi, fj = pieces[i][2], pieces[j][2]
        where = shapely.get_coordinates(inter).mean(axis=0)
        what = "overlap" if inter.geom_type != "Point" else "cross"
        who = (f"{labels[fi]} crosses itself" if fi == fj
               else f"{labels[fi]} and {labels[fj]} {what}")
        raise LayoutError(f"{who} at ({where[0]:.3f}, {where[1]:.3f}) without a shared node "
                          "(end one member on the other's centreline to join them)",
                          sorted({fi, fj}))


def _merge_straight(nodes: NDArray[np.float64], pieces: list[tuple[int, int, int]],
                    widths: Sequence[float], labels: Sequence[str]
                    ) -> tuple[NDArray[np.float64], list[tuple[int, int, int]]]:
    """Join two pieces at a node nothing else meets when they run straight on (a vertex in
    the middle of a member, or two members laid end to end): such a node is no junction (its
    cut would be zero and its polygon empty). Then drop nodes no piece uses.

    Raises LayoutError when the two differ in width (a width step is not a junction).
    """
    out = list(pieces)
    changed = True
    while changed:
        changed = False
        incident: dict[int, list[int]] = {}
        for k, (a, b, _f) in enumerate(out):
            incident.setdefault(a, []).append(k)
            incident.setdefault(b, []).append(k)
        for n, ks in incident.items():
            if len(ks) != 2:
                continue
            (a0, b0, f0), (a1, b1, f1) = out[ks[0]], out[ks[1]]
            far0, far1 = (a0 if b0 == n else b0), (a1 if b1 == n else b1)
            u, v = nodes[n] - nodes[far0], nodes[far1] - nodes[n]
            turn = math.atan2(u[0] * v[1] - u[1] * v[0], float(u @ v))
            if abs(turn) >= _STRAIGHT_RAD:
                continue
            if widths[f0] != widths[f1]:
                raise LayoutError(
                    f"{labels[f0]} and {labels[f1]} meet end to end at ({nodes[n][0]:.3f}, "
                    f"{nodes[n][1]:.3f}) with different widths ({widths[f0]:g} and "
                    f"{widths[f1]:g} m): a width step is not a junction", sorted({f0, f1}))
            out[ks[0]] = (far0, far1, f0)
            del out[ks[1]]
            changed = True
            break
    used = sorted({n for a, b, _f in out for n in (a, b)})
    index = {n: i for i, n in enumerate(used)}
    return nodes[used], [(index[a], index[b], f) for a, b, f in out]
