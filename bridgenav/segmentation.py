"""Structure segmentation: split the projected steel into bars and junctions (Bui & La, Alg. 1).

Two selection rules share one interface, :func:`segment`:

``selection="paper"`` (and ``"paper-sqrt"``)
    Algorithm 1 as published, with its defects fixed: EM-GMM (scikit-learn, full covariance,
    seeded) for every cluster count in a range derived from the data (steel area over the area
    of a junction, so the I-shape's seven regions are representable); the neighbour relation
    (two clusters share a border at least ``l_b`` long); the ratio
    ``r = n_m / (n_m + n_s) + n_m / n_c`` (``n_m / sqrt(n_c)`` in the published code) with
    ``r = 0`` when no cluster has a neighbour; the clustering *with the chosen count* is
    returned. A cluster is a junction when it has at least two neighbours and is compact.
    This rule is the baseline: GMM boundaries are quadrics, they do not follow the square
    outline of a cross area, and the count that maximises ``r`` is often not the structure's
    (measured in ``bench/perception.py``).

``selection="geometric"`` (the default, the improvement)
    The paper's rule fails because it scores a count, not a shape: on the I-shape no count in
    range makes the two cross areas win, and GMM boundaries never follow a flange cut. This
    rule models the structure instead: a bar is a straight strip of constant width, a
    junction is where strips overlap, and the count follows.

    1. The steel outline (marching squares on the grid) is split into straight sides (split
       and merge: Douglas-Peucker, then neighbouring runs merged while one least-squares line
       fits them within a cell); collinear sides form edge lines.
    2. Two edge lines facing each other, antiparallel, ``min_width_m`` to ``max_width_m``
       apart, bound a candidate strip; it is kept along the runs of axis bins at least 60 %
       full that both lines run along for ``min_piece_length_m`` (so a strip continues
       through a crossing bar, not past its own end). Duplicates (a strip mostly inside a
       better supported parallel one) are dropped; steel still unexplained (a web too short
       for its ragged sides to pair) gets a strip of its own.
    3. Widths and offsets are refitted to the points (0.5/99.5 % offset quantiles); a bar that
       ends on a bar running through (a T's stem, a K's diagonals) ends at that bar's axis.
    4. Cells inside two or more strips are junctions (connected components; tiny overlaps
       are dropped); each strip is cut square across at its junctions into bar pieces, and
       a piece shorter than ``min_piece_length_m`` (or made of steel outside every strip, an
       L's mitred corner) joins the junction it touches.

    Everything is deterministic (no random draw); ``r`` of the partition found is reported.
    Classification: a junction is a region inside two strips, i.e. it touches at least two
    bars by construction; a bar piece is the rest of one strip.

Both work on the occupied cells of an occupancy grid (:func:`bridgenav.boundary.rasterize`),
a few thousand cells for a frame, and label every input point through its cell, so the cost
hardly depends on the number of points.

References
----------
H.-D. Bui, H. M. La, "Navigation Framework for a Hybrid Steel Bridge Inspection Robot",
Algorithm 1 (structure segmentation).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage
from shapely.geometry import LinearRing
from sklearn.exceptions import ConvergenceWarning as SklearnConvergenceWarning
from sklearn.mixture import GaussianMixture
from threadpoolctl import threadpool_limits

from bridgenav.boundary import OccupancyGrid, _check_xy, rasterize, trace
from bridgenav.errors import ConvergenceWarning, InvalidInputError, SegmentationError
from bridgenav.structure_graph import _span

__all__ = [
    "BarAxis",
    "ClusterKind",
    "Segmentation",
    "SegmentationConfig",
    "Selection",
    "neighbour_ratio",
    "segment",
]

Selection = Literal["geometric", "paper", "paper-sqrt"]
ClusterKind = Literal["bar", "junction"]
_SELECTIONS = ("geometric", "paper", "paper-sqrt")
_EIGHT = np.ones((3, 3), dtype=bool)


@dataclass(frozen=True, slots=True)
class SegmentationConfig:
    """Options of :func:`segment` (metres, cells of the occupancy grid).

    Attributes
    ----------
    selection : {"geometric", "paper", "paper-sqrt"}
        How the clusters (and their count) are chosen; see the module docstring.
    cell_m : float
        Occupancy-grid cell. 2 cm keeps a 0.5 m flange 25 cells wide.
    close_radius_cells : int
        Closing radius of the grid (bridges far-field row gaps).
    seed : int
        Seed of the EM-GMM (an int, as scikit-learn documents ``random_state``).
    count_range : (int, int) or None
        Cluster counts tried by the paper's rule; None derives them from the data:
        2 .. ceil(steel area / flange width^2), at most ``max_count``.
    max_count : int
        Upper bound on the derived count range.
    border_min_length_m : float
        ``l_b``: two clusters are neighbours when their border is at least this long. The
        paper's 0.11 m was for 0.15 m bars; 0.25 m is half the narrowest flange here.
    gmm_max_cells : int
        The GMM is fitted on at most this many cells (a seeded subsample), then predicts all.
    min_piece_length_m : float
        Bar pieces shorter than this along their axis belong to the junction they touch.
    min_width_m : float
        Narrower strips are not bars (slivers, fringes); the flange estimate must exceed it.
    max_width_m : float
        Wider strips are not bars. Flanges here are 0.50–0.70 m; a frame may cut one
        lengthwise, so the bound does not come from the frame's own width estimate.
    """

    selection: Selection = "geometric"
    cell_m: float = 0.02
    close_radius_cells: int = 2
    seed: int = 0
    count_range: tuple[int, int] | None = None
    max_count: int = 14
    border_min_length_m: float = 0.25
    gmm_max_cells: int = 2000
    min_piece_length_m: float = 0.15
    min_width_m: float = 0.2
    max_width_m: float = 1.0

    def __post_init__(self) -> None:
        if self.selection not in _SELECTIONS:
            raise InvalidInputError(
                f"selection must be one of {_SELECTIONS}, got {self.selection!r}"
            )
        for name in ("cell_m", "border_min_length_m", "min_width_m", "max_width_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InvalidInputError(f"{name} must be > 0, got {value!r}")
        if self.count_range is not None:
            lo, hi = self.count_range
            if not (1 <= lo <= hi):
                raise InvalidInputError(
                    f"count_range must be 1 <= lo <= hi, got {self.count_range}"
                )
        if not isinstance(self.seed, int | np.integer):
            raise InvalidInputError(f"seed must be an int, got {type(self.seed).__name__}")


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
class Segmentation:
    """The result of :func:`segment`.

    Attributes
    ----------
    labels : (N,) int64
        Cluster id of each input point; ``-1`` for points the grid dropped (stray islands).
    grid : OccupancyGrid
        The grid the clusters were computed on.
    cell_labels : (ny, nx) int64
        Cluster id per grid cell, ``-1`` off the steel.
    kinds : tuple of {"bar", "junction"}
        Per cluster.
    axes : tuple of BarAxis or None
        Per cluster: the bar's axis (None for junctions).
    neighbours : tuple of (int, int)
        Cluster pairs ``(a, b)``, ``a < b``, whose border is at least ``l_b`` long.
    scores : dict int -> float
        The ratio ``r`` of every count tried (geometric: of the partition found).
    chosen_count : int
        The number of clusters returned.
    selection : str
        The rule used.
    flange_width_m : float
        The flange width estimated from the distance transform.
    edge_bias_m : float
        How far the grid's outline lies beyond the points' edges (half a cell plus noise);
        boundaries shrink by it.
    """

    labels: NDArray[np.int64]
    grid: OccupancyGrid
    cell_labels: NDArray[np.int64]
    kinds: tuple[ClusterKind, ...]
    axes: tuple[BarAxis | None, ...]
    neighbours: tuple[tuple[int, int], ...]
    scores: dict[int, float] = field(default_factory=dict)
    chosen_count: int = 0
    selection: str = "geometric"
    flange_width_m: float = 0.0
    edge_bias_m: float = 0.0

    def __post_init__(self) -> None:
        self.labels.flags.writeable = False
        self.cell_labels.flags.writeable = False

    @property
    def n_clusters(self) -> int:
        return len(self.kinds)


def neighbour_ratio(
    degrees: ArrayLike, *, variant: Literal["paper", "paper-sqrt"] = "paper"
) -> float:
    """The paper's score ``r = n_m / (n_m + n_s) + n_m / n_c`` of one clustering.

    Parameters
    ----------
    degrees : (n_c,) array_like of int
        Number of neighbours of each cluster.
    variant : {"paper", "paper-sqrt"}
        ``"paper-sqrt"`` divides the second term by ``sqrt(n_c)`` as the published code does.

    Returns
    -------
    float
        ``0.0`` when no cluster has a neighbour (the published code divides 0 by 0).

    Examples
    --------
    >>> neighbour_ratio([4, 1, 1, 1, 1])   # a cross: one junction, four arms
    1.6
    """
    d = np.sort(np.asarray(degrees, dtype=np.float64))[::-1]
    if d.size == 0 or d[0] <= 0:
        return 0.0
    n_m = d[0]
    n_s = d[1] if d.size > 1 else 0.0
    n_c = float(d.size)
    denom = np.sqrt(n_c) if variant == "paper-sqrt" else n_c
    return float(n_m / (n_m + n_s) + n_m / denom)


def segment(points_xy: ArrayLike, config: SegmentationConfig | None = None) -> Segmentation:
    """Segment 2-D steel points into bars and junctions (Algorithm 1).

    Parameters
    ----------
    points_xy : (N, 2) array_like
        Points in the steel plane, metres (e.g. ``Preprocessed.xy``).
    config : SegmentationConfig, optional
        Rule and parameters; defaults to ``SegmentationConfig()`` (geometric rule).

    Returns
    -------
    Segmentation
        Labels per point and per cell, kinds, bar axes, neighbours, scores.

    Raises
    ------
    InvalidInputError
        Points not (N, 2), empty or non-finite.
    SegmentationError
        Too little steel to segment (less than one flange-width square), points on one line
        (no width), or no strip found.

    Notes
    -----
    Rasterising is O(N); everything after runs on the M occupied cells. Geometric: tracing
    and splitting the outline is O(cells), pairing its L edge lines O(L^2) (L is tens) and
    each candidate strip O(M); paper: one EM fit per count, O(M * n_c) per iteration.
    Deterministic: the same points and config give the same labels.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> bar_a = rng.uniform([-1.5, -0.3], [1.5, 0.3], size=(30_000, 2))
    >>> bar_b = rng.uniform([-0.3, -1.5], [0.3, 1.5], size=(30_000, 2))
    >>> seg = segment(np.vstack([bar_a, bar_b]))
    >>> seg.chosen_count, sorted(seg.kinds).count("junction")
    (5, 1)
    """
    cfg = config if config is not None else SegmentationConfig()
    xy = _check_xy(points_xy)
    spread = np.linalg.eigvalsh(np.cov(xy.T)) if xy.shape[0] > 2 else np.zeros(2)
    if np.sqrt(max(spread[0], 0.0)) < cfg.min_width_m / 8:
        raise SegmentationError(
            f"the points lie on one line (spread across it {np.sqrt(max(spread[0], 0.0)):.4f} m); "
            "a bar needs a width"
        )
    grid = rasterize(xy, cell_m=cfg.cell_m, close_radius_cells=cfg.close_radius_cells)
    width = _flange_width(grid)
    if grid.area_m2 < max(width, cfg.min_width_m) ** 2 or width < cfg.min_width_m:
        raise SegmentationError(
            f"too little steel to segment: {grid.area_m2:.3f} m^2 of cells, flange width "
            f"estimate {width:.3f} m (minimum {cfg.min_width_m} m)"
        )
    flat = grid.occupied_index
    centres = grid.cell_centres(flat)
    on_steel = grid.occupied.ravel()[grid.point_cell]
    if cfg.selection == "geometric":
        cell_lab, kinds, axes, edge_bias = _geometric(grid, flat, centres, xy[on_steel], width, cfg)
        cell_grid = _to_grid(grid, flat, cell_lab)
        neighbours, degrees = _neighbours(grid, cell_grid, len(kinds), cfg.border_min_length_m)
        scores = {len(kinds): neighbour_ratio(degrees)}
    else:
        cell_grid, kinds, axes, neighbours, scores = _paper(grid, flat, centres, width, cfg)
        edge_bias = 0.5 * cfg.cell_m
    point_labels = np.where(on_steel, cell_grid.ravel()[grid.point_cell], -1).astype(np.int64)
    return Segmentation(
        labels=point_labels,
        grid=grid,
        cell_labels=cell_grid,
        kinds=tuple(kinds),
        axes=tuple(axes),
        neighbours=tuple(neighbours),
        scores=scores,
        chosen_count=len(kinds),
        selection=cfg.selection,
        flange_width_m=width,
        edge_bias_m=edge_bias,
    )


# --------------------------------------------------------------------------------------------
# shared helpers


def _to_grid(
    grid: OccupancyGrid, flat: NDArray[np.int64], values: NDArray[np.int64]
) -> NDArray[np.int64]:
    out = np.full(grid.shape[0] * grid.shape[1], -1, dtype=np.int64)
    out[flat] = values
    return out.reshape(grid.shape)


def _flange_width(grid: OccupancyGrid) -> float:
    """Flange width: twice the median distance-to-edge along the medial ridge."""
    dist = ndimage.distance_transform_edt(grid.occupied)
    ridge = grid.occupied & (dist >= ndimage.maximum_filter(dist, size=3)) & (dist > 1.0)
    if not ridge.any():
        return 0.0
    return float(2.0 * np.median(dist[ridge]) * grid.cell_m)


def _neighbours(
    grid: OccupancyGrid, cell_grid: NDArray[np.int64], n: int, min_length_m: float
) -> tuple[list[tuple[int, int]], NDArray[np.int64]]:
    """Neighbour pairs (border >= min_length_m) and the degree of every cluster.

    A border is the set of midpoints between 8-adjacent cells of two clusters (the paper's
    "points of one cluster within the pair distance of the other", the pair distance being
    one cell); its length is its extent along its principal direction.
    """
    a_parts, b_parts, mid_parts = [], [], []
    ny, nx = cell_grid.shape
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        c0 = max(0, -dc)
        c1 = nx - max(0, dc)
        a = cell_grid[: ny - dr, c0:c1]
        b = cell_grid[dr:, c0 + dc : c1 + dc]
        m = (a >= 0) & (b >= 0) & (a != b)
        if not m.any():
            continue
        rows, cols = np.nonzero(m)
        a_parts.append(a[m])
        b_parts.append(b[m])
        mid = np.stack([cols + c0 + 0.5 * dc, rows + 0.5 * dr], axis=1) + 0.5
        mid_parts.append(grid.origin_xy + mid * grid.cell_m)
    degrees = np.zeros(n, dtype=np.int64)
    if not a_parts:
        return [], degrees
    a_all = np.concatenate(a_parts)
    b_all = np.concatenate(b_parts)
    mids = np.concatenate(mid_parts)
    lo, hi = np.minimum(a_all, b_all), np.maximum(a_all, b_all)
    key = lo * n + hi
    order = np.argsort(key, kind="stable")
    key, mids = key[order], mids[order]
    uniq, start = np.unique(key, return_index=True)
    stops = np.append(start[1:], key.size)
    pairs: list[tuple[int, int]] = []
    for k, s0, s1 in zip(uniq, start, stops, strict=True):
        if _span(mids[s0:s1]) + grid.cell_m >= min_length_m:
            pairs.append((int(k // n), int(k % n)))
    for a, b in pairs:
        degrees[a] += 1
        degrees[b] += 1
    return pairs, degrees


def _pca_axis(centres: NDArray[np.float64]) -> tuple[BarAxis, float]:
    """The principal axis of a cell set and its elongation sqrt(l1 / l2)."""
    mean = centres.mean(axis=0)
    c = centres - mean
    vals, vecs = np.linalg.eigh(c.T @ c / max(len(c), 1))
    d = vecs[:, -1]
    t = c @ d
    width = float(np.sqrt(12.0 * max(vals[0], 0.0)))
    elong = float(np.sqrt(max(vals[1], 1e-12) / max(vals[0], 1e-12)))
    return BarAxis(mean, d, width, np.array([t.min(), t.max()])), elong


# --------------------------------------------------------------------------------------------
# the paper's rule


def _count_range(grid: OccupancyGrid, width: float, cfg: SegmentationConfig) -> tuple[int, int]:
    if cfg.count_range is not None:
        return cfg.count_range
    n_max = int(np.ceil(grid.area_m2 / max(width, cfg.min_width_m) ** 2))
    return 2, int(np.clip(n_max, 3, cfg.max_count))


def _paper(
    grid: OccupancyGrid,
    flat: NDArray[np.int64],
    centres: NDArray[np.float64],
    width: float,
    cfg: SegmentationConfig,
) -> tuple[
    NDArray[np.int64],
    list[ClusterKind],
    list[BarAxis | None],
    list[tuple[int, int]],
    dict[int, float],
]:
    lo, hi = _count_range(grid, width, cfg)
    rng = np.random.default_rng(cfg.seed)
    fit_idx = (
        np.sort(rng.choice(len(centres), size=cfg.gmm_max_cells, replace=False))
        if len(centres) > cfg.gmm_max_cells
        else np.arange(len(centres))
    )
    hi = min(hi, len(fit_idx) // 10)
    if hi < lo:
        raise SegmentationError(f"too few cells ({len(fit_idx)}) for {lo} clusters")
    mean = centres.mean(axis=0)
    fit_pts = centres[fit_idx] - mean
    variant: Literal["paper", "paper-sqrt"] = (
        "paper-sqrt" if cfg.selection == "paper-sqrt" else "paper"
    )
    scores: dict[int, float] = {}
    fits: dict[int, tuple[NDArray[np.int64], list[tuple[int, int]], NDArray[np.int64]]] = {}
    for n_c in range(lo, hi + 1):
        # k-means++ seeding: the default full k-means start costs more than EM itself here.
        gmm = GaussianMixture(
            n_components=n_c, covariance_type="full", random_state=int(cfg.seed),
            max_iter=100, init_params="k-means++",
        )
        # One thread: EM on a few thousand 2-D points is too small to share, and OpenMP
        # threads spinning on a busy 2-core machine made it 20 times slower (measured).
        with warnings.catch_warnings(record=True) as caught, threadpool_limits(limits=1):
            warnings.simplefilter("always", SklearnConvergenceWarning)
            gmm.fit(fit_pts)
        if any(issubclass(w.category, SklearnConvergenceWarning) for w in caught):
            warnings.warn(
                f"EM-GMM with {n_c} components did not converge in 100 iterations",
                ConvergenceWarning,
                stacklevel=3,
            )
        with threadpool_limits(limits=1):
            raw = gmm.predict(centres - mean)
        _, lab = np.unique(raw, return_inverse=True)  # drop components that own no cell
        lab = lab.astype(np.int64)
        k = int(lab.max()) + 1
        cell_grid = _to_grid(grid, flat, lab)
        pairs, degrees = _neighbours(grid, cell_grid, k, cfg.border_min_length_m)
        scores[n_c] = neighbour_ratio(degrees, variant=variant)
        fits[n_c] = (cell_grid, pairs, degrees)
    best = max(scores, key=lambda n: (scores[n], -n))  # ties: the fewer clusters
    cell_grid, pairs, degrees = fits[best]
    lab = cell_grid.ravel()[flat]
    kinds: list[ClusterKind] = []
    axes: list[BarAxis | None] = []
    for k in range(int(lab.max()) + 1):
        axis, elong = _pca_axis(centres[lab == k])
        # The paper: a cross area is compact and touches at least two bars.
        if degrees[k] >= 2 and elong < 1.6:
            kinds.append("junction")
            axes.append(None)
        else:
            kinds.append("bar")
            axes.append(axis)
    return cell_grid, kinds, axes, pairs, scores


# --------------------------------------------------------------------------------------------
# the geometric rule


@dataclass(frozen=True, slots=True)
class _Strip:
    point: NDArray[np.float64]  # a point on the axis (metres)
    direction: NDArray[np.float64]  # unit
    width: float
    t0: float
    t1: float

    def offsets(self, xy: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(along, across) coordinates of points relative to the axis."""
        c = xy - self.point
        n = np.array([-self.direction[1], self.direction[0]])
        return c @ self.direction, c @ n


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


def _facing(a: _Side | _EdgeLine, b: _Side | _EdgeLine, c: float, cfg: SegmentationConfig) -> bool:
    """Whether two outline lines bound a strip: near antiparallel (3 degrees plus the jitter of
    a cell and a half over the shorter), each on the other's steel side, ``min_width_m`` to
    ``max_width_m`` apart."""
    tol = np.deg2rad(3.0) + np.arctan(1.5 * c / min(a.length, b.length))
    if a.direction @ b.direction > -np.cos(tol):
        return False
    gap = float((b.point - a.point) @ np.array([-a.direction[1], a.direction[0]]))
    n_b = np.array([-b.direction[1], b.direction[0]])
    return cfg.min_width_m <= gap <= cfg.max_width_m and (a.point - b.point) @ n_b > 0


def _overlap(ia: NDArray[np.float64], lo: float, hi: float) -> float:
    return float(np.clip(np.minimum(ia[:, 1], hi) - np.maximum(ia[:, 0], lo), 0.0, None).sum())


def _find_strips(
    sides: list[_Side], centres: NDArray[np.float64], cfg: SegmentationConfig
) -> list[_Strip]:
    """Bars as pairs of facing, parallel edge lines of the outline a flange width apart.

    The outline's straight sides are grouped into edge lines (collinear sides: an edge
    broken by noise or by a crossing bar). Two lines pair when they are near antiparallel
    (3 degrees plus the jitter of a cell and a half over the shorter), face each other (each
    lies on the other's steel side) ``min_width_m`` to ``max_width_m`` apart and overlap
    along the axis. The pair's strip is kept along the runs where its cells fill at least
    60 % of its width and both lines run along it for ``min_piece_length_m``; a strip mostly
    inside a better supported parallel one is a duplicate.
    """
    c = cfg.cell_m
    min_side = 0.5 * cfg.min_piece_length_m  # corners round off a piece's straight sides
    lines = _edge_lines(sides, c)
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
                _pair_strips(centres, d, float(a.point @ n), float(b.point @ n), ia, ib, c, cfg)
            )
    found.sort(key=lambda f: (-f[0], f[1].t0, f[1].width))  # best supported first
    strips: list[_Strip] = []
    for _, st in found:
        t, s = st.offsets(centres)
        mine = (np.abs(s) <= 0.5 * st.width) & (t >= st.t0) & (t <= st.t1)
        duplicate = False
        for other in strips:
            if abs(other.direction @ st.direction) < np.cos(np.deg2rad(15.0)):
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
    cfg: SegmentationConfig,
) -> list[tuple[float, _Strip]]:
    """The strips between two facing edge lines: the runs of axis bins at least 60 % full
    that both lines run along, each with its support (the shorter line's length in it)."""
    n = np.array([-d[1], d[0]])
    lo, hi = min(off_a, off_b), max(off_a, off_b)
    width = hi - lo
    mid = 0.5 * (lo + hi)
    inside = np.abs(centres @ n - mid) <= 0.5 * width
    t_in = (centres @ d)[inside]
    if t_in.size == 0:
        return []
    t_lo = float(t_in.min())
    fill = np.bincount(((t_in - t_lo) / c).astype(np.int64))
    filled = fill >= 0.6 * width / c
    closed = ndimage.binary_closing(np.pad(filled, 3), structure=np.ones(3, bool))[3:-3]
    runs, n_runs = ndimage.label(closed)
    out = []
    for r in range(1, n_runs + 1):
        where = np.flatnonzero(runs == r)
        t0, t1 = t_lo + where[0] * c, t_lo + (where[-1] + 1) * c
        support = min(_overlap(ia, t0, t1), _overlap(ib, t0, t1))
        if support < cfg.min_piece_length_m:
            continue
        out.append((support, _Strip(point=n * mid, direction=d, width=width, t0=t0, t1=t1)))
    return out


def _fit_to_points(
    strips: list[_Strip], pts: NDArray[np.float64], c: float
) -> tuple[list[_Strip], float]:
    """Offsets and widths of the strips from the points themselves, and the outline's bias.

    The outline lies on cell edges, so it overshoots a true edge by half a cell on average
    (more with noise). Across a strip, the points' 0.5 % and 99.5 % offset quantiles (points
    inside other strips left out) sit 0.5 % of the width inside its edges. The bias is the
    median over strips of how far the outline lies beyond them.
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
        out.append(_Strip(point=point, direction=st.direction, width=width, t0=st.t0, t1=st.t1))
    bias = float(np.clip(np.median(biases), 0.0, 2 * c)) if biases else 0.5 * c
    return out, bias


def _unexplained_strips(
    grid: OccupancyGrid,
    flat: NDArray[np.int64],
    local: NDArray[np.float64],
    sides: list[_Side],
    strips: list[_Strip],
    cfg: SegmentationConfig,
) -> list[_Strip]:
    """Strips for steel no strip explains: a bar piece too short, or with edges too ragged,
    for its own sides to pair (a web of 0.4 m between two flanges, a diagonal whose free part
    the junction's oblique cut leaves short).

    Each connected region of cells outside every strip, at least ``min_width_m`` x
    ``min_piece_length_m``, becomes a strip: between its two longest facing antiparallel
    outline sides however little they overlap; without such a pair, across the two strips it
    joins when they are parallel (a web joins its flanges square on), else along its
    principal axis, as wide as the region is across that direction. Its run is the usual one
    of full axis bins.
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
                d = _pca_axis(pts)[0].direction_xy
            lo, hi = (float(v) for v in np.quantile(pts @ np.array([-d[1], d[0]]), [0.01, 0.99]))
            lo, hi = lo - 0.5 * c, hi + 0.5 * c
        if hi - lo < cfg.min_width_m or hi - lo > cfg.max_width_m:
            continue
        ta = np.array([[float((pts @ d).min()), float((pts @ d).max())]])
        cand = _pair_strips(local, d, lo, hi, ta, ta, c,
                            replace(cfg, min_piece_length_m=0.5 * cfg.min_piece_length_m))
        if cand:
            out.append(max(cand, key=lambda f: f[0])[1])
    return out


def _side_pair(
    sides: list[_Side], pts: NDArray[np.float64], c: float, cfg: SegmentationConfig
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
            out[j] = _Strip(point=sj.point, direction=sj.direction, width=sj.width, t0=t0, t1=t1)
    return out


def _geometric(
    grid: OccupancyGrid,
    flat: NDArray[np.int64],
    centres: NDArray[np.float64],
    points_xy: NDArray[np.float64],
    width: float,
    cfg: SegmentationConfig,
) -> tuple[NDArray[np.int64], list[ClusterKind], list[BarAxis | None], float]:
    origin = centres.mean(axis=0)
    local = centres - origin
    # Corners round off a piece's straight sides, hence half a piece as the shortest side.
    sides = _outline_sides(grid, origin, 0.75 * cfg.cell_m + 0.005, 0.5 * cfg.min_piece_length_m)
    strips = _find_strips(sides, local, cfg)
    if not strips:
        raise SegmentationError("no bar-shaped strip found in the steel")
    strips += _unexplained_strips(grid, flat, local, sides, strips, cfg)
    strips, edge_bias = _fit_to_points(strips, points_xy - origin, cfg.cell_m)
    strips = _end_at_through_bars(strips, cfg.min_piece_length_m)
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
        axes.append(BarAxis(st.point + origin, st.direction, st.width, np.array([ta, tb])))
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
    return labels, kinds, axes, edge_bias


def _fill_nearest(
    grid: OccupancyGrid, flat: NDArray[np.int64], labels: NDArray[np.int64]
) -> NDArray[np.int64]:
    g = _to_grid(grid, flat, labels)
    _, (ri, ci) = ndimage.distance_transform_edt(g < 0, return_indices=True)
    return g[ri, ci].ravel()[flat]
