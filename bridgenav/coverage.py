"""Which parts of a structure an executed path has inspected (DESIGN.md, "The robot").

Words, as used across bridgenav: a **bar** is a steel member, a cluster of kind ``"bar"``
named by its cluster id (``MissionGoalMsg.inspected_bars``, ``MissionStatusMsg.coverage``,
:class:`bridgenav.executive.BarState` all count bars). Its centreline is the chain of structure
graph edges whose ``edge.cluster`` is that id (a perceived bar runs end -> centre -> border),
so one bar is one or more **segments**: the straight centreline of one graph edge. This module
judges segments; a bar is inspected when every one of its segments is.

A segment is *inspected* when the robot's reference point has travelled along it: every
point of it farther than ``end_margin_m`` (:data:`END_MARGIN_M`, 0.3 m) from a free end lies
within ``tolerance_m`` (:data:`TOLERANCE_M`, 0.1 m) of the executed path. Only free ends are
trimmed: the last 0.3 m before a free end cannot be crossed by the robot's body (its front
foot would overhang), while an end at a junction is reachable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from bridgenav.errors import InvalidInputError
from bridgenav.structure_graph import StructureGraph

__all__ = [
    "END_MARGIN_M",
    "TOLERANCE_M",
    "Coverage",
    "Segments",
    "inspected_segments",
    "segments_from_graph",
]

#: How close the executed path must pass to every inspectable centreline point (m).
TOLERANCE_M = 0.1
#: Length of a centreline, at each free end, that need not be travelled (m).
END_MARGIN_M = 0.3


@dataclass(frozen=True, slots=True)
class Segments:
    """Centreline segments in ``map``, one per structure graph edge.

    Attributes
    ----------
    segments : (K, 2, 2) float64, read-only: ``segments[k] = [[x0, y0], [x1, y1]]`` metres.
    free_ends : (K, 2) bool, read-only: whether each endpoint is a free end.
    edge_ids : (K,) int64, read-only: the graph edge of each segment (or 0..K-1).
    """

    segments: NDArray[np.float64]
    free_ends: NDArray[np.bool_]
    edge_ids: NDArray[np.int64]

    def __post_init__(self) -> None:
        for a in (self.segments, self.free_ends, self.edge_ids):
            a.flags.writeable = False


@dataclass(frozen=True, slots=True)
class Coverage:
    """Result of :func:`inspected_segments`.

    Attributes
    ----------
    inspected : (K,) bool, read-only: the segment meets the inspection rule.
    covered_fraction : (K,) float64, read-only: share of the segment's inspectable centreline
        (samples) within the tolerance of the path; 1.0 when nothing is left to inspect.
    edge_ids : (K,) int64, read-only.
    tolerance_m, end_margin_m : the rule's parameters.
    """

    inspected: NDArray[np.bool_]
    covered_fraction: NDArray[np.float64]
    edge_ids: NDArray[np.int64]
    tolerance_m: float
    end_margin_m: float

    def __post_init__(self) -> None:
        for a in (self.inspected, self.covered_fraction, self.edge_ids):
            a.flags.writeable = False

    @property
    def all_inspected(self) -> bool:
        return bool(self.inspected.all())


def segments_from_graph(graph: StructureGraph) -> Segments:
    """The centreline segments of a structure graph, one per edge; a vertex of degree 1 is a
    free end.

    Raises
    ------
    InvalidInputError
        When ``graph`` is not a :class:`StructureGraph`.

    Examples
    --------
    >>> g = StructureGraph.from_edges({0: (0.0, 0.0), 1: (1.0, 0.0), 2: (0.0, 1.0)},
    ...                               [(0, 1), (0, 2)])
    >>> segments_from_graph(g).free_ends.tolist()
    [[False, True], [False, True]]
    """
    if not isinstance(graph, StructureGraph):
        raise InvalidInputError(f"graph must be a StructureGraph, got {type(graph).__name__}")
    degree: dict[int, int] = {}
    for e in graph.edges:
        degree[e.u] = degree.get(e.u, 0) + 1
        degree[e.v] = degree.get(e.v, 0) + 1
    seg = np.array(
        [[(graph.vertex(e.u).x_m, graph.vertex(e.u).y_m),
          (graph.vertex(e.v).x_m, graph.vertex(e.v).y_m)] for e in graph.edges],
        dtype=np.float64,
    ).reshape(-1, 2, 2)
    free = np.array([[degree[e.u] == 1, degree[e.v] == 1] for e in graph.edges],
                    dtype=bool).reshape(-1, 2)
    ids = np.array([e.id for e in graph.edges], dtype=np.int64)
    return Segments(seg, free, ids)


def inspected_segments(
    segments: Segments | ArrayLike,
    path_xy: ArrayLike,
    *,
    free_ends: ArrayLike | None = None,
    tolerance_m: float = TOLERANCE_M,
    end_margin_m: float = END_MARGIN_M,
    spacing_m: float = 0.005,
) -> Coverage:
    """Which centreline segments the executed path has inspected.

    Parameters
    ----------
    segments : Segments or (K, 2, 2) array_like
        Centreline segments (``map``, metres); with a plain array give ``free_ends``.
    path_xy : (N, 2) array_like
        The executed path of the robot's reference point (``map``), N >= 1.
    free_ends : (K, 2) array_like of bool, optional
        Which endpoints are free ends (only with a plain array; default: none).
    tolerance_m : float
        How close the path must pass to every inspectable centreline point.
    end_margin_m : float
        Length trimmed at each free end (points strictly farther than this are inspectable).
    spacing_m : float
        Sampling step along each centreline.

    Returns
    -------
    Coverage

    Raises
    ------
    InvalidInputError
        Malformed segments, path or parameters (NaN, wrong shapes, non-positive values).

    Notes
    -----
    Each centreline is sampled every ``spacing_m`` (both ends of the inspectable part
    included), and all samples are tested at once with ``shapely.dwithin`` against the path
    polyline: O(samples x log(path vertices)).

    Examples
    --------
    >>> bar = [[[0.0, 0.0], [2.0, 0.0]]]
    >>> cov = inspected_segments(bar, [[0.3, 0.05], [1.7, 0.05]], free_ends=[[True, True]])
    >>> cov.inspected.tolist(), cov.covered_fraction.round(3).tolist()
    ([True], [1.0])
    """
    if isinstance(segments, Segments):
        if free_ends is not None:
            raise InvalidInputError(
                "free_ends is given by the Segments object; do not pass it too")
        seg, free, ids = segments.segments, segments.free_ends, segments.edge_ids
    else:
        try:
            seg = np.asarray(segments, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise InvalidInputError(
                f"segments must be a numeric (K, 2, 2) array: {err}") from err
        if seg.ndim != 3 or seg.shape[1:] != (2, 2):
            raise InvalidInputError(f"segments must have shape (K, 2, 2), got {seg.shape}")
        free = (np.zeros((len(seg), 2), dtype=bool) if free_ends is None
                else np.asarray(free_ends, dtype=bool))
        if free.shape != (len(seg), 2):
            raise InvalidInputError(f"free_ends must have shape ({len(seg)}, 2), got {free.shape}")
        ids = np.arange(len(seg), dtype=np.int64)
    if not np.isfinite(seg).all():
        raise InvalidInputError("segments hold NaN or Inf")
    try:
        path = np.asarray(path_xy, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InvalidInputError(f"path_xy must be a numeric (N, 2) array: {err}") from err
    if path.ndim != 2 or path.shape[1] != 2 or len(path) < 1 or not np.isfinite(path).all():
        raise InvalidInputError(f"path_xy must be a finite (N, 2) array, N >= 1; got {path.shape}")
    for name, value in (("tolerance_m", tolerance_m), ("spacing_m", spacing_m)):
        if not (math.isfinite(value) and value > 0):
            raise InvalidInputError(f"{name} = {value!r}; expected a finite value > 0")
    if not (math.isfinite(end_margin_m) and end_margin_m >= 0):
        raise InvalidInputError(f"end_margin_m = {end_margin_m!r}; expected >= 0")

    line = shapely.points(path[0]) if len(path) == 1 else shapely.linestrings(path)
    shapely.prepare(line)
    length = np.hypot(*(seg[:, 1] - seg[:, 0]).T)
    # strictly farther than the margin: a hair inside the interval
    eps = 1e-9
    lo = np.where(free[:, 0], end_margin_m + eps, 0.0)
    hi = length - np.where(free[:, 1], end_margin_m + eps, 0.0)
    span = hi - lo
    n = np.where(span >= 0, np.ceil(np.maximum(span, 0) / spacing_m).astype(np.int64) + 1, 0)
    bar_of = np.repeat(np.arange(len(seg)), n)
    first = np.repeat(np.cumsum(n) - n, n)
    k = np.arange(n.sum()) - first
    s = lo[bar_of] + np.where(n[bar_of] > 1, span[bar_of] * k / np.maximum(n[bar_of] - 1, 1), 0)
    u = (seg[:, 1] - seg[:, 0]) / np.maximum(length, 1e-12)[:, None]
    pts = seg[bar_of, 0] + s[:, None] * u[bar_of]
    near = shapely.dwithin(line, shapely.points(pts), tolerance_m) if len(pts) else np.zeros(0)
    hits = np.bincount(bar_of, weights=near.astype(np.float64), minlength=len(seg))
    frac = np.where(n > 0, hits / np.maximum(n, 1), 1.0)
    inspected = np.where(n > 0, hits == n, True)
    return Coverage(inspected.astype(bool), frac.astype(np.float64), ids.copy(),
                    float(tolerance_m), float(end_margin_m))
