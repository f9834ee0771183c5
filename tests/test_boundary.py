"""NCBE (bridgenav.boundary): ordered valid polygons, IoU with the true shape, coverages."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from perception_cases import rect, sample, steel

from bridgenav.boundary import cluster_polygons, ncbe
from bridgenav.errors import InvalidInputError, SegmentationError
from bridgenav.occupancy import rasterize, trace


def iou(a: shapely.Geometry, b: shapely.Geometry) -> float:
    return a.intersection(b).area / a.union(b).area


def uniform(poly: shapely.Geometry, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = poly.bounds
    pts = rng.uniform([x0, y0], [x1, y1], size=(n, 2))
    return pts[shapely.contains_xy(poly, pts[:, 0], pts[:, 1])]


class TestNcbe:
    @pytest.mark.parametrize("angle_deg", [0.0, 23.0, 90.0])
    def test_rectangle_far_from_the_origin(self, angle_deg: float) -> None:
        true = shapely.affinity.rotate(rect((5.0, 3.0), (7.0, 3.0), 0.6), angle_deg)
        poly = ncbe(uniform(true, 40_000))
        assert poly.is_valid and isinstance(poly, shapely.Polygon)
        assert poly.exterior.is_ccw
        assert iou(poly, true) > 0.9
        # No spurious vertex: every vertex lies within two cells of the true outline, so
        # the origin is never injected.
        corners = shapely.points(np.asarray(poly.exterior.coords))
        assert shapely.distance(true.exterior, corners).max() < 0.04
        assert poly.distance(shapely.Point(0.0, 0.0)) > 5.0

    @pytest.mark.parametrize("name", ["L", "T", "K", "I"])
    def test_concave_shapes(self, name: str) -> None:
        true = steel(name)
        poly = ncbe(sample(name, density_per_m2=20_000))
        assert poly.is_valid
        assert iou(poly, true) > 0.92
        assert poly.area < 0.9 * poly.convex_hull.area  # it follows the concave outline

    def test_ordered_ring(self) -> None:
        true = shapely.box(0.0, 0.0, 2.0, 0.5)
        poly = ncbe(uniform(true, 20_000))
        ring = np.asarray(poly.exterior.coords)
        assert np.allclose(ring[0], ring[-1])
        # Consecutive vertices follow the outline, no jumps across: the midpoint of every
        # step lies on the true outline (within two cells), never inside the box.
        mids = shapely.points(0.5 * (ring[1:] + ring[:-1]))
        assert shapely.distance(true.exterior, mids).max() < 0.04

    def test_too_few_points(self) -> None:
        with pytest.raises(InvalidInputError, match="empty"):
            ncbe(np.zeros((0, 2)))


class TestRasterize:
    def test_small_hole_filled_large_hole_kept(self) -> None:
        plate = shapely.box(0.0, 0.0, 2.0, 2.0)
        holes = shapely.box(0.3, 0.3, 0.36, 0.36).union(shapely.box(1.0, 1.0, 1.6, 1.6))
        pts = uniform(plate.difference(holes), 60_000)
        (poly,) = trace(rasterize(pts))
        assert len(poly.interiors) == 1
        assert shapely.Polygon(poly.interiors[0]).area == pytest.approx(0.36, rel=0.15)

    def test_stray_islands_dropped(self) -> None:
        pts = np.vstack([uniform(shapely.box(0.0, 0.0, 1.0, 0.5), 10_000), [[3.0, 3.0]]])
        grid = rasterize(pts)
        assert len(trace(grid)) == 1
        assert not grid.occupied.ravel()[grid.point_cell[-1]]

    def test_bad_cell(self) -> None:
        with pytest.raises(InvalidInputError, match="cell_m"):
            rasterize(np.zeros((3, 2)), cell_m=0.0)


class TestClusterPolygons:
    def test_coverage_without_gaps_or_overlaps(self) -> None:
        pts = uniform(shapely.box(0.0, 0.0, 3.0, 0.6), 30_000)
        grid = rasterize(pts)
        centres = grid.cell_centres(np.arange(grid.shape[0] * grid.shape[1]))
        labels = np.where(centres[:, 0] < 1.0, 0, np.where(centres[:, 0] < 2.0, 1, 2))
        labels = np.where(grid.occupied.ravel(), labels, -1).reshape(grid.shape)
        polys = cluster_polygons(grid, labels, 3)
        assert all(p.is_valid and p.exterior.is_ccw for p in polys)
        for i in range(3):
            for j in range(i + 1, 3):
                assert polys[i].intersection(polys[j]).area < 1e-6
        union = shapely.union_all(polys)
        assert union.area == pytest.approx(shapely.union_all(trace(grid)).area, rel=1e-3)
        assert polys[0].intersection(polys[1]).length == pytest.approx(0.6, abs=0.05)

    def test_label_without_cells(self) -> None:
        grid = rasterize(uniform(shapely.box(0.0, 0.0, 1.0, 0.5), 5_000))
        labels = np.where(grid.occupied, 0, -1)
        with pytest.raises(SegmentationError, match="cluster 1"):
            cluster_polygons(grid, labels, 2)

    def test_wrong_label_shape(self) -> None:
        grid = rasterize(uniform(shapely.box(0.0, 0.0, 1.0, 0.5), 5_000))
        with pytest.raises(InvalidInputError, match="shape"):
            cluster_polygons(grid, np.zeros((2, 2), dtype=int), 1)
