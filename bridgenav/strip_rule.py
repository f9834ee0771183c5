"""The geometric segmentation rule: bars as strips between facing parallel outline edges.

The paper's rule (:mod:`bridgenav.segmentation`, ``selection="paper"``) fails because it
scores a count, not a shape: on the I-shape no count in range makes the two cross areas win,
and GMM boundaries never follow a flange cut. This rule models the structure instead: a bar
is a straight strip of constant width, a junction is where strips overlap, and the count
follows. :func:`segment_strips` runs four steps on an occupancy grid, each a function here:

1. The steel outline (marching squares on the grid) is split into straight sides (split
   and merge: Douglas-Peucker, then neighbouring runs merged while one least-squares line
   fits them within a cell); collinear sides form edge lines.
2. Two edge lines facing each other, antiparallel, ``min_width_m`` to ``max_width_m``
   apart, bound a candidate strip; it is kept along the runs of axis bins at least 60 %
   full that both lines run along for ``min_piece_length_m`` (so a strip continues
   through a crossing bar, not past its own end). Duplicates (a strip mostly inside a
   better supported one of nearly its direction, :data:`_DUPLICATE_DEG`) are dropped; steel
   still unexplained (a web too short for its ragged sides to pair) gets a strip of its own.
3. Widths and offsets are refitted to the points (0.5/99.5 % offset quantiles); a bar that
   ends on a bar running through (a T's stem, a K's diagonals) ends at that bar's axis.
4. Cells inside two or more strips are junctions (connected components; tiny overlaps
   are dropped); each strip is cut square across at its junctions into bar pieces, and
   a piece shorter than ``min_piece_length_m`` (or made of steel outside every strip, an
   L's mitred corner) joins the junction it touches.

Step 1 is :func:`_outline_sides` and :func:`_edge_lines`; step 2 :func:`_find_strips` and
:func:`_unexplained_strips`; step 3 :func:`_fit_to_points` and :func:`_end_at_through_bars`;
step 4 :func:`_cut_at_junctions`. Everything is deterministic (no random draw). A junction is
a region inside two strips, so it touches at least two bars by construction; a bar piece is
the rest of one strip. Coordinates are metres in the plane of the steel; internally relative
to the centroid of the occupied cells (well conditioned), in the results the input frame.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage
from shapely.geometry import LinearRing

from bridgenav.errors import SegmentationError
from bridgenav.occupancy import OccupancyGrid, trace

__all__ = ["BarAxis", "ClusterKind", "StripParams", "StripPartition", "principal_axis",
           "segment_strips"]

ClusterKind = Literal["bar", "junction"]
_EIGHT = np.ones((3, 3), dtype=bool)
#: A strip mostly inside a better supported one is a duplicate when their directions differ by
#: less than this (degrees). The bitten sides of a free end seen from afar paired into a strip
#: 15.2 degrees off its bar's and 88 % inside it, whose overlap with the bar's then made the
#: whole end a junction (measured on the grid). Bars that really meet do so at 44 degrees or
#: more in every built-in structure (the K's two diagonals, each drawn 22-38 degrees off the
#: perpendicular), and a bar crossing another is mostly outside it; a user's layout whose bars
#: meet at less than this may lose the shorter bar to its junction (README, Known limits).
_DUPLICATE_DEG = 30.0


@dataclass(frozen=True, slots=True)
class BarAxis:
    """The axis of a bar in point + direction form: ``point_xy + t * direction_xy``.

    Attributes
    ----------
    point_xy : (2,) float64, metres.
    direction_xy : (2,) float64, unit vector (any orientation: vertical bars are fine).
    width_m : float
        Flange width estimate.
    t_range_m : (2,) float64
        The cluster's extent along the axis, metres from ``point_xy``.
    """

    point_xy: NDArray[np.float64]
    direction_xy: NDArray[np.float64]
    width_m: float
    t_range_m: NDArray[np.float64]

    def __post_init__(self) -> None:
        for name in ("point_xy", "direction_xy", "t_range_m"):
            arr = np.array(getattr(self, name), dtype=np.float64)
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)


@dataclass(frozen=True, slots=True)
class StripParams:
    """Options of the strip rule (metres); :class:`bridgenav.segmentation.SegmentationConfig`
    documents each."""

    cell_m: float
    min_width_m: float
    max_width_m: float
    min_piece_length_m: float


@dataclass(frozen=True, slots=True)
class StripPartition:
    """The result of :func:`segment_strips`.

    Attributes
    ----------
    cell_labels : (M,) int64
        Cluster id of each occupied cell, in the order of ``grid.occupied_index``.
    kinds : tuple of {"bar", "junction"}
        Per cluster: bars first, then junctions.
    axes : tuple of BarAxis or None
        Per cluster: a bar piece's axis (its strip's, with the piece's extent), None for a
        junction.
    edge_bias_m : float
        How far the grid's outline lies beyond the points' edges (half a cell plus noise).
    """

    cell_labels: NDArray[np.int64]
    kinds: tuple[ClusterKind, ...]
    axes: tuple[BarAxis | None, ...]
    edge_bias_m: float

    def __post_init__(self) -> None:
        self.cell_labels.flags.writeable = False


def principal_axis(centres: ArrayLike) -> tuple[BarAxis, float]:
    """The principal axis of a point set (metres) and its elongation sqrt(l1 / l2).

    The width is that of a uniform strip with the same variance across (sqrt(12 l2)). O(N).
    """
    centres = np.asarray(centres, dtype=np.float64)
    mean = centres.mean(axis=0)
    c = centres - mean
    vals, vecs = np.linalg.eigh(c.T @ c / max(len(c), 1))
    d = vecs[:, -1]
    t = c @ d
    width = float(np.sqrt(12.0 * max(vals[0], 0.0)))
    elong = float(np.sqrt(max(vals[1], 1e-12) / max(vals[0], 1e-12)))
    return BarAxis(mean, d, width, np.array([t.min(), t.max()])), elong


def segment_strips(
    grid: OccupancyGrid,
    points_xy: ArrayLike,
    *,
    flange_width_m: float,
    params: StripParams,
    in_view: ArrayLike | None = None,
) -> StripPartition:
    """Partition a grid's steel into bar pieces and junctions by the strip rule.

    Parameters
    ----------
    grid : OccupancyGrid
        The steel mask (:func:`bridgenav.occupancy.rasterize`).
    points_xy : (N, 2) array_like
        The points on the steel (metres, the grid's frame), for refitting the strips.
    flange_width_m : float
        The flange width estimate; junction overlaps under a quarter of its square are
        dropped.
    params : StripParams
    in_view : (ny, nx) array_like of bool, optional
        The grid cells inside the view (the camera's footprint, or the known part of a map);
        None: all of them. The view's edge is where the frame cut the steel: cells beyond
        it count as unknown (full) when a strip's run is measured, so a bar cut by the view
        runs to the view's edge, and steel on the edge that no strip explains (the tip of a
        bar cut obliquely) is no bar of its own but joins the strip it touches. An edge
        that cuts a bar lengthwise still bounds a (narrower) strip: that bar is seen.

    Returns
    -------
    StripPartition

    Raises
    ------
    SegmentationError
        No bar-shaped strip in the steel.

    Notes
    -----
    Steps 1-4 of the module docstring. Tracing and splitting the outline is O(cells),
    pairing its L edge lines O(L^2) (L is tens) and each candidate strip O(M) for the M
    occupied cells. Deterministic (no random draw).
    """
    flat = grid.occupied_index
    centres = grid.cell_centres(flat)
    origin = centres.mean(axis=0)
    local = centres - origin
    cfg = params
    view = _View.of(grid, origin, in_view)
    # Step 1. Corners round off a piece's straight sides, hence half a piece as the
    # shortest side.
    sides = _outline_sides(grid, origin, 0.75 * cfg.cell_m + 0.005, 0.5 * cfg.min_piece_length_m)
    lines = _edge_lines(sides, cfg.cell_m)
    # Step 2.
    strips = _find_strips(lines, local, view.unseen, cfg)
    if not strips:
        gaps = _facing_gaps(lines, cfg.cell_m)
        found = (f"the facing pairs found are {min(gaps):.3f}-{max(gaps):.3f} m apart"
                 if gaps else "no two facing parallel edges at all")
        raise SegmentationError(
            f"width test failed: no bar-shaped strip, no two facing parallel edges of the "
            f"steel's outline {cfg.min_width_m}-{cfg.max_width_m} m apart (--min-width, "
            f"--max-width); {found}"
        )
    strips += _unexplained_strips(grid, flat, local, sides, strips, view, cfg)
    # Step 3.
    pts = np.asarray(points_xy, dtype=np.float64)
    strips, edge_bias = _fit_to_points(strips, pts - origin, cfg.cell_m)
    strips = _end_at_through_bars(strips, cfg.min_piece_length_m)
    # Step 4.
    labels, kinds, axes = _cut_at_junctions(grid, flat, local, origin, strips,
                                            flange_width_m, cfg)
    return StripPartition(labels, tuple(kinds), tuple(axes), edge_bias)




@dataclass(frozen=True, slots=True)
class _Strip:
    point: NDArray[np.float64]  # a point on the axis (metres)
    direction: NDArray[np.float64]  # unit
    width: float
    t0: float
    t1: float
    # The bar's axis (point, unit direction) refitted to its points' edges (step 3), when it
    # was: finer than the strip's own line, which stays as found so that which cells lie in
    # the strip does not depend on the refit.
    axis: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None

    def offsets(self, xy: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(along, across) coordinates of points relative to the axis."""
        c = xy - self.point
        n = np.array([-self.direction[1], self.direction[0]])
        return c @ self.direction, c @ n


@dataclass(frozen=True, slots=True)
class _View:
    """What the strip rule needs of the view: which points lie on its edge, and the cells
    beyond it (unknown steel)."""

    grid: OccupancyGrid
    origin: NDArray[np.float64]
    near_edge: NDArray[np.bool_] | None  # (ny, nx): within ~2.5 cells of an unseen cell
    unseen: NDArray[np.float64]  # (K, 2) local centres of the cells out of view

    @classmethod
    def of(cls, grid: OccupancyGrid, origin: NDArray[np.float64],
           in_view: ArrayLike | None) -> _View:
        if in_view is None:
            return cls(grid, origin, None, np.empty((0, 2)))
        seen = np.asarray(in_view, dtype=bool)
        if seen.all():
            return cls(grid, origin, None, np.empty((0, 2)))
        # Cells within two and a half cells of an unseen one; the 3 x 3 minimum widens it by
        # one cell, so points on a cell's edge test the same from either side.
        dist = ndimage.minimum_filter(ndimage.distance_transform_edt(seen), size=3)
        unseen = grid.cell_centres(np.flatnonzero(~seen.ravel())) - origin
        return cls(grid, origin, dist <= 2.5, unseen)

    def on_edge(self, local_xy: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Which local points lie on the view's edge (all False without a view)."""
        if self.near_edge is None:
            return np.zeros(len(local_xy), dtype=bool)
        ij = np.floor((local_xy + self.origin - self.grid.origin_xy) / self.grid.cell_m)
        ny, nx = self.near_edge.shape
        col = np.clip(ij[:, 0].astype(np.int64), 0, nx - 1)
        row = np.clip(ij[:, 1].astype(np.int64), 0, ny - 1)
        return self.near_edge[row, col]


@dataclass(frozen=True, slots=True)
class _Side:
    """A straight piece of the steel's outline, fitted by least squares; steel on its left."""

    point: NDArray[np.float64]  # the fitted line's centre (metres)
    direction: NDArray[np.float64]  # unit, along the outline's travel (steel on the left)
    length: float


def _line_fit(run: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """Centre, unit direction (along the run's travel) and max |residual| of a PCA line."""
    centre = run.mean(axis=0)
    q = run - centre
    _, vecs = np.linalg.eigh(q.T @ q)
    d = vecs[:, -1] if vecs[:, -1] @ (run[-1] - run[0]) >= 0 else -vecs[:, -1]
    return centre, d, float(np.abs(q @ np.array([-d[1], d[0]])).max())


def _outline_sides(
    grid: OccupancyGrid, origin: NDArray[np.float64], tolerance_m: float, min_length_m: float
) -> list[_Side]:
    """The straight sides of the steel outline, by split and merge.

    Douglas–Peucker (half the tolerance) splits each traced ring into near-straight runs;
    neighbouring runs are merged while one line still fits all their points within the
    tolerance, so a long side broken by noise is whole again but a side that meets another
    at a few degrees (a flange edge running into the frame's edge) is not swallowed by it.
    Each side is the least-squares (PCA) line of its outline points.
    """
    sides: list[_Side] = []
    for poly in trace(grid):
        for ring in (poly.exterior, *poly.interiors):
            pts = np.asarray(ring.coords)[:-1] - origin
            m = pts.shape[0]
            if m < 4:
                continue
            keep = np.asarray(shapely.simplify(LinearRing(pts), 0.5 * tolerance_m).coords)[:-1]
            lookup = {(float(x), float(y)): i for i, (x, y) in enumerate(pts)}
            idx = sorted({lookup[k] for x, y in keep if (k := (float(x), float(y))) in lookup})
            if len(idx) < 2:
                continue
            # Start at the sharpest corner, so that no side wraps around the ring's start.
            v_prev = pts[idx] - pts[np.roll(idx, 1)]
            v_next = pts[np.roll(idx, -1)] - pts[idx]
            cos_turn = (v_prev * v_next).sum(axis=1) / (
                np.hypot(*v_prev.T) * np.hypot(*v_next.T) + 1e-12
            )
            first = int(np.argmin(cos_turn))
            idx = idx[first:] + [i + m for i in idx[:first]]
            runs = list(zip(idx, [*idx[1:], idx[0] + m], strict=True))
            k = 0
            while k < len(runs) - 1:
                a0, b1 = runs[k][0], runs[k + 1][1]
                if _line_fit(pts[np.arange(a0, b1 + 1) % m])[2] <= tolerance_m:
                    runs[k : k + 2] = [(a0, b1)]
                    k = max(k - 1, 0)
                else:
                    k += 1
            for a, b in runs:
                run = pts[np.arange(a, b + 1) % m]
                if np.hypot(*(run[-1] - run[0])) < min_length_m:
                    continue
                centre, d, _ = _line_fit(run)
                t = (run - centre) @ d
                sides.append(_Side(centre, d, float(t.max() - t.min())))
    return sides


@dataclass(frozen=True, slots=True)
class _EdgeLine:
    """Collinear sides of the outline (one flange edge broken by noise or a crossing bar)."""

    point: NDArray[np.float64]  # length-weighted centre of its sides
    direction: NDArray[np.float64]  # unit, steel on the left
    sides: tuple[_Side, ...]

    @property
    def length(self) -> float:
        return float(sum(s.length for s in self.sides))

    def intervals(self, d: NDArray[np.float64]) -> NDArray[np.float64]:
        """(K, 2) extents of its sides along ``d``."""
        mid = np.array([s.point @ d for s in self.sides])
        half = 0.5 * np.array([s.length for s in self.sides])
        return np.stack([mid - half, mid + half], axis=1)


def _edge_lines(sides: list[_Side], c: float) -> list[_EdgeLine]:
    """Group sides on one line (within 5 degrees and 1.5 cells of the group's longest side,
    same steel side), longest first."""
    groups: list[list[_Side]] = []
    for side in sorted(sides, key=lambda s: -s.length):
        for g in groups:
            d0 = g[0].direction
            if side.direction @ d0 < np.cos(np.deg2rad(5.0)):
                continue
            if abs((side.point - g[0].point) @ np.array([-d0[1], d0[0]])) > 1.5 * c:
                continue
            g.append(side)
            break
        else:
            groups.append([side])
    lines = []
    for g in groups:
        w = np.array([s.length for s in g])
        d = (w[:, None] * np.array([s.direction for s in g])).sum(axis=0)
        p = (w[:, None] * np.array([s.point for s in g])).sum(axis=0) / w.sum()
        lines.append(_EdgeLine(p, d / np.hypot(*d), tuple(g)))
    return lines


def _facing(a: _Side | _EdgeLine, b: _Side | _EdgeLine, c: float, cfg: StripParams) -> bool:
    """Whether two outline lines bound a strip: near antiparallel (3 degrees plus the jitter of
    a cell and a half over the shorter), each on the other's steel side, ``min_width_m`` to
    ``max_width_m`` apart."""
    tol = np.deg2rad(3.0) + np.arctan(1.5 * c / min(a.length, b.length))
    if a.direction @ b.direction > -np.cos(tol):
        return False
    gap = float((b.point - a.point) @ np.array([-a.direction[1], a.direction[0]]))
    n_b = np.array([-b.direction[1], b.direction[0]])
    return cfg.min_width_m <= gap <= cfg.max_width_m and (a.point - b.point) @ n_b > 0


def _facing_gaps(lines: list[_EdgeLine], c: float) -> list[float]:
    """Distances between the facing antiparallel edge lines, whatever their width (for the
    error that says why no strip was found)."""
    wide = StripParams(c, 1e-9, np.inf, 0.0)
    return [float((b.point - a.point) @ np.array([-a.direction[1], a.direction[0]]))
            for i, a in enumerate(lines) for b in lines[i + 1:] if _facing(a, b, c, wide)]


def _overlap(ia: NDArray[np.float64], lo: float, hi: float) -> float:
    return float(np.clip(np.minimum(ia[:, 1], hi) - np.maximum(ia[:, 0], lo), 0.0, None).sum())


def _find_strips(
    lines: list[_EdgeLine], centres: NDArray[np.float64], unseen: NDArray[np.float64],
    cfg: StripParams,
) -> list[_Strip]:
    """Bars as pairs of facing, parallel edge lines of the outline a flange width apart.

    ``lines`` are the outline's edge lines (step 1). Two lines pair when they are near antiparallel
    (3 degrees plus the jitter of a cell and a half over the shorter), face each other (each
    lies on the other's steel side) ``min_width_m`` to ``max_width_m`` apart and overlap
    along the axis. The pair's strip is kept along the runs where its cells fill at least
    60 % of its width and both lines run along it for ``min_piece_length_m``; a strip mostly
    inside a better supported one within :data:`_DUPLICATE_DEG` of its direction is a
    duplicate.
    """
    c = cfg.cell_m
    min_side = 0.5 * cfg.min_piece_length_m  # corners round off a piece's straight sides
    found: list[tuple[float, _Strip]] = []
    for i, a in enumerate(lines):
        for b in lines[i + 1 :]:
            if not _facing(a, b, c, cfg):
                continue
            d = a.direction - b.direction
            d /= np.hypot(*d)
            ia, ib = a.intervals(d), b.intervals(d)
            if sum(_overlap(ia, lo, hi) for lo, hi in ib) < min_side:
                continue
            n = np.array([-d[1], d[0]])
            found.extend(
                _pair_strips(centres, d, float(a.point @ n), float(b.point @ n), ia, ib, c, cfg,
                             unseen)
            )
    found.sort(key=lambda f: (-f[0], f[1].t0, f[1].width))  # best supported first
    strips: list[_Strip] = []
    for _, st in found:
        t, s = st.offsets(centres)
        mine = (np.abs(s) <= 0.5 * st.width) & (t >= st.t0) & (t <= st.t1)
        duplicate = False
        for other in strips:
            if abs(other.direction @ st.direction) < np.cos(np.deg2rad(_DUPLICATE_DEG)):
                continue
            to, so = other.offsets(centres[mine])
            covered = (
                (np.abs(so) <= 0.5 * other.width + c) & (to >= other.t0 - c) & (to <= other.t1 + c)
            )
            if covered.mean() > 0.5:
                duplicate = True
                break
        if not duplicate:
            strips.append(st)
    return strips


def _pair_strips(
    centres: NDArray[np.float64],
    d: NDArray[np.float64],
    off_a: float,
    off_b: float,
    ia: NDArray[np.float64],
    ib: NDArray[np.float64],
    c: float,
    cfg: StripParams,
    unseen: NDArray[np.float64],
) -> list[tuple[float, _Strip]]:
    """The strips between two facing edge lines: the runs of axis bins at least 60 % full
    that both lines run along, each with its support (the shorter line's length in it).

    Cells out of view (``unseen``) fill bins too, for they may be steel; a run then ends at
    its last bin with steel in view."""
    n = np.array([-d[1], d[0]])
    lo, hi = min(off_a, off_b), max(off_a, off_b)
    width = hi - lo
    mid = 0.5 * (lo + hi)
    inside = np.abs(centres @ n - mid) <= 0.5 * width
    t_in = (centres @ d)[inside]
    if t_in.size == 0:
        return []
    t_un = (unseen @ d)[np.abs(unseen @ n - mid) <= 0.5 * width]
    t_lo = float(min(t_in.min(), t_un.min(initial=np.inf)))
    fill = np.bincount(((np.concatenate([t_in, t_un]) - t_lo) / c).astype(np.int64))
    filled = fill >= 0.6 * width / c
    closed = ndimage.binary_closing(np.pad(filled, 3), structure=np.ones(3, bool))[3:-3]
    runs, n_runs = ndimage.label(closed)
    out = []
    for r in range(1, n_runs + 1):
        where = np.flatnonzero(runs == r)
        t0, t1 = t_lo + where[0] * c, t_lo + (where[-1] + 1) * c
        if t_un.size:
            bins = np.floor((t_in[(t_in >= t0) & (t_in < t1)] - t_lo) / c)
            if bins.size == 0:
                continue
            t0, t1 = max(t0, t_lo + bins.min() * c), min(t1, t_lo + (bins.max() + 1) * c)
        support = min(_overlap(ia, t0, t1), _overlap(ib, t0, t1))
        if support < cfg.min_piece_length_m:
            continue
        out.append((support, _Strip(point=n * mid, direction=d, width=width, t0=t0, t1=t1)))
    return out


def _fit_to_points(
    strips: list[_Strip], pts: NDArray[np.float64], c: float
) -> tuple[list[_Strip], float]:
    """Directions, offsets and widths of the strips from the points themselves, and the
    outline's bias.

    The outline lies on cell edges, so a side's direction is good to a cell over its length
    and it overshoots a true edge by half a cell on average (more with noise). Along a
    strip, the middle of its points' extent across it in bins of two cells (points inside
    other strips left out) lies on its axis: a line fitted to the middles of the bins its
    points fill across gives the direction (an acute junction's meeting point moves by the
    axis error over the sine of its angle). Across it, the points' 0.5 % and 99.5 % offset
    quantiles sit 0.5 % of the width inside its edges. The bias is the median over strips of
    how far the outline lies beyond them.
    """
    bands = []
    for st in strips:
        t, s = st.offsets(pts)
        bands.append((np.abs(s) <= 0.5 * st.width + 2 * c) & (t >= st.t0) & (t <= st.t1))
    hits = np.sum(bands, axis=0)
    out, biases = [], []
    for st, band in zip(strips, bands, strict=True):
        own = band & (hits == 1)
        if own.sum() < 50:
            out.append(st)
            continue
        _, s = st.offsets(pts[own])
        lo, hi = np.quantile(s, [0.005, 0.995])
        width = float(hi - lo) / 0.99
        n = np.array([-st.direction[1], st.direction[0]])
        point = st.point + n * 0.5 * float(hi + lo)
        biases.append(0.5 * (st.width - width))
        fine = _refit_direction(st, pts[own], c)
        _, s_f = fine.offsets(pts[own])
        n_f = np.array([-fine.direction[1], fine.direction[0]])
        mid_f = 0.5 * float(np.sum(np.quantile(s_f, [0.005, 0.995])))
        axis = (fine.point + n_f * mid_f, fine.direction)
        out.append(_Strip(point=point, direction=st.direction, width=width, t0=st.t0, t1=st.t1,
                          axis=axis))
    bias = float(np.clip(np.median(biases), 0.0, 2 * c)) if biases else 0.5 * c
    return out, bias


def _refit_direction(st: _Strip, pts: NDArray[np.float64], c: float) -> _Strip:
    """The strip turned onto its points' edges (see :func:`_fit_to_points`).

    In bins of two cells along the strip, a bin's least and greatest offset across it are
    samples of its two edges where they lie within a cell and a half of where the strip
    has them (not where another strip cuts it off); a line is fitted to each edge's samples
    (then again without those more than a centimetre off), and the direction is the mean of
    the edges' directions, each weighted by the length it spans. Unchanged when neither edge
    has four samples over 0.3 m.
    """
    t, s = st.offsets(pts)
    bins = np.floor((t - t.min()) / (2 * c)).astype(np.int64)
    lo = np.full(bins.max() + 1, np.inf)
    hi = np.full(bins.max() + 1, -np.inf)
    np.minimum.at(lo, bins, s)
    np.maximum.at(hi, bins, s)
    t_bin = t.min() + (np.arange(lo.size) + 0.5) * 2 * c
    slopes, weights = [], []
    for edge, where in ((lo, -0.5 * st.width), (hi, 0.5 * st.width)):
        ok = np.abs(edge - where) <= 1.5 * c
        for _ in range(2):
            if ok.sum() < 4 or np.ptp(t_bin[ok]) < 0.3:
                break
            fit = np.polyfit(t_bin[ok], edge[ok], 1)
            ok &= np.abs(np.polyval(fit, t_bin) - edge) <= 0.01
        if ok.sum() >= 4 and np.ptp(t_bin[ok]) >= 0.3:
            slopes.append(np.polyfit(t_bin[ok], edge[ok], 1)[0])
            weights.append(np.ptp(t_bin[ok]))
    if not slopes:
        return st
    slope = float(np.average(slopes, weights=weights))
    n = np.array([-st.direction[1], st.direction[0]])
    d = st.direction + slope * n
    d /= np.hypot(*d)
    # Turn about the axis point at the middle of the points, so t0 and t1 still hold there.
    t_c = float(0.5 * (t.min() + t.max()))
    return _Strip(point=st.point + t_c * (st.direction - d), direction=d, width=st.width,
                  t0=st.t0, t1=st.t1)


def _unexplained_strips(
    grid: OccupancyGrid,
    flat: NDArray[np.int64],
    local: NDArray[np.float64],
    sides: list[_Side],
    strips: list[_Strip],
    view: _View,
    cfg: StripParams,
) -> list[_Strip]:
    """Strips for steel no strip explains: a bar piece too short, or with edges too ragged,
    for its own sides to pair (a web of 0.4 m between two flanges, a diagonal whose free part
    the junction's oblique cut leaves short).

    Each connected region of cells outside every strip, at least ``min_width_m`` x
    ``min_piece_length_m``, becomes a strip: between its two longest facing antiparallel
    outline sides however little they overlap; without such a pair, across the two strips it
    joins when they are parallel (a web joins its flanges square on), else along its
    principal axis, as wide as the region is across that direction. Its run is the usual one
    of full axis bins. A region on the view's edge with no facing pair of sides is left
    alone: there the frame cut a bar obliquely, and its cells join the strip they are least
    outside (step 4); with a pair it is a bar's piece like any other.
    """
    c = cfg.cell_m
    inside = np.zeros(len(local), dtype=bool)
    near = []
    for st in strips:
        t, s = st.offsets(local)
        inside |= (np.abs(s) <= 0.5 * st.width) & (t >= st.t0) & (t <= st.t1)
        near.append(
            (np.abs(s) <= 0.5 * st.width + 3 * c) & (t >= st.t0 - 3 * c) & (t <= st.t1 + 3 * c)
        )
    mask = np.zeros(grid.shape[0] * grid.shape[1], dtype=bool)
    mask[flat[~inside]] = True
    lab, n = ndimage.label(mask.reshape(grid.shape), structure=_EIGHT)
    comp = lab.ravel()[flat]
    out: list[_Strip] = []
    for k in range(1, n + 1):
        sel = comp == k
        if sel.sum() * c * c < cfg.min_width_m * cfg.min_piece_length_m:
            continue
        pts = local[sel]
        pair = _side_pair(sides, pts, c, cfg)
        if pair is None and view.on_edge(pts).any():
            continue
        if pair is not None:
            d, lo, hi = pair
        else:
            touched = [st for st, nb in zip(strips, near, strict=True) if (nb & sel).any()]
            d = None
            for i, sa in enumerate(touched):
                for sb in touched[i + 1 :]:
                    if abs(sa.direction @ sb.direction) > np.cos(np.deg2rad(10.0)):
                        d = np.array([-sa.direction[1], sa.direction[0]])
            if d is None:
                d = principal_axis(pts)[0].direction_xy
            lo, hi = (float(v) for v in np.quantile(pts @ np.array([-d[1], d[0]]), [0.01, 0.99]))
            lo, hi = lo - 0.5 * c, hi + 0.5 * c
        if hi - lo < cfg.min_width_m or hi - lo > cfg.max_width_m:
            continue
        ta = np.array([[float((pts @ d).min()), float((pts @ d).max())]])
        cand = _pair_strips(local, d, lo, hi, ta, ta, c,
                            replace(cfg, min_piece_length_m=0.5 * cfg.min_piece_length_m),
                            view.unseen)
        if cand:
            out.append(max(cand, key=lambda f: f[0])[1])
    return out


def _side_pair(
    sides: list[_Side], pts: NDArray[np.float64], c: float, cfg: StripParams
) -> tuple[NDArray[np.float64], float, float] | None:
    """Direction and offsets (lo, hi) of the best pair of facing antiparallel sides on the
    edge of a region of cell centres ``pts``: the pair whose shorter side is longest."""
    from scipy.spatial import cKDTree

    tree = cKDTree(pts)
    mine = [sd for sd in sides if tree.query(sd.point)[0] <= 2.0 * c]
    best: tuple[float, NDArray[np.float64], float, float] | None = None
    for i, a in enumerate(mine):
        for b in mine[i + 1 :]:
            if not _facing(a, b, c, cfg):
                continue
            score = min(a.length, b.length)
            if best is None or score > best[0]:
                d = a.direction - b.direction
                d /= np.hypot(*d)
                n = np.array([-d[1], d[0]])
                off = sorted((float(a.point @ n), float(b.point @ n)))
                best = (score, d, off[0], off[1])
    return None if best is None else (best[1], best[2], best[3])


def _end_at_through_bars(strips: list[_Strip], min_piece_m: float) -> list[_Strip]:
    """A bar that ends on a bar running through (a T's stem, a K's or truss's diagonals)
    ends at that bar's axis, not at its far edge.

    A strip's run continues across a crossing bar to its far edge because the steel there is
    full; but a stem only reaches the through bar's middle, where the members meet, so the
    cross area spans the through bar's full width only between the cuts that the stem's
    overlap with its near half sets (how a flange is cut, and the ground truth's junction).
    Bars that end together (an L corner) and bars that cross keep their runs.
    """
    out = list(strips)
    for j, sj in enumerate(strips):
        t0, t1 = sj.t0, sj.t1
        for k, sk in enumerate(strips):
            if k == j:
                continue
            sin = abs(sj.direction[0] * sk.direction[1] - sj.direction[1] * sk.direction[0])
            if sin < np.sin(np.deg2rad(20.0)):
                continue
            # Where j's axis meets k's axis.
            w = sk.point - sj.point
            t_star = (w[0] * sk.direction[1] - w[1] * sk.direction[0]) / (
                sj.direction[0] * sk.direction[1] - sj.direction[1] * sk.direction[0]
            )
            s_star = float((sj.point + t_star * sj.direction - sk.point) @ sk.direction)
            # k runs through when it goes on past the overlap by a bar piece on both sides
            # (an L's corner, mitre included, ends within the overlap).
            cos = np.sqrt(max(1.0 - sin * sin, 0.0))
            overlap = 0.5 * sj.width / sin + 0.5 * sk.width * cos / sin
            margin = overlap + min_piece_m
            if not sk.t0 + margin < s_star < sk.t1 - margin:
                continue
            reach = 0.5 * sk.width / sin + 0.5 * sj.width * cos / sin
            if abs(t1 - t_star) <= reach + 1e-9 and t0 < t_star:
                t1 = min(t1, t_star)
            if abs(t0 - t_star) <= reach + 1e-9 and t1 > t_star:
                t0 = max(t0, t_star)
        if (t0, t1) != (sj.t0, sj.t1):
            out[j] = replace(sj, t0=t0, t1=t1)
    return out


def _cut_at_junctions(
    grid: OccupancyGrid,
    flat: NDArray[np.int64],
    local: NDArray[np.float64],
    origin: NDArray[np.float64],
    strips: list[_Strip],
    width: float,
    cfg: StripParams,
) -> tuple[NDArray[np.int64], list[ClusterKind], list[BarAxis | None]]:
    """Step 4: junctions where strips overlap, bar pieces between them.

    Cells inside two or more strips are junctions (8-connected components; overlaps smaller
    than a quarter flange-width square go back to one bar); each strip is cut square across
    at its junctions, in 1-D along its axis, and what lies between cuts are its bar pieces.
    A piece shorter than ``min_piece_length_m``, or mostly steel outside every strip (an L's
    mitred corner), joins the junction it touches. Returns the label of every occupied cell,
    the kinds and the bar axes (in the input frame: ``origin`` added back).
    """
    c = cfg.cell_m
    m = len(local)
    ns = len(strips)
    along = np.empty((m, ns))
    across = np.empty((m, ns))
    for j, st in enumerate(strips):
        along[:, j], across[:, j] = st.offsets(local)
    half = np.array([0.5 * st.width for st in strips])
    t0 = np.array([st.t0 for st in strips])
    t1 = np.array([st.t1 for st in strips])
    member = (np.abs(across) <= half) & (along >= t0) & (along <= t1)
    # Cells in no strip (fringes, closing artefacts) join the strip they are least outside.
    excess = np.maximum(np.abs(across) - half, 0) + np.maximum(t0 - along, 0) + np.maximum(
        along - t1, 0
    )
    lonely = ~member.any(axis=1)
    member[lonely, np.argmin(excess[lonely], axis=1)] = True
    closest = np.argmin(np.abs(across) / half + excess, axis=1)

    ny, nx = grid.shape
    multi = member.sum(axis=1) >= 2
    jgrid = np.zeros(ny * nx, dtype=bool)
    jgrid[flat[multi]] = True
    jlab, n_j = ndimage.label(jgrid.reshape(ny, nx), structure=_EIGHT)
    jcell = jlab.ravel()[flat]  # 0 = not a junction
    # Overlaps too small to be a cross area (grazing strips) go back to one bar.
    sizes = np.bincount(jcell, minlength=n_j + 1) * c * c
    small = sizes < 0.25 * width * width
    small[0] = False
    demote = small[jcell] & (jcell > 0)
    member[demote] = False
    member[demote, closest[demote]] = True
    jcell[demote] = 0

    # Cut each strip at its junctions, in 1-D along its axis: a junction spans the axis
    # interval of its cells' centres on the strip, the strip's other cells in that interval
    # join it (the cut is square across the bar, as a flange
    # cut is), and what lies between cuts are the bar pieces.
    cell_bar = np.where(jcell == 0, np.argmax(member, axis=1), -1)
    alias = np.arange(n_j + 1)  # junctions found to be one cross area share an id

    def root(q: int) -> int:
        while alias[q] != q:
            q = int(alias[q])
        return q

    cut_lists: list[list[tuple[float, float, int]]] = []
    for j in range(ns):
        on = member[:, j] & (jcell > 0)
        cuts = sorted(
            (float(along[on & (jcell == q), j].min()), float(along[on & (jcell == q), j].max()),
             int(q))
            for q in np.unique(jcell[on])
        )
        merged: list[tuple[float, float, int]] = []
        for lo, hi, q in cuts:
            if merged and lo <= merged[-1][1] + c:
                # Two junctions overlapping along one strip are one cross area.
                plo, phi, pq = merged[-1]
                alias[root(q)] = root(pq)
                merged[-1] = (plo, max(phi, hi), pq)
            else:
                merged.append((lo, hi, q))
        cut_lists.append(merged)
    regions: list[tuple[int, float, float]] = []  # (strip, t_start, t_end) of each piece
    piece_of = np.full(m, -1, dtype=np.int64)
    for j, cuts in enumerate(cut_lists):
        owners = [root(q) for _, _, q in cuts]
        mine_idx = np.flatnonzero(cell_bar == j)
        if mine_idx.size == 0:
            continue
        tj = along[mine_idx, j]
        bounds = np.array([v for lo, hi, _ in cuts for v in (lo, hi)])
        slot = np.searchsorted(bounds, tj, side="right")  # even: a piece, odd: inside a cut
        inside = slot % 2 == 1
        jcell[mine_idx[inside]] = np.array(owners, dtype=np.int64)[slot[inside] // 2]
        for p in range(len(cuts) + 1):
            sel = mine_idx[slot == 2 * p]
            if sel.size == 0:
                continue
            t_p = along[sel, j]
            length = float(t_p.max() - t_p.min()) + c
            touching = ([owners[p - 1]] if p > 0 else []) + ([owners[p]] if p < len(cuts) else [])
            if touching and (length < cfg.min_piece_length_m or lonely[sel].mean() > 0.5):
                # Too short to be a bar piece, or mostly steel outside every strip (the
                # mitred outer corner of an L): the edge of the junction it touches.
                jcell[sel] = touching[0]
                continue
            piece_of[sel] = len(regions)
            regions.append((j, float(t_p.min()) - 0.5 * c, float(t_p.max()) + 0.5 * c))
    jcell = np.array([root(int(q)) for q in range(n_j + 1)], dtype=np.int64)[jcell]
    n_j = int(jcell.max(initial=0))

    # Pieces may be several islands along one interval (a strip crossing a gap); keep them
    # as one cluster: one bar between the same junctions.
    labels = np.full(m, -1, dtype=np.int64)
    kinds: list[ClusterKind] = []
    axes: list[BarAxis | None] = []
    order = sorted(
        range(len(regions)), key=lambda r: tuple(np.round(local[piece_of == r].mean(axis=0), 3))
    )
    for r in order:
        j, ta, tb = regions[r]
        st = strips[j]
        labels[piece_of == r] = len(kinds)
        kinds.append("bar")
        point, direction = st.axis if st.axis is not None else (st.point, st.direction)
        t_ab = np.sort((st.point + np.outer([ta, tb], st.direction) - point) @ direction)
        axes.append(BarAxis(point + origin, direction, st.width, t_ab))
    present = [q for q in range(1, n_j + 1) if (jcell == q).any()]
    present.sort(key=lambda q: tuple(np.round(local[jcell == q].mean(axis=0), 3)))
    for q in present:
        labels[jcell == q] = len(kinds)
        kinds.append("junction")
        axes.append(None)
    if (labels < 0).any():
        # Any leftover cell (a piece of a strip with no own cells) joins its nearest strip's
        # cluster through a nearest-labelled-cell lookup on the grid.
        labels = _fill_nearest(grid, flat, labels)
    return labels, kinds, axes


def _fill_nearest(
    grid: OccupancyGrid, flat: NDArray[np.int64], labels: NDArray[np.int64]
) -> NDArray[np.int64]:
    g = grid.to_grid(flat, labels)
    _, (ri, ci) = ndimage.distance_transform_edt(g < 0, return_indices=True)
    return g[ri, ci].ravel()[flat]
