"""PIBC, the Point Inside Boundary Check: are both magnetic feet on steel?

A pose is *safe* when all eight foot corners (:meth:`RobotModel.footprint_corners`) lie on the
steel region: the union of the steel polygons shrunk by ``margin_m``. A corner exactly on the
region's boundary counts as on steel (closed-set semantics, shapely's ``intersects_xy``): a foot
edge flush with a flange edge still holds. Keep a positive margin when executing plans, so
tracking errors do not push a flush foot over the edge.

A motion through a sequence of poses is safe when every pose along it, linearly interpolated
in (x, y, yaw) so that consecutive samples are at most 1 cm and 2 degrees apart, is safe.
Yaw is taken as given (unwrapped): a step from 0 to 3*pi/2 turns through three quarters of a
turn, not a quarter the other way.

The region is prepared once (:func:`prepare_steel`): the geometry is shrunk and prepared for
shapely, and a raster of cells (1 cm by default) records for each cell whether it lies wholly
on steel, wholly off it, or meets the boundary. A corner in a whole cell is decided by one
array lookup; only corners in boundary cells go to the exact shapely test, so the answer is
exactly shapely's and costs a fraction of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from bridgenav.errors import InvalidInputError
from bridgenav.robot import RobotModel, as_poses

__all__ = [
    "SteelRegion",
    "all_safe",
    "as_steel_region",
    "densify_poses",
    "merged_steel",
    "motion_safe",
    "poses_safe",
    "prepare_steel",
]

_OFF, _ON, _EDGE = 0, 1, 2
_MAX_CELLS = 16_000_000
MAX_STEP_M = 0.01
MAX_STEP_RAD = math.radians(2.0)


@dataclass(frozen=True, slots=True, eq=False)
class SteelRegion:
    """The steel region, shrunk by ``margin_m`` and prepared for fast point queries.

    Attributes
    ----------
    geometry : shapely geometry (prepared), the shrunk region in ``map``.
    margin_m : how far the polygons were shrunk (metres).
    cell_m : raster cell size (metres).
    origin_xy : (2,) float64, lower-left corner of the raster in ``map``.
    cells : (ny, nx) int8, read-only; 0 off steel, 1 on steel, 2 meets the boundary.
    """

    geometry: shapely.Geometry
    margin_m: float
    cell_m: float
    origin_xy: NDArray[np.float64]
    cells: NDArray[np.int8]

    def points_on_steel(self, xy: ArrayLike) -> NDArray[np.bool_]:
        """(N, 2) points in ``map`` -> (N,) True where the point lies in the closed region.

        Exactly ``shapely.intersects_xy(geometry, x, y)``; O(N) lookups plus the exact test for
        the points that fall in boundary cells.
        """
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        ny, nx = self.cells.shape
        # the raster's outer ring of cells is off steel, so clipping sends far points there
        ix = np.clip((p[:, 0] - self.origin_xy[0]) * (1.0 / self.cell_m), 0, nx - 1).astype(np.intp)
        iy = np.clip((p[:, 1] - self.origin_xy[1]) * (1.0 / self.cell_m), 0, ny - 1).astype(np.intp)
        state = self.cells[iy, ix]
        out = state == _ON
        edge = np.flatnonzero(state == _EDGE)
        if edge.size:
            out[edge] = shapely.intersects_xy(self.geometry, p[edge, 0], p[edge, 1])
        return out


def all_safe(
    region: SteelRegion,
    corner_offsets: NDArray[np.float64],
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    yaw: NDArray[np.float64],
) -> bool:
    """True when every pose ``(x[i], y[i], yaw[i])`` has all its corners on steel.

    The planner's inner loop: the same answer as ``poses_safe(...).all()`` with the fewest
    numpy calls (no validation), stopping at the first corner in an off-steel cell.
    ``corner_offsets`` is :attr:`RobotModel.corner_offsets`, (8, 2).
    """
    c = np.cos(yaw)[:, None]
    s = np.sin(yaw)[:, None]
    ox, oy = corner_offsets[:, 0], corner_offsets[:, 1]
    xs = x[:, None] + c * ox - s * oy
    ys = y[:, None] + s * ox + c * oy
    ny, nx = region.cells.shape
    inv = 1.0 / region.cell_m
    # truncation towards zero maps (-1, 0) to cell 0, which lies in the off-steel border
    ix = ((xs - region.origin_xy[0]) * inv).astype(np.intp)
    iy = ((ys - region.origin_xy[1]) * inv).astype(np.intp)
    np.minimum(np.maximum(ix, 0, out=ix), nx - 1, out=ix)
    np.minimum(np.maximum(iy, 0, out=iy), ny - 1, out=iy)
    state = region.cells[iy, ix]
    if (state == _OFF).any():
        return False
    edge = state == _EDGE
    if edge.any():
        return bool(shapely.intersects_xy(region.geometry, xs[edge], ys[edge]).all())
    return True


def prepare_steel(
    steel: shapely.Geometry, *, margin_m: float = 0.0, cell_m: float = 0.01
) -> SteelRegion:
    """Shrink the steel polygons by ``margin_m`` and prepare them for :func:`poses_safe`.

    Parameters
    ----------
    steel : shapely Polygon or MultiPolygon (or a GeometryCollection of polygons)
        The steel in ``map`` (metres); overlapping pieces are merged.
    margin_m : float, >= 0
        Safety margin: the region keeps only points at least this far inside the steel
        (mitred offset, which is slightly conservative at re-entrant corners).
    cell_m : float, > 0
        Raster cell size; enlarged automatically to keep the raster under 16 M cells.

    Returns
    -------
    SteelRegion

    Raises
    ------
    InvalidInputError
        When ``steel`` is not a polygonal shapely geometry, is empty (before or after
        shrinking), or a parameter is out of range.

    Notes
    -----
    Boundary cells are found by walking the boundary at half a cell and marking each visited
    cell with its eight neighbours; every other cell lies wholly on one side, which one is the
    answer at its centre, found for every row at once by an even-odd scanline fill through the
    cell centres. O(P / cell + C log C + cells) with P the boundary length and C the rings'
    crossings of the rows of cell centres.

    Examples
    --------
    >>> region = prepare_steel(shapely.box(0.0, 0.0, 2.0, 0.6), margin_m=0.01)
    >>> region.points_on_steel([[1.0, 0.3], [1.0, 0.005], [1.0, 0.01]]).tolist()
    [True, False, True]
    """
    if not isinstance(steel, shapely.Geometry):
        raise InvalidInputError(f"steel must be a shapely geometry, got {type(steel).__name__}")
    if not (math.isfinite(margin_m) and margin_m >= 0):
        raise InvalidInputError(f"margin_m = {margin_m!r}; expected a finite value >= 0")
    if not (math.isfinite(cell_m) and cell_m > 0):
        raise InvalidInputError(f"cell_m = {cell_m!r}; expected a finite value > 0")
    region = merged_steel(steel)
    if margin_m > 0:
        region = shapely.buffer(region, -margin_m, join_style="mitre")
    if region.is_empty or region.area <= 0:
        raise InvalidInputError(
            f"the steel region is empty (after shrinking by margin_m = {margin_m} m)"
        )
    shapely.prepare(region)
    minx, miny, maxx, maxy = region.bounds
    extent = max(maxx - minx, maxy - miny)
    while ((maxx - minx) / cell_m + 5) * ((maxy - miny) / cell_m + 5) > _MAX_CELLS:
        cell_m = extent / math.sqrt(_MAX_CELLS) * 1.01
    # two cells of padding: the outer ring stays off steel even after boundary dilation
    origin = np.array([minx - 2 * cell_m, miny - 2 * cell_m])
    nx = math.ceil((maxx - origin[0]) / cell_m) + 3
    ny = math.ceil((maxy - origin[1]) / cell_m) + 3
    cells = _fill_rows(region, origin, cell_m, nx, ny)
    cells[_boundary_cells(region, origin, cell_m, nx, ny)] = _EDGE
    cells.flags.writeable = False
    origin.flags.writeable = False
    return SteelRegion(region, float(margin_m), float(cell_m), origin, cells)


def merged_steel(steel: shapely.Geometry) -> shapely.Geometry:
    """The steel polygons (a Polygon, MultiPolygon or collection of them, possibly invalid or
    overlapping) as one valid geometry: made valid, then merged. O(V log V).

    Raises
    ------
    InvalidInputError
        ``steel`` holds a part that is not polygonal.
    """
    parts = shapely.get_parts(steel)
    polys = [g for g in parts if g.geom_type in ("Polygon", "MultiPolygon")]
    if len(polys) != len(parts):
        raise InvalidInputError(f"steel must be polygonal, got {steel.geom_type}")
    return shapely.union_all(shapely.make_valid(np.asarray(polys, dtype=object)))


def _fill_rows(
    region: shapely.Geometry, origin: NDArray[np.float64], cell_m: float, nx: int, ny: int
) -> NDArray[np.int8]:
    """Mark cells whose centre is on steel: an even-odd scanline fill through the centres of
    each row of cells, from the rings' edges alone (no geometric operation per row)."""
    rings = shapely.get_rings(shapely.get_parts(region))
    xy, ring = shapely.get_coordinates(rings, return_index=True)
    same = ring[1:] == ring[:-1]
    p0, p1 = xy[:-1][same], xy[1:][same]
    # an edge crosses the rows whose centre lies in [y_low, y_high): a vertex shared by two
    # edges is counted once, and a horizontal edge crosses no row
    j0 = np.ceil((np.minimum(p0[:, 1], p1[:, 1]) - origin[1]) / cell_m - 0.5).astype(np.intp)
    j1 = np.ceil((np.maximum(p0[:, 1], p1[:, 1]) - origin[1]) / cell_m - 0.5).astype(np.intp)
    n = j1 - j0
    crosses = n > 0
    p0, p1, j0, n = p0[crosses], p1[crosses], j0[crosses], n[crosses]
    edge = np.repeat(np.arange(n.size), n)
    row = j0[edge] + np.arange(edge.size) - np.repeat(np.cumsum(n) - n, n)
    a, b = p0[edge], p1[edge]
    yc = origin[1] + (row + 0.5) * cell_m
    x = a[:, 0] + (yc - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    # sorted along each row, the crossings pair up as (enter, leave): the region is closed
    order = np.lexsort((x, row))
    x, row = x[order].reshape(-1, 2), row[order][::2]
    i0 = np.clip(np.ceil((x[:, 0] - origin[0]) / cell_m - 0.5), 0, nx).astype(np.intp)
    i1 = np.clip(np.floor((x[:, 1] - origin[0]) / cell_m - 0.5) + 1, 0, nx).astype(np.intp)
    diff = np.zeros((ny, nx + 1), dtype=np.int32)
    np.add.at(diff, (row, i0), 1)
    np.add.at(diff, (row, i1), -1)
    return (np.cumsum(diff[:, :nx], axis=1) > 0).astype(np.int8)


def _boundary_cells(
    region: shapely.Geometry, origin: NDArray[np.float64], cell_m: float, nx: int, ny: int
) -> NDArray[np.bool_]:
    walk = shapely.get_coordinates(shapely.segmentize(region.boundary, cell_m / 2))
    ij = np.floor((walk - origin) / cell_m).astype(np.intp)
    mask = np.zeros((ny, nx), dtype=bool)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            mask[np.clip(ij[:, 1] + dy, 0, ny - 1), np.clip(ij[:, 0] + dx, 0, nx - 1)] = True
    return mask


def as_steel_region(
    steel: SteelRegion | shapely.Geometry, margin_m: float | None = None
) -> SteelRegion:
    """``steel`` as a :class:`SteelRegion`: a prepared region as it is, raw polygons
    prepared with :func:`prepare_steel` (shrunk by ``margin_m``, default 0).

    Raises
    ------
    InvalidInputError
        A prepared region whose margin is not ``margin_m`` (when given), or what
        :func:`prepare_steel` raises.
    """
    if isinstance(steel, SteelRegion):
        if margin_m is not None and not math.isclose(margin_m, steel.margin_m, abs_tol=1e-12):
            raise InvalidInputError(
                f"margin_m = {margin_m} differs from the prepared region's margin "
                f"{steel.margin_m}; prepare the region with the margin wanted"
            )
        return steel
    return prepare_steel(steel, margin_m=0.0 if margin_m is None else margin_m)


def poses_safe(
    steel: SteelRegion | shapely.Geometry,
    poses: ArrayLike,
    robot: RobotModel | None = None,
    *,
    margin_m: float | None = None,
) -> NDArray[np.bool_]:
    """Which poses have all eight foot corners on steel (PIBC).

    Parameters
    ----------
    steel : SteelRegion or shapely geometry
        A region from :func:`prepare_steel` (fast; reuse it), or raw steel polygons, which are
        prepared on every call.
    poses : (M, 3) array_like
        ``[x_m, y_m, yaw_rad]`` in ``map``.
    robot : RobotModel, optional
        Feet geometry (DESIGN.md defaults).
    margin_m : float, optional
        Shrink raw polygons by this much (default 0). With a prepared region it must be None or
        equal to the region's margin.

    Returns
    -------
    (M,) bool
        True where the pose is safe. A corner on the boundary counts as on steel.

    Raises
    ------
    InvalidInputError
        Bad poses, bad steel, or a margin that contradicts the prepared region.

    Notes
    -----
    One corner computation (M x 8) and one raster lookup per corner; O(M).

    Examples
    --------
    >>> bar = shapely.box(0.0, -0.25, 2.0, 0.25)
    >>> poses_safe(bar, [[1.0, 0.0, 0.0], [1.0, 0.0, np.pi / 2], [0.2, 0.0, 0.0]]).tolist()
    [True, False, False]
    """
    region = as_steel_region(steel, margin_m)
    robot = RobotModel() if robot is None else robot
    corners = robot.footprint_corners(poses)
    return region.points_on_steel(corners.reshape(-1, 2)).reshape(len(corners), 8).all(axis=1)


def densify_poses(
    poses: ArrayLike,
    *,
    max_step_m: float = MAX_STEP_M,
    max_step_rad: float = MAX_STEP_RAD,
) -> NDArray[np.float64]:
    """Linearly interpolate a pose sequence so consecutive samples are at most ``max_step_m``
    apart in (x, y) and ``max_step_rad`` in yaw (yaw taken as unwrapped).

    Returns the (K, 3) samples, including every input pose. Vectorised; O(K).

    Raises
    ------
    InvalidInputError
        Bad poses or non-positive steps.

    Examples
    --------
    >>> densify_poses([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0]]).shape
    (6, 3)
    """
    p = as_poses(poses)
    if not (max_step_m > 0 and max_step_rad > 0):
        raise InvalidInputError(
            f"max_step_m = {max_step_m}, max_step_rad = {max_step_rad}; expected both > 0"
        )
    if len(p) < 2:
        return p.copy()
    d = np.diff(p, axis=0)
    n = np.maximum(
        np.ceil(np.hypot(d[:, 0], d[:, 1]) / max_step_m), np.ceil(np.abs(d[:, 2]) / max_step_rad)
    ).astype(np.intp)
    n = np.maximum(n, 1)
    seg = np.repeat(np.arange(len(d)), n)
    start = np.repeat(np.cumsum(n) - n, n)
    frac = (np.arange(n.sum()) - start + 0.0) / n[seg]
    out = p[seg] + frac[:, None] * d[seg]
    return np.vstack([out, p[-1:]])


def motion_safe(
    steel: SteelRegion | shapely.Geometry,
    poses: ArrayLike,
    robot: RobotModel | None = None,
    *,
    margin_m: float | None = None,
    max_step_m: float = MAX_STEP_M,
    max_step_rad: float = MAX_STEP_RAD,
) -> bool:
    """True when every pose along the piecewise-linear motion through ``poses`` is safe.

    The motion is sampled by :func:`densify_poses` (<= 1 cm and <= 2 degrees by default) and
    every sample is checked by :func:`poses_safe`. Parameters and Raises as there.

    Examples
    --------
    >>> bar = shapely.box(0.0, -0.25, 2.0, 0.25)
    >>> motion_safe(bar, [[0.5, 0.0, 0.0], [1.5, 0.0, 0.0]])
    True
    >>> motion_safe(bar, [[1.0, 0.0, 0.0], [1.0, 0.0, np.pi / 2]])
    False
    """
    dense = densify_poses(poses, max_step_m=max_step_m, max_step_rad=max_step_rad)
    return bool(poses_safe(steel, dense, robot, margin_m=margin_m).all())
