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
    A bar is a straight strip of constant width between two facing, parallel edges of the
    steel outline, a junction is where strips overlap, and the count follows; the four steps
    are in :mod:`bridgenav.strip_rule`. ``r`` of the partition found is reported.

Both work on the occupied cells of an occupancy grid (:func:`bridgenav.occupancy.rasterize`),
a few thousand cells for a frame, and label every input point through its cell, so the cost
hardly depends on the number of points.

References
----------
H.-D. Bui, H. M. La, "Navigation Framework for a Hybrid Steel Bridge Inspection Robot",
Algorithm 1 (structure segmentation).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage
from sklearn.exceptions import ConvergenceWarning as SklearnConvergenceWarning
from sklearn.mixture import GaussianMixture
from threadpoolctl import threadpool_limits

from bridgenav.errors import ConvergenceWarning, InvalidInputError, SegmentationError
from bridgenav.occupancy import OccupancyGrid, check_view, check_xy, rasterize
from bridgenav.strip_rule import BarAxis, ClusterKind, StripParams, principal_axis, segment_strips

__all__ = [
    "CELL_LADDER_M",
    "MAX_EMPTY_FRACTION",
    "MIN_KEPT_FRACTION",
    "Segmentation",
    "SegmentationConfig",
    "Selection",
    "border_length_m",
    "neighbour_ratio",
    "point_spacing_m",
    "segment",
]

Selection = Literal["geometric", "paper", "paper-sqrt"]
_SELECTIONS = ("geometric", "paper", "paper-sqrt")
#: The grid cells an automatic choice tries, finest first (metres). 2 cm keeps a 0.5 m flange
#: 25 cells wide and suits the depth camera's 2 cm voxels; 8 cm still leaves it 6 cells wide,
#: enough for the strip rule's straight sides, and suits a scan with 5-7 cm between points.
CELL_LADDER_M = (0.02, 0.025, 0.03, 0.04, 0.05, 0.06, 0.08)
#: A grid cell is fine enough when at most this share of the steel cells (after closing)
#: hold no point. Measured: 3-6 % for the depth camera at 2 cm; 22-31 % for voxelised dense
#: scans at 2 cm (cells and 2 cm voxels alias), 1-3 % at 2.5 cm; 33-66 % where the cell is
#: below the spacing. A scan with 5 cm between points: 22-34 % at 5 cm, 13-15 % at 6 cm.
MAX_EMPTY_FRACTION = 0.2
#: ...and at least this share of the points lie in the steel cells kept (not in isolated
#: cells dropped as stray islands, which is what a too fine grid does to a sparse scan).
MIN_KEPT_FRACTION = 0.9


@dataclass(frozen=True, slots=True)
class SegmentationConfig:
    """Options of :func:`segment` (metres, cells of the occupancy grid).

    Attributes
    ----------
    selection : {"geometric", "paper", "paper-sqrt"}
        How the clusters (and their count) are chosen; see the module docstring.
    cell_m : float or None
        Occupancy-grid cell, metres. None (the default) chooses it from the points: the
        finest cell of :data:`CELL_LADDER_M` (2-8 cm) no finer than the point spacing on
        the plane at which at most :data:`MAX_EMPTY_FRACTION` of the steel's cells are
        empty (2 cm for the depth camera; 6 cm for a scan with 5 cm between points). The
        chosen cell is :attr:`Segmentation.grid`'s ``cell_m``.
    close_radius_cells : int
        Closing radius of the grid, in cells (bridges far-field row gaps and holes; it
        scales with the cell: 4 cm at 2 cm, 16 cm at 8 cm).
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
    cell_m: float | None = None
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
            if name == "cell_m" and value is None:
                continue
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
        if self.min_width_m >= self.max_width_m:
            raise InvalidInputError(
                f"min_width_m {self.min_width_m} must be below max_width_m {self.max_width_m}"
            )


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
    spacing_m : float
        Median distance from a point to its nearest neighbour on the plane.
    empty_fraction : float
        Share of the grid's steel cells that hold no point (filled by closing).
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
    spacing_m: float = 0.0
    empty_fraction: float = 0.0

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


def segment(
    points_xy: ArrayLike,
    config: SegmentationConfig | None = None,
    *,
    view: shapely.Geometry | None = None,
) -> Segmentation:
    """Segment 2-D steel points into bars and junctions (Algorithm 1).

    Parameters
    ----------
    points_xy : (N, 2) array_like
        Points in the steel plane, metres (e.g. ``Preprocessed.xy``).
    config : SegmentationConfig, optional
        Rule and parameters; defaults to ``SegmentationConfig()`` (geometric rule).
    view : shapely Polygon or MultiPolygon, optional
        The region seen (a camera's view footprint, the known part of a map) in the frame of
        the points. Where the steel meets its edge the frame cut it: the geometric rule runs
        bars on to the edge and makes no bar of the cut tip of one (see
        :func:`bridgenav.strip_rule.segment_strips`). None: everything seen. The paper's
        rule ignores it.

    Returns
    -------
    Segmentation
        Labels per point and per cell, kinds, bar axes, neighbours, scores.

    Raises
    ------
    InvalidInputError
        Points not (N, 2), empty or non-finite; a view that is not a non-empty polygon.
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
    xy = check_xy(points_xy)
    seen = None if view is None else check_view(view)
    spread = np.linalg.eigvalsh(np.cov(xy.T)) if xy.shape[0] > 2 else np.zeros(2)
    if np.sqrt(max(spread[0], 0.0)) < cfg.min_width_m / 8:
        raise SegmentationError(
            f"the points lie on one line (spread across it {np.sqrt(max(spread[0], 0.0)):.4f} m); "
            "a bar needs a width"
        )
    spacing = point_spacing_m(xy)
    grid, empty = _grid(xy, spacing, cfg)
    kept = float(grid.occupied.ravel()[grid.point_cell].mean())
    sparse = (
        f"the points are too sparse for the grid: {spacing:.3f} m between neighbours on the "
        f"plane, a {grid.cell_m:.3f} m grid cell ({empty:.0%} of its steel cells empty, "
        f"{1 - kept:.0%} of the points in isolated cells dropped)"
    )
    width = _flange_width(grid)
    too_little = width < cfg.min_width_m or grid.area_m2 < max(width, cfg.min_width_m) ** 2
    if too_little and (kept < MIN_KEPT_FRACTION or empty > MAX_EMPTY_FRACTION):
        raise SegmentationError(f"{sparse}; give a coarser cell (--cell) or a denser cloud")
    if width < cfg.min_width_m:
        raise SegmentationError(
            f"width test failed: the flange width estimate {width:.3f} m (twice the median "
            f"distance to the steel's edge along its middle) is below the minimum "
            f"{cfg.min_width_m} m (--min-width)"
        )
    if grid.area_m2 < max(width, cfg.min_width_m) ** 2:
        raise SegmentationError(
            f"too little steel to segment: {grid.area_m2:.3f} m^2 of cells, less than one "
            f"square of the flange width {width:.3f} m"
        )
    flat = grid.occupied_index
    centres = grid.cell_centres(flat)
    on_steel = grid.occupied.ravel()[grid.point_cell]
    if cfg.selection == "geometric":
        params = StripParams(grid.cell_m, cfg.min_width_m, cfg.max_width_m,
                             cfg.min_piece_length_m)
        in_view = None if seen is None else grid.cells_in(seen)
        part = segment_strips(grid, xy[on_steel], flange_width_m=width, params=params,
                              in_view=in_view)
        kinds, axes, edge_bias = list(part.kinds), list(part.axes), part.edge_bias_m
        cell_grid = grid.to_grid(flat, part.cell_labels)
        neighbours, degrees = _neighbours(grid, cell_grid, len(kinds), cfg.border_min_length_m)
        scores = {len(kinds): neighbour_ratio(degrees)}
    else:
        cell_grid, kinds, axes, neighbours, scores = _paper(grid, flat, centres, width, cfg)
        edge_bias = 0.5 * grid.cell_m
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
        spacing_m=spacing,
        empty_fraction=empty,
    )


# --------------------------------------------------------------------------------------------
# shared helpers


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
        if border_length_m(mids[s0:s1]) + grid.cell_m >= min_length_m:
            pairs.append((int(k // n), int(k % n)))
    for a, b in pairs:
        degrees[a] += 1
        degrees[b] += 1
    return pairs, degrees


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
        cell_grid = grid.to_grid(flat, lab)
        pairs, degrees = _neighbours(grid, cell_grid, k, cfg.border_min_length_m)
        scores[n_c] = neighbour_ratio(degrees, variant=variant)
        fits[n_c] = (cell_grid, pairs, degrees)
    best = max(scores, key=lambda n: (scores[n], -n))  # ties: the fewer clusters
    cell_grid, pairs, degrees = fits[best]
    lab = cell_grid.ravel()[flat]
    kinds: list[ClusterKind] = []
    axes: list[BarAxis | None] = []
    for k in range(int(lab.max()) + 1):
        axis, elong = principal_axis(centres[lab == k])
        # The paper: a cross area is compact and touches at least two bars.
        if degrees[k] >= 2 and elong < 1.6:
            kinds.append("junction")
            axes.append(None)
        else:
            kinds.append("bar")
            axes.append(axis)
    return cell_grid, kinds, axes, pairs, scores


def point_spacing_m(points_xy: ArrayLike, *, max_points: int = 20_000) -> float:
    """The median distance (metres) from a 2-D point to its nearest neighbour.

    On more than ``max_points`` points it is measured on an evenly spaced subset and scaled
    by ``sqrt(subset / all)`` (nearest-neighbour distances on a surface scale with one over
    the square root of the density). O(M log M) for the M points measured.
    """
    from scipy.spatial import cKDTree

    xy = check_xy(points_xy)
    if len(xy) < 2:
        return 0.0
    pick = xy if len(xy) <= max_points else xy[np.linspace(0, len(xy) - 1, max_points)
                                                .astype(np.intp)]
    d, _ = cKDTree(pick).query(pick, k=2)
    return float(np.median(d[:, 1]) * np.sqrt(len(pick) / len(xy)))


def _grid(
    xy: NDArray[np.float64], spacing: float, cfg: SegmentationConfig
) -> tuple[OccupancyGrid, float]:
    """The occupancy grid at the configured cell, or the first cell of the ladder (from the
    spacing up) with few enough empty steel cells and dropped points; and its empty
    fraction. The coarsest cell when none qualifies."""
    cells = (cfg.cell_m,) if cfg.cell_m is not None else tuple(
        c for c in CELL_LADDER_M if c >= spacing or c == CELL_LADDER_M[-1]
    )
    for c in cells:
        grid = rasterize(xy, cell_m=c, close_radius_cells=cfg.close_radius_cells)
        n_steel = max(int(grid.occupied.sum()), 1)
        empty = float((grid.occupied & (grid.counts == 0)).sum()) / n_steel
        kept = float(grid.occupied.ravel()[grid.point_cell].mean())
        if empty <= MAX_EMPTY_FRACTION and kept >= MIN_KEPT_FRACTION:
            break
    return grid, empty


def border_length_m(points_xy: ArrayLike) -> float:
    """The length of a border between two clusters: the extent (metres) of its points along
    their principal direction; 0 for fewer than two points. O(N).

    Shared by the neighbour relation of Algorithm 1 (on grid borders) and of Algorithm 2 (on
    polygon borders), so both measure ``l_b`` the same way.
    """
    pts = np.asarray(points_xy, dtype=np.float64)
    if pts.shape[0] < 2:
        return 0.0
    c = pts - pts.mean(axis=0)
    _, vecs = np.linalg.eigh(c.T @ c)
    t = c @ vecs[:, -1]
    return float(t.max() - t.min())
