"""Constructed 2-D inputs with known answers for the perception tests.

Each shape is a union of flange rectangles 0.5-0.7 m wide; points are sampled uniformly
inside it (seeded), so the number of bars and junctions is known exactly.
"""

from __future__ import annotations

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import Polygon


def rect(p0: tuple[float, float], p1: tuple[float, float], width_m: float) -> Polygon:
    """The flange rectangle of width ``width_m`` along the segment p0 -> p1."""
    a, b = np.asarray(p0, float), np.asarray(p1, float)
    d = (b - a) / np.hypot(*(b - a))
    n = np.array([-d[1], d[0]]) * width_m / 2
    return Polygon([a - n, b - n, b + n, a + n])


def _k() -> list[Polygon]:
    up, down = np.deg2rad(32.0), np.deg2rad(-28.0)
    return [
        rect((0.0, -1.3), (0.0, 1.3), 0.6),
        rect((0.0, 0.0), (1.5 * np.cos(up), 1.5 * np.sin(up)), 0.55),
        rect((0.0, 0.0), (1.5 * np.cos(down), 1.5 * np.sin(down)), 0.55),
    ]


#: name -> (rectangles, bar pieces, junctions)
SHAPES: dict[str, tuple[list[Polygon], int, int]] = {
    "bar": ([rect((0.0, 0.0), (2.0, 0.0), 0.6)], 1, 0),
    "vertical": ([rect((0.5, -1.0), (0.5, 1.0), 0.55)], 1, 0),
    "L": ([rect((-0.3, 0.0), (1.5, 0.0), 0.6), rect((0.0, -0.3), (0.0, 1.5), 0.6)], 2, 1),
    "T": ([rect((-1.3, 0.0), (1.3, 0.0), 0.6), rect((0.0, 0.0), (0.0, -1.4), 0.55)], 3, 1),
    "cross": ([rect((-1.3, 0.0), (1.3, 0.0), 0.6), rect((0.0, -1.3), (0.0, 1.3), 0.65)], 4, 1),
    "K": (_k(), 4, 1),
    "I": (
        [
            rect((-1.1, 1.2), (1.1, 1.2), 0.6),
            rect((-1.1, -1.2), (1.1, -1.2), 0.6),
            rect((0.0, -1.2), (0.0, 1.2), 0.55),
        ],
        5,
        2,
    ),
}


def steel(name: str, *, angle_deg: float = 0.0) -> shapely.Geometry:
    """The union of a shape's rectangles, rotated about the origin."""
    union = shapely.union_all(SHAPES[name][0])
    return shapely.affinity.rotate(union, angle_deg, origin=(0.0, 0.0))


def sample(
    name: str, *, angle_deg: float = 0.0, density_per_m2: float = 8000.0,
    sigma_m: float = 0.003, seed: int = 0,
) -> NDArray[np.float64]:
    """Points uniformly inside the shape (plus Gaussian noise), seeded."""
    rng = np.random.default_rng(seed)
    shape = steel(name, angle_deg=angle_deg)
    x0, y0, x1, y1 = shape.bounds
    n = int(density_per_m2 * (x1 - x0) * (y1 - y0))
    pts = rng.uniform([x0, y0], [x1, y1], size=(n, 2))
    pts = pts[shapely.contains_xy(shape, pts[:, 0], pts[:, 1])]
    return pts + rng.normal(0.0, sigma_m, pts.shape)
