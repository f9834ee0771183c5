"""The occupancy grid of the steel plane: points binned into cells and cleaned into a mask.

Segmentation and the boundaries both work on it. :func:`rasterize` bins 2-D points into
cells of ``cell_m``, closes row gaps and small holes morphologically and drops small
islands; :func:`trace` outlines its cells at the half level of the indicator with marching
squares (contourpy), on the cell edges. :func:`check_xy` is the one validation of (N, 2)
point arrays that every grid consumer shares.

All coordinates are metres in the plane of the steel (the frame of the input points).
"""

from __future__ import annotations

from dataclasses import dataclass

import contourpy
import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage
from shapely.geometry import Polygon

from bridgenav.errors import InvalidInputError

__all__ = ["OccupancyGrid", "check_view", "check_xy", "rasterize", "trace", "trace_mask"]

_PAD = 2  # empty cells around the occupied ones, so every traced outline is closed


@dataclass(frozen=True, slots=True)
class OccupancyGrid:
    """A 2-D occupancy grid over points in the steel plane.

    Attributes
    ----------
    origin_xy : (2,) float64
        Metres: the lower-left corner of cell (0, 0).
    cell_m : float
        Cell edge length, metres.
    counts : (ny, nx) int32
        Points per cell (row = y, column = x).
    occupied : (ny, nx) bool
        The steel: cells with points, after closing gaps and small holes and dropping islands.
    point_cell : (N,) int64
        Flat index (``row * nx + col``) of each input point's cell.
    """

    origin_xy: NDArray[np.float64]
    cell_m: float
    counts: NDArray[np.int32]
    occupied: NDArray[np.bool_]
    point_cell: NDArray[np.int64]

    def __post_init__(self) -> None:
        for name in ("origin_xy", "counts", "occupied", "point_cell"):
            getattr(self, name).flags.writeable = False

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.counts.shape[0]), int(self.counts.shape[1]))

    @property
    def occupied_index(self) -> NDArray[np.int64]:
        """Flat indices of the occupied cells, ascending."""
        return np.flatnonzero(self.occupied.ravel())

    def cell_centres(self, flat_index: ArrayLike) -> NDArray[np.float64]:
        """(K, 2) centres (metres) of the cells with these flat indices."""
        idx = np.asarray(flat_index, dtype=np.int64)
        row, col = np.divmod(idx, self.counts.shape[1])
        return self.origin_xy + (np.stack([col, row], axis=1) + 0.5) * self.cell_m

    @property
    def area_m2(self) -> float:
        return float(self.occupied.sum()) * self.cell_m**2

    def cells_in(self, geometry: shapely.Geometry) -> NDArray[np.bool_]:
        """(ny, nx) bool: cells whose centre lies in ``geometry`` (boundary included), e.g.
        the camera's view polygon in the grid's frame. One vectorised shapely call, O(cells)."""
        ny, nx = self.shape
        xs = self.origin_xy[0] + (np.arange(nx) + 0.5) * self.cell_m
        ys = self.origin_xy[1] + (np.arange(ny) + 0.5) * self.cell_m
        gx, gy = np.meshgrid(xs, ys)
        return shapely.intersects_xy(geometry, gx, gy)

    def to_grid(self, flat_index: ArrayLike, values: ArrayLike) -> NDArray[np.int64]:
        """(ny, nx) int64: ``values`` at the cells ``flat_index``, ``-1`` elsewhere."""
        out = np.full(self.counts.size, -1, dtype=np.int64)
        out[np.asarray(flat_index, dtype=np.int64)] = values
        return out.reshape(self.shape)


def _disk(radius_cells: int) -> NDArray[np.bool_]:
    r = int(radius_cells)
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return (xx * xx + yy * yy) <= r * r + r  # a rounded square: fills diagonal gaps too


def check_xy(points_xy: ArrayLike) -> NDArray[np.float64]:
    """Validate (N, 2) points (metres): a float64 copy; :class:`InvalidInputError` when
    they are not (N, 2) numbers, empty, or hold NaN/Inf."""
    try:
        xy = np.asarray(points_xy, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InvalidInputError(f"points must be an (N, 2) numeric array: {err}") from None
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise InvalidInputError(f"points must have shape (N, 2), got {xy.shape}")
    if xy.shape[0] == 0:
        raise InvalidInputError("points is empty; expected at least one (x, y) point")
    if not np.isfinite(xy).all():
        raise InvalidInputError("points hold NaN or Inf; remove them before segmenting")
    return xy


def check_view(view: object) -> shapely.Geometry:
    """Validate a view (or known-area) polygon: a non-empty shapely Polygon or MultiPolygon,
    made valid when it is not (a self-touching ring); :class:`InvalidInputError` otherwise."""
    if not isinstance(view, shapely.Polygon | shapely.MultiPolygon):
        raise InvalidInputError(
            f"view must be a shapely Polygon or MultiPolygon, got {type(view).__name__}"
        )
    if view.is_empty or view.area <= 0:
        raise InvalidInputError("view is empty: a frame that sees nothing has no structure")
    return view if view.is_valid else shapely.make_valid(view)


def rasterize(
    points_xy: ArrayLike,
    *,
    cell_m: float = 0.02,
    close_radius_cells: int = 2,
    max_hole_m2: float = 0.1,
    min_island_m2: float = 0.02,
) -> OccupancyGrid:
    """Bin 2-D points into an occupancy grid and clean it into a steel mask.

    Parameters
    ----------
    points_xy : (N, 2) array_like
        Points in the steel plane, metres.
    cell_m : float
        Cell edge, metres (1.5–3 cm suits 0.5–0.7 m flanges).
    close_radius_cells : int
        Radius of the morphological closing, in cells. It bridges the row gaps of a depth
        camera's far field (rows ~4 cm apart at 3 m on the ground) and dropouts.
    max_hole_m2 : float
        Enclosed empty regions up to this area are filled (dropouts); larger ones are kept
        (the space between truss members).
    min_island_m2 : float
        Connected occupied regions smaller than this are dropped (stray points).

    Returns
    -------
    OccupancyGrid

    Raises
    ------
    InvalidInputError
        Points not (N, 2), empty, non-finite; a non-positive cell.

    Notes
    -----
    O(N + cells): a ``bincount``, one binary closing and two connected-component labellings.
    """
    xy = check_xy(points_xy)
    if not (np.isfinite(cell_m) and cell_m > 0):
        raise InvalidInputError(f"cell_m must be > 0, got {cell_m!r}")
    pad = _PAD + int(close_radius_cells)
    origin = xy.min(axis=0) - pad * cell_m
    ij = np.floor((xy - origin) / cell_m).astype(np.int64)
    nx = int(ij[:, 0].max()) + pad + 1
    ny = int(ij[:, 1].max()) + pad + 1
    if nx * ny > 50_000_000:
        raise InvalidInputError(
            f"points span {nx * cell_m:.1f} x {ny * cell_m:.1f} m: too large for a "
            f"{cell_m} m grid; crop the cloud first"
        )
    flat = ij[:, 1] * nx + ij[:, 0]
    counts = np.bincount(flat, minlength=nx * ny).reshape(ny, nx).astype(np.int32)
    occ = counts > 0
    if close_radius_cells > 0:
        occ = ndimage.binary_closing(occ, structure=_disk(close_radius_cells))
    cell_area = cell_m * cell_m
    # Fill small enclosed holes only: the background connected to the border stays empty.
    holes, n_holes = ndimage.label(~occ)
    if n_holes > 1:
        sizes = np.bincount(holes.ravel())
        outside = np.unique(np.concatenate([holes[0], holes[-1], holes[:, 0], holes[:, -1]]))
        small = sizes * cell_area <= max_hole_m2
        small[0] = False
        small[outside] = False
        occ = occ | small[holes]
    islands, n_islands = ndimage.label(occ, structure=np.ones((3, 3), dtype=bool))
    if n_islands > 0:
        sizes = np.bincount(islands.ravel())
        keep = sizes * cell_area >= min_island_m2
        keep[0] = False
        occ = keep[islands]
    return OccupancyGrid(
        origin_xy=origin, cell_m=float(cell_m), counts=counts, occupied=occ, point_cell=flat
    )


def trace_mask(
    mask: NDArray[np.bool_], origin_xy: NDArray[np.float64], cell_m: float
) -> list[Polygon]:
    """Polygons (with holes) of a boolean grid with this origin and cell, traced on the cell
    edges (marching squares; not oriented). O(cells of the mask's bounding box)."""
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        return []
    r0, r1 = rows.min() - 1, rows.max() + 2
    c0, c1 = cols.min() - 1, cols.max() + 2
    sub = np.zeros((r1 - r0, c1 - c0), dtype=np.float64)
    sub[rows - r0, cols - c0] = 1.0
    xs = origin_xy[0] + (np.arange(c0, c1) + 0.5) * cell_m
    ys = origin_xy[1] + (np.arange(r0, r1) + 0.5) * cell_m
    gen = contourpy.contour_generator(x=xs, y=ys, z=sub, fill_type="OuterOffset")
    points, offsets = gen.filled(0.5, 2.0)
    polygons = []
    for pts, off in zip(points, offsets, strict=True):
        rings = [pts[off[k] : off[k + 1]] for k in range(len(off) - 1)]
        polygons.append(Polygon(rings[0], rings[1:]))
    return polygons


def trace(grid: OccupancyGrid, mask: ArrayLike | None = None) -> list[Polygon]:
    """The outline of a grid's steel (or of ``mask``) as polygons on the cell edges.

    Parameters
    ----------
    grid : OccupancyGrid
    mask : (ny, nx) array_like of bool, optional
        Cells to outline; defaults to ``grid.occupied``.

    Returns
    -------
    list of shapely.Polygon
        One per 8-connected region (marching squares joins diagonal neighbours), with holes;
        exterior counter-clockwise, holes clockwise.

    Notes
    -----
    O(cells of the mask's bounding box), marching squares (contourpy).
    """
    m = grid.occupied if mask is None else np.asarray(mask, dtype=bool)
    if m.shape != grid.shape:
        raise InvalidInputError(f"mask has shape {m.shape}, expected {grid.shape}")
    return [shapely.orient_polygons(p) for p in trace_mask(m, grid.origin_xy, grid.cell_m)]
