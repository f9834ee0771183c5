"""Preprocessing of one depth frame: raw (N, 3) points to the 2-D points of the steel plane.

:func:`preprocess` runs the steps below in this order, each a public function too:

1. drop NaN/Inf points (an invalid depth pixel is NaN) and count them;
2. transform into the target frame (usually ``base_link``) with ``T_target_input``;
3. :func:`crop_box` (an axis-aligned box in the target frame);
4. :func:`voxel_downsample` (the centroid of each occupied voxel);
5. :func:`remove_statistical_outliers` (mean distance to the k nearest neighbours);
6. :func:`fit_plane` (RANSAC for the dominant plane, then least squares on its inliers);
7. projection of the plane's inliers to its 2-D coordinates.

The order is chosen for speed: steps 1–4 are O(N) passes over the raw ~4·10^5 points (plus
an O(N) radix sort), and everything after the voxel grid works on ~10^4 points. The k-d tree
of step 5 is the costliest step per point, which is why it runs after the voxel grid.

Default voxel size: 0.02 m. Perception downstream segments 2-D points of flanges 0.50–0.70 m
wide (25–35 voxels across) and needs their borders, not the sensor's 3–5 mm pixel spacing; a
centroid lies at most half a voxel inside a true edge, and averaging the ~25–45 raw points per
voxel of a 400k-point frame also cuts the depth noise. At 0.01 m the synthetic 400k-point
frame of ``bench/preprocess.py`` gave 5.7 times as many voxels (90 870 against 16 012) and
the outlier filter alone took 103 ms, beyond the whole 60 ms budget on the 2-core machine.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields
from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from bridgenav.errors import InvalidInputError, NoPlaneError
from bridgenav.transform import Transform

__all__ = [
    "OutlierFilter",
    "Plane",
    "PlaneFit",
    "PreprocessConfig",
    "Preprocessed",
    "Removed",
    "StepDurations",
    "VoxelGrid",
    "crop_box",
    "fit_plane",
    "preprocess",
    "remove_statistical_outliers",
    "voxel_downsample",
]

_INF: Final = math.inf
_PRESCORE_POINTS: Final = 128  # first RANSAC round: every hypothesis on this many points
_FINALISTS: Final = 32  # second round: the best this many, on score_points points
_EZ: Final = np.array([0.0, 0.0, 1.0])


def _freeze(obj: object, *names: str) -> None:
    for name in names:
        arr = np.array(getattr(obj, name))  # a private copy, so the caller's buffer stays free
        arr.flags.writeable = False
        object.__setattr__(obj, name, arr)


# ------------------------------------------------------------------------------------- results


@dataclass(frozen=True, slots=True)
class VoxelGrid:
    """Voxel-downsampled points.

    Attributes
    ----------
    points : (M, 3) float64
        Centroid of the input points in each occupied voxel, metres, ordered by voxel key.
    counts : (M,) int64
        Number of input points in each voxel; sums to the number of input points.
    voxel_m : float
        Edge of the cubic voxels. Voxels are centred on multiples of ``voxel_m``: voxel
        ``(i, j, k)`` spans ``[i - 1/2, i + 1/2) * voxel_m`` in x, and so on.
    """

    points: NDArray[np.float64]
    counts: NDArray[np.int64]
    voxel_m: float

    def __post_init__(self) -> None:
        _freeze(self, "points", "counts")


@dataclass(frozen=True, slots=True)
class OutlierFilter:
    """Result of :func:`remove_statistical_outliers`.

    Attributes
    ----------
    inliers : (M,) bool
        True for the points kept.
    mean_distance_m : (M,) float64
        Each point's mean distance to its k nearest neighbours.
    threshold_m : float
        ``mean + std_ratio * std`` of ``mean_distance_m``; points above it are outliers.
    """

    inliers: NDArray[np.bool_]
    mean_distance_m: NDArray[np.float64]
    threshold_m: float

    def __post_init__(self) -> None:
        _freeze(self, "inliers", "mean_distance_m")

    @property
    def n_outliers(self) -> int:
        return int(self.inliers.size - np.count_nonzero(self.inliers))


@dataclass(frozen=True, slots=True)
class Plane:
    """The plane ``normal · p = offset_m`` in the frame of the points it was fitted to.

    Attributes
    ----------
    normal : (3,) float64
        Unit normal, oriented to +z (``normal[2] >= 0``; a vertical plane's normal has its
        first non-zero component positive).
    offset_m : float
        Signed distance of the plane from the frame origin along ``normal``.
    n_inliers : int
        Points within the RANSAC distance of the plane.
    rms_m : float
        Root-mean-square point-to-plane distance of those inliers.
    """

    normal: NDArray[np.float64]
    offset_m: float
    n_inliers: int
    rms_m: float

    def __post_init__(self) -> None:
        _freeze(self, "normal")

    @property
    def tilt_deg(self) -> float:
        """Angle between the normal and +z, degrees (0 for a horizontal plane)."""
        return math.degrees(math.acos(min(1.0, abs(float(self.normal[2])))))

    def distance_m(self, points: ArrayLike) -> NDArray[np.float64]:
        """Signed distance (m) of (N, 3) points from the plane, positive on the normal's side."""
        return np.asarray(points, dtype=np.float64) @ self.normal - self.offset_m


@dataclass(frozen=True, slots=True)
class PlaneFit:
    """Result of :func:`fit_plane`.

    Attributes
    ----------
    plane : Plane
    inliers : (M,) bool
        Points within ``distance_m`` of the refined plane.
    inlier_fraction : float
        ``plane.n_inliers / M``.
    n_hypotheses : int
        Non-degenerate RANSAC hypotheses scored (sampled triples that were not collinear).
    """

    plane: Plane
    inliers: NDArray[np.bool_]
    inlier_fraction: float
    n_hypotheses: int

    def __post_init__(self) -> None:
        _freeze(self, "inliers")


@dataclass(frozen=True, slots=True)
class Removed:
    """How many points each step removed, and why.

    Attributes
    ----------
    non_finite : int
        Raw points with a NaN or Inf coordinate (invalid depth pixels).
    cropped : int
        Finite points outside the crop box.
    voxel_merged : int
        Points merged into another point of their voxel (points in the box minus voxels).
    outliers : int
        Voxel centroids removed by the statistical outlier filter.
    off_plane : int
        Remaining points farther than the RANSAC distance from the steel plane.
    """

    non_finite: int
    cropped: int
    voxel_merged: int
    outliers: int
    off_plane: int

    @property
    def total(self) -> int:
        return self.non_finite + self.cropped + self.voxel_merged + self.outliers + self.off_plane


@dataclass(frozen=True, slots=True)
class StepDurations:
    """Wall time of each step of one :func:`preprocess` call, seconds."""

    validate_transform_crop_s: float
    voxel_s: float
    outliers_s: float
    plane_s: float
    project_s: float

    @property
    def total_s(self) -> float:
        return sum(getattr(self, f.name) for f in fields(self))


@dataclass(frozen=True, slots=True)
class Preprocessed:
    """Result of :func:`preprocess`: the steel plane and its points, in 2-D and 3-D.

    Attributes
    ----------
    xy : (M, 2) float64
        The plane's inliers in the plane frame, metres. When ``level`` is True this is
        exactly ``points[:, :2]``.
    points : (M, 3) float64
        The same points (voxel centroids) in the target frame, metres.
    plane : Plane
        The steel plane in the target frame.
    T_plane_target : Transform
        Maps target-frame points into the plane frame, where the plane is ``z = 0``: the
        identity when ``level``, else the smallest rotation taking ``plane.normal`` to +z
        followed by a shift along z.
    level : bool
        True when the plane is within ``level_tolerance_deg`` of horizontal and within
        ``level_offset_m`` of ``z = 0`` in the target frame, so 2-D results are target x, y.
    n_input : int
        Points given, NaN included.
    removed : Removed
        Counts per step; ``n_input - removed.total == len(xy)``.
    durations : StepDurations
    """

    xy: NDArray[np.float64]
    points: NDArray[np.float64]
    plane: Plane
    T_plane_target: Transform
    level: bool
    n_input: int
    removed: Removed
    durations: StepDurations = field(compare=False)

    def __post_init__(self) -> None:
        _freeze(self, "xy", "points")

    @property
    def T_target_plane(self) -> Transform:
        """Maps plane-frame points back into the target frame."""
        return self.T_plane_target.inverse()

    def to_target(self, xy: ArrayLike) -> NDArray[np.float64]:
        """Map (K, 2) plane coordinates (m) to (K, 3) target-frame points on the plane."""
        q = np.asarray(xy, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] != 2:
            raise InvalidInputError(f"xy must have shape (K, 2), got {q.shape}")
        return self.T_target_plane.apply(np.column_stack([q, np.zeros(len(q))]))


# -------------------------------------------------------------------------------------- config


@dataclass(frozen=True, slots=True)
class PreprocessConfig:
    """Options of :func:`preprocess`; every distance in metres, in the target frame.

    Attributes
    ----------
    crop_min_m, crop_max_m : (3,) float
        Corners of the crop box; infinite bounds (the default) crop nothing on that axis.
    voxel_m : float
        Voxel edge (0.02 m: see the module notes).
    outlier_neighbours : int
        k of the statistical outlier filter.
    outlier_std_ratio : float
        A point is an outlier when its mean k-NN distance exceeds mean + ratio * std.
    plane_distance_m : float
        RANSAC inlier distance. Voxel centroids of a depth camera's steel surface lie within
        a few mm of it at 1–3 m; 0.02 m keeps them and still rejects a parallel surface a
        flange thickness below.
    plane_hypotheses : int
        RANSAC hypotheses, all scored at once. 2048 draw a triple of plane points with
        probability 1 - 7e-8 when the plane holds 20 % of the points.
    plane_score_points : int
        Subsample on which the 32 best hypotheses of a first round (on 128 points) are scored
        again to pick the winner.
    plane_refine_iterations : int
        Least-squares refits on the inliers after RANSAC.
    min_plane_fraction : float
        The plane must hold at least this fraction of the points after outlier removal...
    min_plane_points : int
        ...and at least this many, or :class:`~bridgenav.errors.NoPlaneError` is raised.
    level_tolerance_deg, level_offset_m : float
        When the plane is this close to ``z = 0`` of the target frame, its 2-D coordinates
        are the target x, y exactly (see :attr:`Preprocessed.level`).
    seed : int
        Seed of the RANSAC sampling; the same seed gives the same result.
    """

    crop_min_m: tuple[float, float, float] = (-_INF, -_INF, -_INF)
    crop_max_m: tuple[float, float, float] = (_INF, _INF, _INF)
    voxel_m: float = 0.02
    outlier_neighbours: int = 8
    outlier_std_ratio: float = 2.0
    plane_distance_m: float = 0.02
    plane_hypotheses: int = 2048
    plane_score_points: int = 2048
    plane_refine_iterations: int = 3
    min_plane_fraction: float = 0.2
    min_plane_points: int = 50
    level_tolerance_deg: float = 2.0
    level_offset_m: float = 0.05
    seed: int = 0

    def __post_init__(self) -> None:
        lo, hi = _check_box(self.crop_min_m, self.crop_max_m)
        object.__setattr__(self, "crop_min_m", lo)
        object.__setattr__(self, "crop_max_m", hi)
        _check_positive("voxel_m", self.voxel_m)
        _check_positive("outlier_std_ratio", self.outlier_std_ratio)
        _check_positive("plane_distance_m", self.plane_distance_m)
        _check_positive("level_offset_m", self.level_offset_m, allow_zero=True)
        _check_positive("level_tolerance_deg", self.level_tolerance_deg, allow_zero=True)
        for name in ("outlier_neighbours", "plane_hypotheses", "plane_score_points"):
            _check_count(name, getattr(self, name), minimum=1)
        _check_count("plane_refine_iterations", self.plane_refine_iterations, minimum=0)
        _check_count("min_plane_points", self.min_plane_points, minimum=3)
        _check_count("seed", self.seed, minimum=0)
        if not 0.0 <= self.min_plane_fraction <= 1.0:
            raise InvalidInputError(
                f"min_plane_fraction must lie in [0, 1], got {self.min_plane_fraction!r}"
            )


def _check_positive(name: str, value: float, *, allow_zero: bool = False) -> None:
    ok = isinstance(value, int | float) and math.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise InvalidInputError(f"{name} must be a finite number {bound}, got {value!r}")


def _check_count(name: str, value: int, *, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise InvalidInputError(f"{name} must be an integer >= {minimum}, got {value!r}")


def _check_box(lo: ArrayLike, hi: ArrayLike) -> tuple[tuple[float, ...], tuple[float, ...]]:
    try:
        a = np.asarray(lo, dtype=np.float64).reshape(-1)
        b = np.asarray(hi, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as err:
        raise InvalidInputError(f"crop box corners must be 3 numbers each: {err}") from err
    if a.shape != (3,) or b.shape != (3,) or np.isnan(a).any() or np.isnan(b).any():
        raise InvalidInputError(f"crop box corners must be 3 numbers each, got {lo!r}, {hi!r}")
    if (a > b).any():
        raise InvalidInputError(f"crop box min {a.tolist()} exceeds max {b.tolist()}")
    return tuple(map(float, a)), tuple(map(float, b))


def _check_points(points: ArrayLike, *, name: str = "points") -> NDArray[np.floating]:
    """(N, 3) real array (float32 kept, other reals as float64), N >= 1; NaN allowed."""
    try:
        arr = np.asarray(points)
    except (TypeError, ValueError) as err:
        raise InvalidInputError(f"{name} must be an (N, 3) array of numbers: {err}") from err
    if arr.ndim != 2 or arr.shape[1] != 3:
        hint = "; pass points[:, :3] to use the first three columns as x, y, z" if (
            arr.ndim == 2 and arr.shape[1] > 3
        ) else ""
        raise InvalidInputError(f"{name} must have shape (N, 3), got {arr.shape}{hint}")
    if arr.dtype.kind not in "fiu" or arr.dtype.itemsize > 8:
        raise InvalidInputError(f"{name} must be real numbers, got dtype {arr.dtype}")
    if len(arr) == 0:
        raise InvalidInputError(f"{name} is an empty cloud (0 points)")
    return arr if arr.dtype in (np.float32, np.float64) else arr.astype(np.float64)


def _check_finite(arr: NDArray[np.floating], name: str) -> None:
    if not np.isfinite(arr).all():
        bad = int(np.count_nonzero(~np.isfinite(arr).all(axis=1)))
        raise InvalidInputError(
            f"{name} holds {bad} points with NaN or Inf; drop them first (preprocess does)"
        )


# --------------------------------------------------------------------------------------- steps


def crop_box(points: ArrayLike, *, min_m: ArrayLike, max_m: ArrayLike) -> NDArray[np.bool_]:
    """Which points lie inside an axis-aligned box (bounds inclusive). O(N).

    Parameters
    ----------
    points : (N, 3) real
        Metres. NaN points are never inside.
    min_m, max_m : (3,) float
        Box corners; infinite bounds leave that side open.

    Returns
    -------
    (N,) bool

    Raises
    ------
    InvalidInputError
        Bad shapes, an empty cloud, or ``min_m > max_m`` on some axis.

    Examples
    --------
    >>> crop_box([[0, 0, 0], [2, 0, 0]], min_m=(-1, -1, -1), max_m=(1, 1, 1)).tolist()
    [True, False]
    """
    p = _check_points(points)
    lo, hi = _check_box(min_m, max_m)
    q = np.ascontiguousarray(p.T)
    return _crop_soa(q, lo, hi, np.isfinite(q).all(axis=0))


def _crop_soa(
    q: NDArray[np.floating], lo: tuple[float, ...], hi: tuple[float, ...], mask: NDArray[np.bool_]
) -> NDArray[np.bool_]:
    """AND ``mask`` in place with the box test on (3, N) coordinates; open sides cost nothing."""
    for axis in range(3):
        if lo[axis] > -_INF:
            mask &= q[axis] >= lo[axis]
        if hi[axis] < _INF:
            mask &= q[axis] <= hi[axis]
    return mask


def voxel_downsample(points: ArrayLike, *, voxel_m: float = 0.02) -> VoxelGrid:
    """Replace the points in each occupied voxel by their centroid.

    Parameters
    ----------
    points : (N, 3) real, finite
        Metres.
    voxel_m : float
        Voxel edge. The grid is centred on the origin (voxel centres at multiples of
        ``voxel_m``), so results do not depend on the cloud's extent, and a level plane at
        ``z = 0`` falls inside one layer of voxels instead of straddling two.

    Returns
    -------
    VoxelGrid

    Raises
    ------
    InvalidInputError
        Bad shape, an empty cloud, NaN/Inf points, ``voxel_m <= 0``, or a cloud so large
        for ``voxel_m`` that the voxel keys do not fit 63 bits.

    Notes
    -----
    Integer voxel keys are sorted with an LSD radix sort (stable 16-bit ``argsort`` passes,
    O(N) each, about three times faster than a comparison sort of 4·10^5 keys here); each
    run of equal keys is one voxel and ``np.add.reduceat`` sums its coordinates in float64.
    When consecutive points often share a voxel (a depth image in pixel order), those runs
    are summed first and only one key per run is sorted, which halves the time.

    Examples
    --------
    >>> g = voxel_downsample([[0.01, 0, 0], [0.03, 0, 0], [0.5, 0, 0]], voxel_m=0.1)
    >>> g.points[:, 0].round(3).tolist(), g.counts.tolist()
    ([0.02, 0.5], [2, 1])
    """
    p = _check_points(points)
    _check_finite(p, "points")
    _check_positive("voxel_m", voxel_m)
    centroids, counts = _voxel_soa(np.ascontiguousarray(p.T), float(voxel_m))
    return VoxelGrid(centroids, counts, float(voxel_m))


def _voxel_soa(
    q: NDArray[np.floating], voxel_m: float
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Voxel centroids and counts of finite (3, N) coordinates, N >= 1."""
    key, bits = _voxel_keys(q, voxel_m)
    n = len(key)
    run_start = np.empty(n, dtype=bool)
    run_start[0] = True
    np.not_equal(key[1:], key[:-1], out=run_start[1:])
    starts = np.flatnonzero(run_start)
    counts: NDArray[np.int64] | None = None
    sums: NDArray[np.floating] = q
    if len(starts) <= n // 2:
        # A depth camera's points come in pixel order, and neighbouring pixels of a row
        # mostly share a voxel: summing those runs first leaves far fewer keys to sort.
        sums = np.stack([np.add.reduceat(q[a], starts, dtype=np.float64) for a in range(3)])
        counts = np.diff(np.append(starts, n))
        key = key[starts]
    order = _radix_argsort(key, bits)
    sorted_key = key[order]
    first = np.empty(len(key), dtype=bool)
    first[0] = True
    np.not_equal(sorted_key[1:], sorted_key[:-1], out=first[1:])
    starts = np.flatnonzero(first)
    if counts is None:
        counts = np.diff(np.append(starts, len(key)))
    else:
        counts = np.add.reduceat(counts[order], starts)
    centroids = np.empty((len(starts), 3), dtype=np.float64)
    for axis in range(3):
        centroids[:, axis] = np.add.reduceat(sums[axis][order], starts, dtype=np.float64)
    centroids /= counts[:, None]
    return centroids, counts.astype(np.int64, copy=False)


def _voxel_keys(
    q: NDArray[np.floating], voxel_m: float
) -> tuple[NDArray[np.unsignedinteger], int]:
    """One integer key per point (x fastest, then y, then z) and the number of key bits."""
    cell = q * q.dtype.type(1.0 / voxel_m)
    cell += q.dtype.type(0.5)  # voxels centred on multiples of voxel_m
    np.floor(cell, out=cell)
    lo = cell.min(axis=1)
    span = cell.max(axis=1) - lo + 1.0
    n_keys = float(span[0]) * float(span[1]) * float(span[2])
    if n_keys > 2.0**63:
        extent = (span * voxel_m).round(1).tolist()
        raise InvalidInputError(
            f"cloud spans {extent} m: too many {voxel_m} m voxels to index; crop it first"
        )
    bits = max(1, math.ceil(math.log2(n_keys))) if n_keys > 1 else 1
    kind = np.uint32 if bits <= 32 else np.uint64
    cell -= lo[:, None]
    idx = cell.astype(kind)
    key = idx[2] * kind(span[1])
    key += idx[1]
    key *= kind(span[0])
    key += idx[0]
    return key, bits


def _radix_argsort(key: NDArray[np.unsignedinteger], bits: int) -> NDArray[np.intp]:
    """Stable argsort of unsigned keys < 2**bits by 16-bit LSD radix passes."""
    order = np.argsort(key.astype(np.uint16), kind="stable")  # stable uint16 sort is radix
    for shift in range(16, bits, 16):
        digit = (key[order] >> key.dtype.type(shift)).astype(np.uint16)
        order = order[np.argsort(digit, kind="stable")]
    return order


def remove_statistical_outliers(
    points: ArrayLike, *, neighbours: int = 8, std_ratio: float = 2.0
) -> OutlierFilter:
    """Flag points whose mean distance to their k nearest neighbours is unusually large.

    Parameters
    ----------
    points : (M, 3) real, finite, M > ``neighbours``
    neighbours : int
        k (the point itself is not counted).
    std_ratio : float
        Points with mean k-NN distance above ``mean + std_ratio * std`` (over all points) are
        outliers, as in PCL's ``StatisticalOutlierRemoval``.

    Returns
    -------
    OutlierFilter

    Raises
    ------
    InvalidInputError
        Bad shape, NaN/Inf, ``neighbours`` < 1 or >= M, ``std_ratio`` <= 0.

    Notes
    -----
    One ``scipy.spatial.cKDTree`` query for all points, on every core: O(M k log M).

    Examples
    --------
    >>> grid = np.stack(np.meshgrid(np.arange(10), np.arange(10), [0]), -1).reshape(-1, 3)
    >>> f = remove_statistical_outliers(np.vstack([grid, [[50, 50, 50]]]), neighbours=4)
    >>> f.n_outliers, bool(f.inliers[-1])
    (1, False)
    """
    p = _check_points(points).astype(np.float64, copy=False)
    _check_finite(p, "points")
    _check_count("neighbours", neighbours, minimum=1)
    _check_positive("std_ratio", std_ratio)
    if neighbours >= len(p):
        raise InvalidInputError(f"neighbours={neighbours} needs more than {len(p)} points")
    return _statistical_outliers(p, int(neighbours), float(std_ratio))


def _statistical_outliers(p: NDArray[np.float64], k: int, std_ratio: float) -> OutlierFilter:
    tree = cKDTree(p, balanced_tree=False, compact_nodes=False)  # ~3x faster to build
    dist, _ = tree.query(p, k=k + 1, workers=-1)
    mean_d = dist[:, 1:].mean(axis=1)  # column 0 is the point itself
    threshold = float(mean_d.mean() + std_ratio * mean_d.std())
    return OutlierFilter(mean_d <= threshold, mean_d, threshold)


def fit_plane(
    points: ArrayLike,
    *,
    distance_m: float = 0.02,
    hypotheses: int = 2048,
    score_points: int = 2048,
    refine_iterations: int = 3,
    min_fraction: float = 0.2,
    min_points: int = 50,
    seed: int | np.random.Generator = 0,
) -> PlaneFit:
    """Fit the dominant plane of a cloud, in any orientation, by RANSAC and least squares.

    Parameters
    ----------
    points : (M, 3) real, finite
        Metres.
    distance_m : float
        Inlier distance from the plane.
    hypotheses : int
        Planes through random point triples, all scored at once.
    score_points : int
        The 32 best hypotheses on a first subsample of 128 points are scored again on a
        subsample of this many points (all of them if fewer) to pick the best.
    refine_iterations : int
        Least-squares refits (plane through the inliers' centroid, normal = direction of
        least variance), each followed by a new inlier set; stops early when it is stable.
    min_fraction, min_points : float, int
        The plane must hold at least this fraction of the points and this many points.
    seed : int or numpy.random.Generator
        Randomness of the sampling; the same seed gives the same plane.

    Returns
    -------
    PlaneFit
        With the normal oriented to +z (see :class:`Plane`).

    Raises
    ------
    InvalidInputError
        Bad shape, an empty cloud, NaN/Inf, or bad options.
    NoPlaneError
        Fewer than ``min_points`` points, all points collinear, or the best plane holds too
        few of them (an isotropic noise ball, scattered points).

    Notes
    -----
    Scoring is one matrix product: |S N^T - d| for an (s, 3) subsample S and the (h, 3)
    hypothesis normals N, counted against ``distance_m`` — O(s h) work with no Python loop.
    It runs twice, as in preemptive RANSAC: every hypothesis on 128 points (a true plane's
    hypotheses stand out by far already), then the 32 best on ``score_points`` points. That
    scores 2048 hypotheses for the price of ~300 on a single large subsample. The winner is
    refined on all M points: O(M) per refit.

    Examples
    --------
    >>> rng = np.random.default_rng(1)
    >>> xy = rng.uniform(-1, 1, (500, 2))
    >>> pts = np.column_stack([xy, 0.5 + 0.1 * xy[:, 0] + rng.normal(0, 0.002, 500)])
    >>> fit = fit_plane(pts)
    >>> round(fit.plane.tilt_deg, 1), fit.plane.n_inliers
    (5.7, 500)
    """
    p = _check_points(points).astype(np.float64, copy=False)
    _check_finite(p, "points")
    _check_positive("distance_m", distance_m)
    for name, value in (("hypotheses", hypotheses), ("score_points", score_points)):
        _check_count(name, value, minimum=1)
    _check_count("refine_iterations", refine_iterations, minimum=0)
    _check_count("min_points", min_points, minimum=3)
    if not 0.0 <= min_fraction <= 1.0:
        raise InvalidInputError(f"min_fraction must lie in [0, 1], got {min_fraction!r}")
    return _fit_plane(
        p, float(distance_m), int(hypotheses), int(score_points), int(refine_iterations),
        float(min_fraction), int(min_points), np.random.default_rng(seed),
    )  # fmt: skip


def _fit_plane(
    p: NDArray[np.float64],
    distance_m: float,
    hypotheses: int,
    score_points: int,
    refine_iterations: int,
    min_fraction: float,
    min_points: int,
    rng: np.random.Generator,
) -> PlaneFit:
    m = len(p)
    if m < min_points:
        raise NoPlaneError(f"{m} points left; a plane needs at least {min_points}")
    centre = p.mean(axis=0)
    pc = p - centre  # offsets relative to the centroid keep the products well conditioned

    tri = rng.integers(0, m, size=(hypotheses, 3))
    a = pc[tri[:, 0]]
    normals = np.cross(pc[tri[:, 1]] - a, pc[tri[:, 2]] - a)
    area2 = np.linalg.norm(normals, axis=1)
    scale2 = float(np.square(pc).sum(axis=1).max())
    ok = area2 > 1e-9 * scale2
    if not ok.any():
        raise NoPlaneError(f"all {m} points are collinear or coincident: no plane")
    normals = normals[ok] / area2[ok, None]
    offsets = np.einsum("ij,ij->i", normals, a[ok])

    first = _count_within(_subsample(pc, _PRESCORE_POINTS, rng), normals, offsets, distance_m)
    finalists = np.argsort(-first, kind="stable")[:_FINALISTS]
    final = _count_within(
        _subsample(pc, score_points, rng), normals[finalists], offsets[finalists], distance_m
    )
    best = int(finalists[int(np.argmax(final))])
    normal, offset = normals[best], float(offsets[best])

    inliers = np.abs(pc @ normal - offset) <= distance_m
    for _ in range(refine_iterations):
        if np.count_nonzero(inliers) < 3:
            break
        q = pc[inliers]
        mean = q.mean(axis=0)
        _, vecs = np.linalg.eigh((q - mean).T @ (q - mean))
        normal = vecs[:, 0]
        offset = float(normal @ mean)
        refined = np.abs(pc @ normal - offset) <= distance_m
        stable = np.array_equal(refined, inliers)
        inliers = refined
        if stable:
            break

    n_in = int(np.count_nonzero(inliers))
    fraction = n_in / m
    if n_in < min_points or fraction < min_fraction:
        raise NoPlaneError(
            f"no dominant plane: the best plane holds {n_in} of {m} points ({fraction:.1%}) "
            f"within {distance_m} m; at least {min_points} points and {min_fraction:.0%} needed"
        )
    sign = _orientation(normal)
    normal, offset = sign * normal, sign * offset
    rms = float(np.sqrt(np.mean(np.square(pc[inliers] @ normal - offset))))
    plane = Plane(normal / np.linalg.norm(normal), offset + float(normal @ centre), n_in, rms)
    return PlaneFit(plane, inliers, fraction, int(np.count_nonzero(ok)))


def _subsample(pc: NDArray[np.float64], n: int, rng: np.random.Generator) -> NDArray[np.float32]:
    pick = pc if len(pc) <= n else pc[rng.choice(len(pc), size=n, replace=False)]
    return pick.astype(np.float32)


def _count_within(
    sample: NDArray[np.float32], normals: NDArray[np.float64], offsets: NDArray[np.float64],
    distance_m: float,
) -> NDArray[np.intp]:
    """For each plane, how many sample points lie within ``distance_m`` of it."""
    # einsum, not BLAS: a threaded BLAS product this small waits for the second core; on the
    # busy shared 2-core machine its median for 1024 x 512 was 7.1 ms against einsum's 2.5 ms.
    resid = np.einsum("ij,kj->ik", sample, normals.astype(np.float32))
    resid -= offsets.astype(np.float32)
    return np.count_nonzero(np.abs(resid) <= distance_m, axis=0)


def _orientation(normal: NDArray[np.float64]) -> float:
    """+1 or -1 so that the normal points to +z (ties: first non-zero component positive)."""
    for c in (normal[2], normal[0], normal[1]):
        if abs(c) > 1e-12:
            return 1.0 if c > 0 else -1.0
    return 1.0


def _plane_frame(plane: Plane, config: PreprocessConfig) -> tuple[Transform, bool]:
    """``T_plane_target``: identity for a level plane, else the minimal rotation onto z = 0."""
    if plane.tilt_deg <= config.level_tolerance_deg and abs(plane.offset_m) <= (
        config.level_offset_m
    ):
        return Transform.identity(), True
    n = plane.normal  # n[2] >= 0, so the rotation angle is at most 90 degrees
    axis = np.cross(n, _EZ)  # sin(angle) * unit axis
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    rot = np.eye(3) + k + (k @ k) / (1.0 + n[2])  # Rodrigues, with cos(angle) = n[2]
    return Transform(rot, -plane.offset_m * _EZ), False


# -------------------------------------------------------------------------------------- public


def preprocess(
    points: ArrayLike,
    *,
    transform: Transform | None = None,
    config: PreprocessConfig = PreprocessConfig(),  # frozen, so one shared default is safe
) -> Preprocessed:
    """Turn one raw depth frame into the 2-D points of the steel plane.

    Parameters
    ----------
    points : (N, 3) real
        Raw points in the input frame (usually ``camera``), metres; NaN/Inf points (invalid
        pixels) are dropped and counted. Clouds with more columns (x, y, z, intensity) are
        rejected rather than guessed at: pass ``points[:, :3]``.
    transform : Transform, optional
        ``T_target_input``, e.g. ``T_base_link_camera``; ``None`` keeps the input frame.
    config : PreprocessConfig

    Returns
    -------
    Preprocessed
        The plane and its inliers in the target frame, their 2-D coordinates, the counts
        of what each step removed, and the time each step took.

    Raises
    ------
    InvalidInputError
        Not an (N, 3) real array, an empty cloud, every point NaN/Inf, or ``transform`` not a
        :class:`~bridgenav.transform.Transform`.
    NoPlaneError
        No point in the crop box, too few voxels left, or no dominant plane.

    Notes
    -----
    O(N) for the steps on raw points (with a radix sort) plus O(M log M) on the M voxels;
    see the module notes for the order of the steps and the default voxel size.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> flat = np.column_stack([rng.uniform(0, 2, (20000, 2)), rng.normal(0, 0.002, 20000)])
    >>> out = preprocess(flat)
    >>> out.level, out.xy.shape[1], bool(np.array_equal(out.xy, out.points[:, :2]))
    (True, 2, True)
    """
    t0 = time.perf_counter()
    p = _check_points(points)
    if transform is not None and not isinstance(transform, Transform):
        raise InvalidInputError(
            f"transform must be a bridgenav.transform.Transform, got {type(transform).__name__}"
        )
    if not isinstance(config, PreprocessConfig):
        raise InvalidInputError(f"config must be a PreprocessConfig, got {type(config)}")
    n_input = len(p)
    q = np.ascontiguousarray(p.T)  # (3, N): coordinates in rows, so every pass is contiguous
    finite = np.isfinite(q).all(axis=0)
    n_finite = int(np.count_nonzero(finite))
    if n_finite == 0:
        raise InvalidInputError(f"every one of the {n_input} points is NaN or Inf")
    if transform is not None:
        # einsum, not BLAS (R @ q): threaded BLAS stalls when the other core is busy; on the
        # shared 2-core machine its median for 400k points was 13.9 ms against einsum's 1.6 ms.
        q = np.einsum("ij,jn->in", transform.rotation.astype(q.dtype), q)
        q += transform.translation.astype(q.dtype)[:, None]
    keep = _crop_soa(q, config.crop_min_m, config.crop_max_m, finite)
    n_box = int(np.count_nonzero(keep))
    if n_box == 0:
        raise NoPlaneError(
            f"no point inside the crop box {config.crop_min_m}..{config.crop_max_m} m "
            f"({n_finite} finite points)"
        )
    if n_box < n_input:
        q = q.compress(keep, axis=1)
    t1 = time.perf_counter()

    voxels, _ = _voxel_soa(q, config.voxel_m)
    m = len(voxels)
    need = max(config.min_plane_points, config.outlier_neighbours + 1)
    if m < need:
        raise NoPlaneError(
            f"only {m} voxels of {config.voxel_m} m remain from {n_box} points; need {need}"
        )
    t2 = time.perf_counter()

    outl = _statistical_outliers(voxels, config.outlier_neighbours, config.outlier_std_ratio)
    kept = voxels[outl.inliers]
    t3 = time.perf_counter()

    fit = _fit_plane(
        kept, config.plane_distance_m, config.plane_hypotheses, config.plane_score_points,
        config.plane_refine_iterations, config.min_plane_fraction, config.min_plane_points,
        np.random.default_rng(config.seed),
    )  # fmt: skip
    on_plane = kept[fit.inliers]
    t4 = time.perf_counter()

    T_plane_target, level = _plane_frame(fit.plane, config)
    xy = on_plane[:, :2].copy() if level else T_plane_target.apply(on_plane)[:, :2]
    t5 = time.perf_counter()

    removed = Removed(
        non_finite=n_input - n_finite,
        cropped=n_finite - n_box,
        voxel_merged=n_box - m,
        outliers=outl.n_outliers,
        off_plane=len(kept) - len(on_plane),
    )
    durations = StepDurations(t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)
    return Preprocessed(
        xy, on_plane, fit.plane, T_plane_target, level, n_input, removed, durations
    )
