"""Simulated steel structures: flanges (members) meeting at junctions, with their ground truth.

A structure is laid out in the plane of the steel's top surface (``map`` x, y; the surface is at
``top_z_m``) as *nodes* joined by straight *bar pieces* of a given flange width. A node where one
piece ends is a free end; a node where two or more pieces meet is a junction (the paper's
"cross area"). The ground truth splits the steel into regions that tile it without overlap:

- a **junction** polygon per junction node: the steel around the node out to a cut across each
  incident piece, perpendicular to it, at the distance where that piece's flange stops
  overlapping any other incident flange. Its outline runs along the flange edges and, where two
  neighbouring pieces leave a reflex gap (an L corner, a truss end), closes the outer corner as a
  mitred plate would;
- a **member** polygon per bar piece: its flange rectangle from the cut at each junction end (or
  the free end) to the cut at the other, so every member polygon is a rectangle.

A continuous flange that crosses a junction is two members, one each side, as a segmentation
of the cloud sees it (a cross is 4 members and 1 junction; an I is 5 members and 2 junctions).
``steel`` is the union of all those polygons.

The structure graph (:class:`~bridgenav.structure_graph.StructureGraph`) has one vertex per node:
kind ``"junction"`` (ids ``0 .. J-1``, equal to the junction ids) then kind ``"end"`` (the centre
of a free end's edge). Each member is one edge from its ``u`` vertex to its ``v`` vertex whose id
and ``cluster`` are the member id and whose length is the member's centreline length (the
node-to-node distance: the robot's reference point travels the centreline through a junction's
centre).

Shapes (``make_structure(shape, seed=...)``): the paper's five, ``L``, ``T``, ``cross``, ``K``
(diagonals at 52-68 degrees to the stem) and ``I`` (two T junctions joined by a web: five bar
pieces); and two layouts far larger than one camera frame, ``truss`` (a Warren truss laid flat,
six panels plus an overhang at each end: 13-15 m, 25 members) and ``grid`` (three girders and six
cross-beams: 12 m, 33 members), and ``girders``, a 30 m two-girder bridge with seven
cross-frames (23 members). :func:`build_structure` builds any :class:`StructureLayout`
(:mod:`bridgenav.layout` reads one from a GeoJSON file). ``seed=0`` is the nominal shape;
any other seed draws flange widths in 0.50-0.70 m (DESIGN.md: narrower flanges leave no
mobile-mode turn), arm lengths, angles and thickness from their ranges, and rotates the whole
structure about the origin.

Paper shapes are sized for one frame of the default camera (:mod:`bridgenav.sim.camera`, the
``mast`` mount): from :attr:`SteelStructure.view_pose` it sees every bar to within its last
0.1 m and 100k-400k points. Arms (junction centre to free end, :data:`ARM_RANGES_M`) stay at the
low end of the issue's 1.0-2.0 m: cross 1.0-1.2, I 1.0-1.1 (web too), T and K 1.0-1.3. The L has
the least steel, so it gets longer arms (1.3-1.6 m) and flanges from the wide end of the range
(0.60-0.70 m) to fill the frame like the others.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from shapely.geometry import mapping, shape

from bridgenav.errors import InvalidInputError
from bridgenav.sim.camera import find_view_pose
from bridgenav.structure_graph import Edge, StructureGraph, Vertex

__all__ = [
    "PAPER_SHAPES",
    "SHAPES",
    "TRUTH_SCHEMA",
    "Junction",
    "Member",
    "SteelStructure",
    "StructureGeometryError",
    "StructureLayout",
    "build_structure",
    "make_structure",
]

SHAPES: tuple[str, ...] = ("L", "T", "cross", "K", "I", "truss", "grid", "girders")
PAPER_SHAPES: tuple[str, ...] = ("L", "T", "cross", "K", "I")
TRUTH_SCHEMA = "bridgenav.sim.truth/1"

WIDTH_RANGE_M = (0.50, 0.70)
L_WIDTH_RANGE_M = (0.60, 0.70)
# Arm lengths (junction centre to free end; the I's web too) per paper shape: within the
# issue's 1.0-2.0 m, sized so one frame of the default camera holds the whole shape. The L
# has the least steel, so its arms are longer to fill the frame as well as the others do.
ARM_RANGES_M: dict[str, tuple[float, float]] = {
    "L": (1.3, 1.6), "T": (1.0, 1.3), "cross": (1.0, 1.2), "K": (1.0, 1.3), "I": (1.0, 1.1),
}
THICKNESS_RANGE_M = (0.016, 0.040)
_NOMINAL_WIDTH_M = 0.60
_NOMINAL_THICKNESS_M = 0.025


def _ro(a: NDArray[Any]) -> NDArray[Any]:
    a.flags.writeable = False
    return a


@dataclass(frozen=True, slots=True, eq=False)
class Member:
    """One bar piece of a flange, between two graph vertices.

    Attributes
    ----------
    id : member id (also the graph edge id and the edge's ``cluster``).
    polygon : shapely Polygon in ``map`` (metres): the flange rectangle between the junction
        cuts (or free end); it shares its cut edges with the junction polygons.
    centreline : (2, 2) float64, read-only: start and end xy (metres), the positions of
        vertices ``u`` and ``v`` (a junction centre or the middle of a free end's edge).
    width_m, thickness_m : flange width and plate thickness.
    length_m : centreline length, ``u`` to ``v``.
    u, v : graph vertex ids at the start and the end of the centreline.
    beam : id of the continuous flange this piece belongs to (pieces of one flange share it).
    """

    id: int
    polygon: shapely.Polygon
    centreline: NDArray[np.float64]
    width_m: float
    length_m: float
    thickness_m: float
    u: int
    v: int
    beam: int

    @property
    def direction(self) -> NDArray[np.float64]:
        """(2,) unit vector from ``u`` to ``v``."""
        d = self.centreline[1] - self.centreline[0]
        return d / np.hypot(*d)


@dataclass(frozen=True, slots=True, eq=False)
class Junction:
    """A junction (cross area) where two or more members meet.

    Attributes
    ----------
    id : junction id, equal to its graph vertex id.
    polygon : shapely Polygon in ``map``: the steel around the node out to the member cuts.
    centre_xy : (2,) float64, read-only: the node where the member centrelines meet.
    members : ids of the incident members, counter-clockwise from the +x direction.
    """

    id: int
    polygon: shapely.Polygon
    centre_xy: NDArray[np.float64]
    members: tuple[int, ...]


@dataclass(frozen=True, slots=True, eq=False)
class SteelStructure:
    """A simulated steel structure and its ground truth (everything in ``map``, metres).

    Attributes
    ----------
    name : the shape (one of :data:`SHAPES`), or a user layout's name.
    seed : the seed it was drawn with (0 = nominal).
    members, junctions : the regions that tile the steel (see the module docstring).
    graph : the ground-truth structure graph (vertex kinds ``junction`` and ``end``).
    steel : shapely (Multi)Polygon, the union of all member and junction polygons, prepared.
    view_pose : (3,) float64, read-only: ``[x_m, y_m, yaw_rad]``, a safe pose (all eight foot
        corners at least 2 cm inside ``steel``). For the paper shapes, one frame of the default
        camera from it sees the whole structure; for ``truss`` and ``grid`` it is a pose near
        the structure's first end from which the default camera sees a well-filled frame.
    top_z_m : height of the steel's top surface in ``map``.
    thickness_m : plate thickness of the flanges (one value per structure).
    """

    name: str
    seed: int
    members: tuple[Member, ...]
    junctions: tuple[Junction, ...]
    graph: StructureGraph
    steel: shapely.Polygon | shapely.MultiPolygon
    view_pose: NDArray[np.float64]
    top_z_m: float = 0.0
    thickness_m: float = _NOMINAL_THICKNESS_M

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(min_x, min_y, max_x, max_y)`` of the steel, metres."""
        b = self.steel.bounds
        return (float(b[0]), float(b[1]), float(b[2]), float(b[3]))

    def to_truth_dict(self) -> dict[str, Any]:
        """The ground truth as a JSON-ready dict (schema :data:`TRUTH_SCHEMA`).

        Polygons are GeoJSON-style ``{"type": "Polygon", "coordinates": [[[x, y], ...]]}``;
        ``graph`` is :meth:`StructureGraph.to_dict`. :meth:`from_truth_dict` reads it back.
        """
        return {
            "schema": TRUTH_SCHEMA,
            "name": self.name,
            "seed": self.seed,
            "frame_id": "map",
            "top_z_m": self.top_z_m,
            "thickness_m": self.thickness_m,
            "view_pose": [float(v) for v in self.view_pose],
            "members": [
                {
                    "id": m.id,
                    "u": m.u,
                    "v": m.v,
                    "beam": m.beam,
                    "width_m": m.width_m,
                    "length_m": m.length_m,
                    "thickness_m": m.thickness_m,
                    "centreline": m.centreline.tolist(),
                    "polygon": _geojson(m.polygon),
                }
                for m in self.members
            ],
            "junctions": [
                {
                    "id": j.id,
                    "centre_xy": j.centre_xy.tolist(),
                    "members": list(j.members),
                    "polygon": _geojson(j.polygon),
                }
                for j in self.junctions
            ],
            "steel": _geojson(self.steel),
            "graph": self.graph.to_dict(),
        }

    @classmethod
    def from_truth_dict(cls, data: Mapping[str, Any]) -> SteelStructure:
        """Rebuild a structure from :meth:`to_truth_dict` output (e.g. a parsed truth JSON).

        Raises
        ------
        InvalidInputError
            When the dict is not of schema :data:`TRUTH_SCHEMA` or a field is missing/malformed.
        """
        if data.get("schema") != TRUTH_SCHEMA:
            raise InvalidInputError(
                f"truth schema is {data.get('schema')!r}; expected {TRUTH_SCHEMA!r}"
            )
        try:
            members = tuple(
                Member(
                    id=int(m["id"]),
                    polygon=shape(m["polygon"]),
                    centreline=_ro(np.asarray(m["centreline"], dtype=np.float64).reshape(2, 2)),
                    width_m=float(m["width_m"]),
                    length_m=float(m["length_m"]),
                    thickness_m=float(m["thickness_m"]),
                    u=int(m["u"]),
                    v=int(m["v"]),
                    beam=int(m["beam"]),
                )
                for m in data["members"]
            )
            junctions = tuple(
                Junction(
                    id=int(j["id"]),
                    polygon=shape(j["polygon"]),
                    centre_xy=_ro(np.asarray(j["centre_xy"], dtype=np.float64).reshape(2)),
                    members=tuple(int(i) for i in j["members"]),
                )
                for j in data["junctions"]
            )
            steel = shape(data["steel"])
            shapely.prepare(steel)
            return cls(
                name=str(data["name"]),
                seed=int(data["seed"]),
                members=members,
                junctions=junctions,
                graph=StructureGraph.from_dict(data["graph"]),
                steel=steel,
                view_pose=_ro(np.asarray(data["view_pose"], dtype=np.float64).reshape(3)),
                top_z_m=float(data["top_z_m"]),
                thickness_m=float(data["thickness_m"]),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise InvalidInputError(f"malformed truth dict: {err!r}") from err


def _geojson(geom: shapely.Geometry) -> dict[str, Any]:
    """GeoJSON-style mapping with lists (not tuples), so it equals its own JSON round trip."""

    def lists(x: Any) -> Any:
        return [lists(v) for v in x] if isinstance(x, list | tuple) else float(x)

    m = mapping(geom)
    return {"type": m["type"], "coordinates": lists(m["coordinates"])}


# --------------------------------------------------------------------------------------------
# Layout: nodes and pieces, then the geometry of cuts, junctions and members.


class StructureGeometryError(InvalidInputError):
    """A layout whose junction steel cannot be built: a junction outline that is not a valid
    polygon, or a piece swallowed by the junctions at its ends.

    Attributes
    ----------
    pieces : indices (into :attr:`StructureLayout.pieces`) of the pieces involved.
    """

    def __init__(self, message: str, pieces: Sequence[int]) -> None:
        super().__init__(message)
        self.pieces = tuple(int(p) for p in pieces)


@dataclass(frozen=True, slots=True)
class StructureLayout:
    """The skeleton of a structure: nodes joined by straight flange pieces (``map``, metres).

    Attributes
    ----------
    nodes : (K, 2) float64 node positions. A node with one piece is a free end, with two or
        more a junction.
    pieces : ``(node a, node b, width_m, beam id)`` per piece; the piece's member id is its
        index. Pieces of one continuous flange share a beam id.
    thickness_m : plate thickness of every flange.
    view_region : where :func:`build_structure` looks for the view pose: None = anywhere
        (the whole structure must be in view, as for the paper shapes); else ``(x, y,
        radius)`` near one end of a layout larger than one frame.
    """

    nodes: NDArray[np.float64]
    pieces: tuple[tuple[int, int, float, int], ...]
    thickness_m: float = _NOMINAL_THICKNESS_M
    view_region: tuple[float, float, float] | None = None


def make_structure(shape: str, *, seed: int = 0) -> SteelStructure:
    """Build one of the simulated structures with its ground truth.

    Parameters
    ----------
    shape : str
        One of :data:`SHAPES`: ``"L"``, ``"T"``, ``"cross"``, ``"K"``, ``"I"``, ``"truss"``,
        ``"grid"``, ``"girders"``.
    seed : int, default 0
        0 gives the nominal shape (mid-range widths and arms, right angles, unrotated);
        any other non-negative seed draws widths, lengths, angles, thickness and a rotation.
        The same seed always gives the same structure.

    Returns
    -------
    SteelStructure

    Raises
    ------
    InvalidInputError
        Unknown ``shape``, or ``seed`` not a non-negative int.

    Notes
    -----
    Junction cuts come from intersecting each pair of incident flange rectangles (shapely);
    the view pose from a search over safe poses (:func:`bridgenav.sim.camera.find_view_pose`).
    Results are cached per ``(shape, seed)``; structures are immutable. O(members) geometry
    plus the view-pose search (tens of milliseconds).

    Examples
    --------
    >>> s = make_structure("cross")
    >>> len(s.members), len(s.junctions), len(s.graph.edges)
    (4, 1, 4)
    >>> round(sum(m.length_m for m in s.members), 2)
    4.4
    """
    if shape not in SHAPES:
        raise InvalidInputError(f"unknown shape {shape!r}; expected one of {list(SHAPES)}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InvalidInputError(f"seed must be a non-negative int, got {seed!r}")
    return _make_cached(shape, int(seed))


@functools.lru_cache(maxsize=64)
def _make_cached(shape: str, seed: int) -> SteelStructure:
    rng = np.random.default_rng(seed) if seed else None
    layout = _LAYOUTS[shape](rng)
    if rng is not None:
        layout = _rotated(layout, float(rng.uniform(0.0, 2.0 * math.pi)))
    return build_structure(layout, name=shape, seed=seed)


def _draw(rng: np.random.Generator | None, nominal: float, lo: float, hi: float) -> float:
    return nominal if rng is None else float(rng.uniform(lo, hi))


def _width(rng: np.random.Generator | None, nominal: float = _NOMINAL_WIDTH_M,
           lo: float = WIDTH_RANGE_M[0], hi: float = WIDTH_RANGE_M[1]) -> float:
    return _draw(rng, nominal, lo, hi)


def _arm(rng: np.random.Generator | None, shape: str) -> float:
    lo, hi = ARM_RANGES_M[shape]
    return _draw(rng, round((lo + hi) / 2, 6), lo, hi)


def _thickness(rng: np.random.Generator | None) -> float:
    return _draw(rng, _NOMINAL_THICKNESS_M, *THICKNESS_RANGE_M)


def _unit(angle_rad: float) -> NDArray[np.float64]:
    return np.array([math.cos(angle_rad), math.sin(angle_rad)])


def _layout_l(rng: np.random.Generator | None) -> StructureLayout:
    turn = math.radians(_draw(rng, 90.0, 75.0, 105.0))
    a, b = _arm(rng, "L"), _arm(rng, "L")
    nodes = np.array([[0.0, 0.0], [a, 0.0], b * _unit(turn)])
    # The L has the least steel of the five: its flanges come from the wide end of the range
    # so one frame still holds >= 100k points of it.
    w0, w1 = _width(rng, 0.65, *L_WIDTH_RANGE_M), _width(rng, 0.65, *L_WIDTH_RANGE_M)
    return StructureLayout(nodes, ((0, 1, w0, 0), (0, 2, w1, 1)), _thickness(rng), None)


def _layout_t(rng: np.random.Generator | None) -> StructureLayout:
    stub_angle = math.radians(_draw(rng, 90.0, 75.0, 105.0))
    wt, ws = _width(rng), _width(rng)
    nodes = np.array([
        [0.0, 0.0], [-_arm(rng, "T"), 0.0], [_arm(rng, "T"), 0.0],
        _arm(rng, "T") * _unit(stub_angle),
    ])
    pieces = ((0, 1, wt, 0), (0, 2, wt, 0), (0, 3, ws, 1))
    return StructureLayout(nodes, pieces, _thickness(rng), None)


def _layout_cross(rng: np.random.Generator | None) -> StructureLayout:
    angle = math.radians(_draw(rng, 90.0, 75.0, 105.0))
    wa, wb = _width(rng), _width(rng)
    nodes = np.array([
        [0.0, 0.0], [_arm(rng, "cross"), 0.0], [-_arm(rng, "cross"), 0.0],
        _arm(rng, "cross") * _unit(angle), -_arm(rng, "cross") * _unit(angle),
    ])
    pieces = ((0, 1, wa, 0), (0, 2, wa, 0), (0, 3, wb, 1), (0, 4, wb, 1))
    return StructureLayout(nodes, pieces, _thickness(rng), None)


def _layout_k(rng: np.random.Generator | None) -> StructureLayout:
    # The stem runs along y; the two diagonals leave its middle to the right, each at
    # 22-38 degrees from the perpendicular (52-68 degrees to the stem): sharper angles make
    # the junction swallow most of a 1.0-1.3 m arm.
    up = math.radians(_draw(rng, 30.0, 22.0, 38.0))
    down = -math.radians(_draw(rng, 30.0, 22.0, 38.0))
    w_stem = _width(rng)
    nodes = np.array([
        [0.0, 0.0], [0.0, _arm(rng, "K")], [0.0, -_arm(rng, "K")],
        _arm(rng, "K") * _unit(up), _arm(rng, "K") * _unit(down),
    ])
    pieces = ((0, 1, w_stem, 0), (0, 2, w_stem, 0), (0, 3, _width(rng), 1), (0, 4, _width(rng), 2))
    return StructureLayout(nodes, pieces, _thickness(rng), None)


def _layout_i(rng: np.random.Generator | None) -> StructureLayout:
    # Two parallel flanges (along x) joined at their middles by a web (along y): two T
    # junctions, five bar pieces.
    web = _arm(rng, "I")
    web_angle = math.radians(_draw(rng, 90.0, 85.0, 95.0))
    top = web * _unit(web_angle)
    w_bottom, w_top, w_web = _width(rng), _width(rng), _width(rng)
    nodes = np.array([
        [0.0, 0.0], top,
        [-_arm(rng, "I"), 0.0], [_arm(rng, "I"), 0.0],
        top - np.array([_arm(rng, "I"), 0.0]), top + np.array([_arm(rng, "I"), 0.0]),
    ])
    pieces = (
        (0, 2, w_bottom, 0), (0, 3, w_bottom, 0),
        (0, 1, w_web, 1),
        (1, 4, w_top, 2), (1, 5, w_top, 2),
    )
    return StructureLayout(nodes, pieces, _thickness(rng), None)


def _layout_truss(rng: np.random.Generator | None) -> StructureLayout:
    # A Warren truss laid flat: bottom chord along y=0 with an overhang at each end, top
    # chord along y=height, diagonals zig-zagging between them. Chords are the wider flanges.
    n_panels = 6
    panel = _draw(rng, 2.0, 1.8, 2.2)
    height = _draw(rng, math.sqrt(3.0), 1.5, 1.9)
    overhang = _draw(rng, 1.0, 0.9, 1.1)
    w_bottom = _width(rng, 0.65, 0.60, 0.70)
    w_top = _width(rng, 0.65, 0.60, 0.70)
    bottom = [np.array([k * panel, 0.0]) for k in range(n_panels + 1)]
    top = [np.array([(k + 0.5) * panel, height]) for k in range(n_panels)]
    ends = [np.array([-overhang, 0.0]), np.array([n_panels * panel + overhang, 0.0])]
    nodes = [*bottom, *top, *ends]
    b0, t0 = 0, n_panels + 1
    left_end, right_end = len(nodes) - 2, len(nodes) - 1
    pieces: list[tuple[int, int, float, int]] = [(b0, left_end, w_bottom, 0)]
    pieces += [(b0 + k, b0 + k + 1, w_bottom, 0) for k in range(n_panels)]
    pieces.append((b0 + n_panels, right_end, w_bottom, 0))
    pieces += [(t0 + k, t0 + k + 1, w_top, 1) for k in range(n_panels - 1)]
    beam = 2
    for k in range(n_panels):
        pieces.append((b0 + k, t0 + k, _width(rng, 0.55, 0.50, 0.60), beam))
        pieces.append((t0 + k, b0 + k + 1, _width(rng, 0.55, 0.50, 0.60), beam + 1))
        beam += 2
    return StructureLayout(np.array(nodes), tuple(pieces), _thickness(rng), (0.0, 0.0, 2.5))


def _layout_grid(rng: np.random.Generator | None) -> StructureLayout:
    # Three girders along x and six cross-beams between the outer girders (T junctions on the
    # outer girders, crosses on the middle one), possibly skewed; girders overhang both ends.
    n_girders, n_beams = 3, 6
    spacing = _draw(rng, 2.3, 2.0, 2.6)
    skew = math.radians(_draw(rng, 0.0, -10.0, 10.0))
    overhang = _draw(rng, 1.0, 0.9, 1.1)
    xs = np.cumsum([0.0] + [_draw(rng, 2.0, 1.8, 2.2) for _ in range(n_beams - 1)])
    along = np.array([math.tan(skew), 1.0])  # a cross-beam's direction per unit of y
    nodes: list[NDArray[np.float64]] = []
    index: dict[tuple[int, int], int] = {}
    for g in range(n_girders):
        for b in range(n_beams):
            index[(g, b)] = len(nodes)
            nodes.append(np.array([xs[b], 0.0]) + g * spacing * along)
    pieces: list[tuple[int, int, float, int]] = []
    for g in range(n_girders):
        w = _width(rng, 0.65, 0.60, 0.70)
        row = [index[(g, b)] for b in range(n_beams)]
        start = len(nodes)
        nodes.append(nodes[row[0]] - [overhang, 0.0])
        nodes.append(nodes[row[-1]] + [overhang, 0.0])
        pieces.append((row[0], start, w, g))
        pieces += [(row[k], row[k + 1], w, g) for k in range(n_beams - 1)]
        pieces.append((row[-1], start + 1, w, g))
    for b in range(n_beams):
        w = _width(rng, 0.55, 0.50, 0.60)
        pieces += [(index[(g, b)], index[(g + 1, b)], w, n_girders + b)
                   for g in range(n_girders - 1)]
    return StructureLayout(np.array(nodes), tuple(pieces), _thickness(rng), (-overhang, 0.0, 2.5))


def _layout_girders(rng: np.random.Generator | None) -> StructureLayout:
    # A 30 m two-girder bridge seen from above: two girders along x, 30 m long, joined by
    # seven cross-frames (T junctions on both girders), the girders overhanging the end
    # cross-frames by 1 m. The paper's open route matters most here: 30 m is ten frames.
    n_frames = 7
    length = 30.0
    overhang = _draw(rng, 1.0, 0.9, 1.1)
    spacing = _draw(rng, 2.4, 2.2, 2.6)
    bay = (length - 2.0 * overhang) / (n_frames - 1)
    xs = overhang + bay * np.arange(n_frames)
    nodes: list[NDArray[np.float64]] = []
    pieces: list[tuple[int, int, float, int]] = []
    for g in range(2):
        y = g * spacing
        w = _width(rng, 0.65, 0.60, 0.70)
        first = len(nodes)
        nodes.append(np.array([0.0, y]))
        nodes += [np.array([x, y]) for x in xs]
        nodes.append(np.array([length, y]))
        pieces += [(first + k, first + k + 1, w, g) for k in range(n_frames + 1)]
    stride = n_frames + 2
    for k in range(n_frames):
        pieces.append((1 + k, stride + 1 + k, _width(rng, 0.55, 0.50, 0.60), 2 + k))
    return StructureLayout(np.array(nodes), tuple(pieces), _thickness(rng), (0.0, 0.0, 2.5))


_LAYOUTS = {
    "L": _layout_l,
    "T": _layout_t,
    "cross": _layout_cross,
    "K": _layout_k,
    "I": _layout_i,
    "truss": _layout_truss,
    "grid": _layout_grid,
    "girders": _layout_girders,
}


def _rotated(layout: StructureLayout, angle_rad: float) -> StructureLayout:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    rot = np.array([[c, -s], [s, c]])
    region = layout.view_region
    if region is not None:
        x, y = rot @ np.array(region[:2])
        region = (float(x), float(y), region[2])
    return StructureLayout(layout.nodes @ rot.T, layout.pieces, layout.thickness_m, region)


def _rectangle(origin: NDArray[np.float64], u: NDArray[np.float64], s0: float, s1: float,
               width_m: float) -> NDArray[np.float64]:
    """(4, 2) corners, counter-clockwise, of the flange strip ``s0 <= s <= s1`` along ``u``."""
    n = np.array([-u[1], u[0]]) * (width_m / 2.0)
    a, b = origin + s0 * u, origin + s1 * u
    return np.array([a - n, b - n, b + n, a + n])


def _cut_distance(node: NDArray[np.float64], u: NDArray[np.float64], length_m: float,
                  width_m: float, others: Sequence[tuple[NDArray[np.float64], float, float]]
                  ) -> float:
    """How far along ``u`` the piece's flange still overlaps another incident flange."""
    own = shapely.Polygon(_rectangle(node, u, 0.0, length_m, width_m))
    cut = 0.0
    for v, other_length, other_width in others:
        inter = own.intersection(shapely.Polygon(_rectangle(node, v, 0.0, other_length,
                                                            other_width)))
        if not inter.is_empty:
            xy = shapely.get_coordinates(inter)
            cut = max(cut, float(((xy - node) @ u).max()))
    return cut


def _line_intersection(p: NDArray[np.float64], u: NDArray[np.float64], q: NDArray[np.float64],
                       v: NDArray[np.float64]) -> tuple[float, float] | None:
    """Parameters (a, b) with p + a u = q + b v, or None for (near-)parallel lines."""
    den = u[0] * v[1] - u[1] * v[0]
    if abs(den) < 1e-9:
        return None
    w = q - p
    return (w[0] * v[1] - w[1] * v[0]) / den, (w[0] * u[1] - w[1] * u[0]) / den


_GRID_M = 1e-9  # coordinate grid of all polygons: GEOS overlays fail on 1e-16 near-misses


def _snap(corners: Sequence[NDArray[np.float64]] | NDArray[np.float64]) -> shapely.Polygon:
    """A polygon on the coordinate grid: corners within 1e-16 of each other become one."""
    xy = np.round(np.asarray(corners, dtype=np.float64), 9)
    return shapely.remove_repeated_points(shapely.Polygon(xy), 0.0)


def build_structure(layout: StructureLayout, *, name: str, seed: int = 0,
                    view_pose: ArrayLike | None = None) -> SteelStructure:
    """The steel and ground truth of a layout: junction and member polygons, graph, view pose.

    Parameters
    ----------
    layout : StructureLayout
        Nodes and pieces in ``map``. Pieces must meet only at shared nodes (not checked
        here: :mod:`bridgenav.layout` checks user layouts).
    name : str
        The structure's name (a shape, or a layout file's stem).
    seed : int
        Recorded in the result (0 for a user layout).
    view_pose : (3,) array_like, optional
        ``[x_m, y_m, yaw_rad]`` to use as :attr:`SteelStructure.view_pose` (not checked for
        safety here); default: searched (see :func:`make_structure`).

    Returns
    -------
    SteelStructure

    Raises
    ------
    StructureGeometryError
        A junction outline is not a valid polygon (flanges at too sharp an angle), a piece is
        swallowed by the junctions at its ends (shorter than their overlap plus 5 cm), or the
        tiles overlap; the error names the pieces.
    InvalidInputError
        No safe view pose exists (``view_pose`` not given).

    Notes
    -----
    For each junction node, each incident piece is cut where its flange stops overlapping
    every other incident flange (pairwise rectangle intersections); the junction outline runs
    through the cut corners, mitring reflex gaps. O(sum over nodes of degree^2) shapely
    intersections plus the view-pose search.
    """
    nodes = layout.nodes
    k = len(nodes)
    incident: list[list[int]] = [[] for _ in range(k)]
    for i, (a, b, _w, _beam) in enumerate(layout.pieces):
        incident[a].append(i)
        incident[b].append(i)
    is_junction = [len(inc) >= 2 for inc in incident]
    # Vertex ids: junctions first (so junction id == vertex id), then free ends.
    order = [n for n in range(k) if is_junction[n]] + [n for n in range(k) if not is_junction[n]]
    vid = {n: i for i, n in enumerate(order)}

    def outward(piece: int, node: int) -> tuple[NDArray[np.float64], float]:
        a, b = layout.pieces[piece][:2]
        d = nodes[b if node == a else a] - nodes[node]
        length = float(np.hypot(*d))
        return d / length, length

    cuts: dict[tuple[int, int], float] = {}  # (piece, node) -> cut distance from the node
    # (piece, node) -> the cut's (right, left) corners, seen looking out of the node. Members
    # reuse these very arrays, so shared edges have identical coordinates and the union of
    # the tiles is clean (no float slivers).
    cut_corners: dict[tuple[int, int], tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
    junctions: list[Junction] = []
    junction_nodes = [n for n in order if is_junction[n]]
    for n in junction_nodes:
        for p in incident[n]:
            u, length = outward(p, n)
            others = [(*outward(q, n), layout.pieces[q][2]) for q in incident[n] if q != p]
            cuts[(p, n)] = _cut_distance(nodes[n], u, length, layout.pieces[p][2], others)
    # A piece swallowed by its junctions would leave them outlines that fold over.
    for i, (a, b, _w, _beam) in enumerate(layout.pieces):
        length = outward(i, a)[1]
        left_m = length - cuts.get((i, a), 0.0) - cuts.get((i, b), 0.0)
        if left_m < 0.05:
            raise StructureGeometryError(
                f"{name}: piece {i} ({length:.3f} m) is swallowed by the junctions at its "
                f"ends ({left_m:.3f} m of it left outside them; at least 0.05 m needed)", [i])
    for n in junction_nodes:
        node = nodes[n]
        inc = incident[n]
        dirs = {p: outward(p, n) for p in inc}
        inc = sorted(inc, key=lambda p: math.atan2(dirs[p][0][1], dirs[p][0][0]) % (2 * math.pi))
        widths = {p: layout.pieces[p][2] for p in inc}
        outline: list[NDArray[np.float64]] = []
        for i, p in enumerate(inc):
            u, w = dirs[p][0], widths[p]
            nrm = np.array([-u[1], u[0]]) * (w / 2.0)
            right, left = node + cuts[(p, n)] * u - nrm, node + cuts[(p, n)] * u + nrm
            cut_corners[(p, n)] = (right, left)
            outline += [right, left]
            q = inc[(i + 1) % len(inc)]
            v, wq = dirs[q][0], widths[q]
            right_q = node + cuts[(q, n)] * v - np.array([-v[1], v[0]]) * (wq / 2.0)
            ab = _line_intersection(left, u, right_q, v)
            # A far intersection means nearly parallel flanges of unequal width: join the cut
            # corners directly instead of mitring out to a spike.
            if ab is not None and max(abs(ab[0]), abs(ab[1])) < 4.0 * max(w, wq):
                outline.append(left + ab[0] * u)
        poly = _snap(outline)
        if not poly.is_valid:
            raise StructureGeometryError(
                f"{name}: the junction of pieces {sorted(inc)} at ({node[0]:.3f}, "
                f"{node[1]:.3f}) is not a valid polygon (flanges at too sharp an angle?)", inc)
        junctions.append(Junction(vid[n], poly, _ro(node.copy()), tuple(inc)))

    members: list[Member] = []
    edges: list[Edge] = []
    for i, (a, b, w, beam) in enumerate(layout.pieces):
        u, length = outward(i, a)
        s0 = cuts.get((i, a), 0.0)
        s1 = length - cuts.get((i, b), 0.0)
        rect = _rectangle(nodes[a], u, s0, s1, w)
        if (i, a) in cut_corners:
            rect[0], rect[3] = cut_corners[(i, a)]
        if (i, b) in cut_corners:
            rect[2], rect[1] = cut_corners[(i, b)]
        poly = _snap(rect)
        members.append(Member(i, poly, _ro(np.array([nodes[a], nodes[b]])), float(w), length,
                              layout.thickness_m, vid[a], vid[b], beam))
        edges.append(Edge(i, vid[a], vid[b], length, i))

    vertices = tuple(
        Vertex(vid[n], float(nodes[n][0]), float(nodes[n][1]),
               "junction" if is_junction[n] else "end")
        for n in order
    )
    tiles = [j.polygon for j in junctions] + [m.polygon for m in members]
    steel = shapely.unary_union(tiles, grid_size=_GRID_M)
    if abs(steel.area - sum(t.area for t in tiles)) > 1e-6 * steel.area:
        overlapping = [m.id for m in members
                       if any(m.polygon.intersection(t).area > 1e-9 for t in tiles
                              if t is not m.polygon)]
        raise StructureGeometryError(f"{name}: members {overlapping} overlap other steel",
                                     overlapping)
    shapely.prepare(steel)

    if view_pose is not None:
        view = np.array(view_pose, dtype=np.float64).reshape(3)
    elif layout.view_region is None:
        required = _required_points(members, junctions, vid, is_junction, order)
        view = find_view_pose(steel, required_xy=required)
    else:
        view = find_view_pose(steel, region=layout.view_region)
    return SteelStructure(
        name=name,
        seed=seed,
        members=tuple(members),
        junctions=tuple(junctions),
        graph=StructureGraph(vertices, tuple(edges)),
        steel=steel,
        view_pose=_ro(np.asarray(view, dtype=np.float64)),
        top_z_m=0.0,
        thickness_m=layout.thickness_m,
    )


_END_SLACK_M = 0.1


def _required_points(members: Sequence[Member], junctions: Sequence[Junction],
                     vid: Mapping[int, int], is_junction: Sequence[bool], order: Sequence[int]
                     ) -> NDArray[np.float64]:
    """Points a whole-structure view must contain: every junction and member corner, with free
    ends pulled in by 0.1 m (a bar counts as seen to within its last 0.1 m)."""
    end_vertices = {vid[n] for n in order if not is_junction[n]}
    pts = [shapely.get_coordinates(j.polygon) for j in junctions]
    for m in members:
        xy = shapely.get_coordinates(m.polygon)[:4]
        # Corners 0, 3 are at the u end, 1, 2 at the v end (see _rectangle).
        if m.v in end_vertices:
            xy[1:3] -= _END_SLACK_M * m.direction
        if m.u in end_vertices:
            xy[[0, 3]] += _END_SLACK_M * m.direction
        pts.append(xy)
    return np.vstack(pts)
