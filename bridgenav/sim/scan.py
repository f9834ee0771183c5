"""Sparse scans of a simulated structure: what a LiDAR or a photogrammetry cloud gives.

The depth camera (:mod:`bridgenav.sim.camera`) sees 10^4-10^5 points per square metre of a
plate below it. Real scans of bridges are often far sparser and have holes (occlusions,
dark or wet paint, the scanner's shadow), and they see the webs below the flanges too.
:func:`surface_scan` samples a structure that way, seeded, in ``map`` (z up, the steel top
at ``structure.top_z_m``): the benchmark's density sweep and the real-data regression tests
use it where no real cloud may be redistributed.
"""

from __future__ import annotations

import numpy as np
import shapely
from numpy.typing import NDArray

from bridgenav.errors import InvalidInputError
from bridgenav.sim.structures import SteelStructure

__all__ = ["surface_scan"]


def surface_scan(
    structure: SteelStructure,
    *,
    spacing_m: float,
    hole_fraction: float = 0.0,
    web_height_m: float = 0.0,
    noise_m: float = 0.003,
    seed: int = 0,
) -> NDArray[np.float32]:
    """Points on a structure's steel top (and webs) at a given spacing, with holes.

    Parameters
    ----------
    structure : SteelStructure
    spacing_m : float
        Mean distance between neighbouring points on the top surface: a jittered square
        grid of this pitch (each point moved uniformly by up to 0.3 pitch each way), so the
        density is ``spacing_m ** -2`` per square metre.
    hole_fraction : float
        Share of the top surface left without points, in round holes 0.02-0.06 m in radius
        placed uniformly on the steel (occlusions, dropouts).
    web_height_m : float
        Each member's web: a vertical plate under its centreline, this tall, sampled at the
        same pitch (0: no webs).
    noise_m : float
        Standard deviation of the Gaussian range noise, applied along z on the top and
        across the web on the webs.
    seed : int

    Returns
    -------
    (N, 3) float32
        Metres in ``map``.

    Raises
    ------
    InvalidInputError
        A non-positive spacing, a hole fraction outside [0, 0.9], a negative web height or
        noise, or a spacing so fine that it would give more than 5 million points.

    Notes
    -----
    O(N) for N points (one vectorised point-in-polygon test); the holes are drawn one by one
    until their union covers the requested share, O(holes) shapely unions.

    Examples
    --------
    >>> from bridgenav.sim.structures import make_structure
    >>> pts = surface_scan(make_structure("T"), spacing_m=0.05, seed=1)
    >>> pts.shape[1], 300 < len(pts) / make_structure("T").steel.area < 500
    (3, True)
    """
    if not (np.isfinite(spacing_m) and spacing_m > 0):
        raise InvalidInputError(f"spacing_m must be > 0, got {spacing_m!r}")
    if not 0.0 <= hole_fraction <= 0.9:
        raise InvalidInputError(f"hole_fraction must lie in [0, 0.9], got {hole_fraction!r}")
    for name, value in (("web_height_m", web_height_m), ("noise_m", noise_m)):
        if not (np.isfinite(value) and value >= 0):
            raise InvalidInputError(f"{name} must be >= 0, got {value!r}")
    rng = np.random.default_rng(seed)
    steel = structure.steel
    x0, y0, x1, y1 = steel.bounds
    n = (x1 - x0) * (y1 - y0) / spacing_m**2
    if n > 5e6:
        raise InvalidInputError(f"a {spacing_m} m spacing gives {n:.0f} points: too many")
    gx, gy = np.meshgrid(np.arange(x0, x1, spacing_m), np.arange(y0, y1, spacing_m))
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    xy += rng.uniform(-0.3 * spacing_m, 0.3 * spacing_m, xy.shape)
    keep = shapely.contains_xy(steel, xy[:, 0], xy[:, 1])
    if hole_fraction > 0:
        keep &= ~shapely.contains_xy(_holes(steel, hole_fraction, rng), xy[:, 0], xy[:, 1])
    xy = xy[keep]
    top = np.column_stack([xy, structure.top_z_m + rng.normal(0.0, noise_m, len(xy))])
    parts = [top]
    if web_height_m > 0:
        for m in structure.members:
            a, b = m.centreline
            along = np.arange(0.0, float(np.hypot(*(b - a))), spacing_m)
            down = np.arange(structure.thickness_m, web_height_m, spacing_m)
            t, z = (v.ravel() for v in np.meshgrid(along, down))
            d = (b - a) / np.hypot(*(b - a))
            n_xy = np.array([-d[1], d[0]])
            w = a + t[:, None] * d + rng.normal(0.0, noise_m, len(t))[:, None] * n_xy
            parts.append(np.column_stack([w, structure.top_z_m - z]))
    return np.vstack(parts).astype(np.float32)


def _holes(steel: shapely.Geometry, fraction: float, rng: np.random.Generator) -> shapely.Geometry:
    """Round holes on the steel until their union covers ``fraction`` of its area: drawn in
    batches (each as many as would cover the rest without overlap), one union per batch."""
    x0, y0, x1, y1 = steel.bounds
    target = fraction * steel.area
    union = shapely.Polygon()
    while union.area < target:
        n = max(1, int(np.ceil((target - union.area) / (np.pi * 0.04**2))))
        c = rng.uniform([x0, y0], [x1, y1], size=(4 * n, 2))
        c = c[shapely.contains_xy(steel, c[:, 0], c[:, 1])][:n]
        discs = shapely.buffer(shapely.points(c), rng.uniform(0.02, 0.06, len(c)))
        union = shapely.union_all([union, *discs]).intersection(steel)
    return union
