"""Cluster boundaries: the non-convex boundary estimation (NCBE) of Bui & La, as polygons.

The published NCBE slices a cluster along x and y and keeps the two extreme points of each
slice; the result is an unordered point set that injects the origin whenever a slice is
empty, in O(n * slices) Python. This module keeps the idea (a boundary that follows concave
outlines) but returns what the rest of the pipeline needs: one ordered, valid shapely polygon
per cluster, in O(n) after the points are binned.

Method: the 2-D points are binned into an occupancy grid
(:func:`bridgenav.occupancy.rasterize`, cell ``cell_m``; row gaps and small holes closed), and
the outline is traced on the cell edges with marching squares
(:func:`bridgenav.occupancy.trace_mask`). A labelled grid gives one polygon per label
(:func:`cluster_polygons`); neighbouring labels share their border exactly, so the polygons
form a coverage (no gaps, no overlaps) and are simplified together
(:func:`shapely.coverage_simplify`) so that stays true.

All coordinates are metres in the plane of the steel (the frame of the input points).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from numpy.typing import ArrayLike
from shapely.geometry import Polygon

from bridgenav.errors import InvalidInputError, SegmentationError
from bridgenav.occupancy import OccupancyGrid, rasterize, trace_mask

__all__ = ["cluster_polygons", "ncbe"]

def _one_polygon(parts: Sequence[Polygon], label: object) -> Polygon:
    """The largest valid, counter-clockwise part of a cluster's outline."""
    valid: list[Polygon] = []
    for p in parts:
        if not p.is_valid:
            fixed = shapely.make_valid(p)
            valid.extend(g for g in shapely.get_parts(fixed) if isinstance(g, Polygon))
        else:
            valid.append(p)
    valid = [p for p in valid if p.area > 0]
    if not valid:
        raise SegmentationError(f"cluster {label} has no area after tracing its outline")
    best = max(valid, key=lambda p: p.area)
    return shapely.orient_polygons(best)


def ncbe(
    points_xy: ArrayLike,
    *,
    cell_m: float = 0.02,
    close_radius_cells: int = 2,
    simplify_m: float = 0.01,
) -> Polygon:
    """The boundary polygon of one cluster of 2-D points (NCBE, Bui & La).

    Parameters
    ----------
    points_xy : (N, 2) array_like
        The cluster's points in the steel plane, metres.
    cell_m : float
        Occupancy-grid cell, metres.
    close_radius_cells : int
        Closing radius in cells (bridges sampling gaps).
    simplify_m : float
        Douglas–Peucker tolerance for the traced outline, metres (0 keeps every vertex).

    Returns
    -------
    shapely.Polygon
        Valid, exterior counter-clockwise; the largest connected part of the cluster. Only
        points on cell edges near the data: never the origin or any point away from the
        cluster.

    Raises
    ------
    InvalidInputError
        Bad points (see :func:`bridgenav.occupancy.rasterize`).
    SegmentationError
        The traced outline has no area (no island is dropped here: every point counts).

    Notes
    -----
    O(N + cells): rasterise, close, trace with marching squares on the cell edges, simplify.
    The outline overshoots the true edge by about half a cell on average.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> pts = rng.uniform([0.0, 0.0], [2.0, 0.5], size=(20_000, 2))
    >>> poly = ncbe(pts)
    >>> poly.is_valid, round(poly.area, 1)
    (True, 1.0)
    """
    grid = rasterize(points_xy, cell_m=cell_m, close_radius_cells=close_radius_cells,
                     min_island_m2=0.0)
    parts = trace_mask(grid.occupied, grid.origin_xy, grid.cell_m)
    poly = _one_polygon(parts, "of the points")
    if simplify_m > 0:
        poly = _one_polygon([poly.simplify(simplify_m, preserve_topology=True)], "of the points")
    return poly


def cluster_polygons(
    grid: OccupancyGrid,
    cell_labels: ArrayLike,
    n_clusters: int,
    *,
    simplify_m: float = 0.01,
) -> tuple[Polygon, ...]:
    """One polygon per label of a labelled occupancy grid, as a coverage.

    Parameters
    ----------
    grid : OccupancyGrid
        The grid the labels live on.
    cell_labels : (ny, nx) array_like of int
        Cluster id per cell, ``-1`` for no cluster.
    n_clusters : int
        Labels are ``0 .. n_clusters - 1``; every one must own at least one cell.
    simplify_m : float
        Tolerance of :func:`shapely.coverage_simplify`, metres (0 keeps every vertex).

    Returns
    -------
    tuple of shapely.Polygon
        Valid, counter-clockwise, in label order. Neighbouring polygons share their border
        (no gaps, no overlaps beyond floating-point noise).

    Raises
    ------
    InvalidInputError
        Labels of the wrong shape.
    SegmentationError
        A label owns no cell.

    Notes
    -----
    O(cells) per label (on the label's bounding box) plus the coverage simplification.
    """
    labels = np.asarray(cell_labels)
    if labels.shape != grid.shape:
        raise InvalidInputError(f"cell_labels has shape {labels.shape}, expected {grid.shape}")
    polygons = [
        _one_polygon(trace_mask(labels == k, grid.origin_xy, grid.cell_m), k)
        for k in range(int(n_clusters))
    ]
    if simplify_m > 0 and polygons:
        simplified = shapely.coverage_simplify(np.array(polygons, dtype=object), simplify_m)
        polygons = [
            _one_polygon(list(shapely.get_parts(s)), k) if not s.is_empty else p
            for k, (p, s) in enumerate(zip(polygons, simplified, strict=True))
        ]
    return tuple(polygons)

