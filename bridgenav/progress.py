"""Inspection progress, geometric: which stretches of each bar the executed poses covered.

The executed poses in ``map`` are the record of what was inspected (DESIGN.md: "Progress is
geometric"). From them this module derives, for the centreline segments of any structure
graph, the arc-length spans already inspected, by the inspection rule of
:mod:`bridgenav.coverage`: a centreline point is inspected when the robot's reference point
passed within ``tolerance_m`` of it; the last ``end_margin_m`` before a free end need not be.
Because the record is poses and not bar ids, a new graph of the same steel (a fresh frame, a
bigger bridge graph, a restarted mission) gets its progress from the same poses and loses
nothing.

The record may have gaps: a mission that was down while the robot moved, or a pose stream
that stalled. Consecutive poses farther apart than ``max_step_m`` are not joined, so an
unrecorded stretch is never counted as inspected.

Also here: a bar's centreline as a polyline (:func:`bar_centrelines`) and the centrelines of
the bars finished in earlier frames (:class:`InspectionProgress`), which the executive
(:mod:`bridgenav.executive`) keeps per frame.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import networkx as nx
import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from bridgenav.coverage import END_MARGIN_M, TOLERANCE_M, Segments
from bridgenav.errors import InvalidInputError
from bridgenav.structure_graph import StructureGraph

__all__ = [
    "InspectionProgress",
    "Spans",
    "bar_centrelines",
    "executed_runs",
    "inspected_spans",
]


@dataclass(frozen=True, slots=True)
class Spans:
    """Inspected stretches of each centreline segment (result of :func:`inspected_spans`).

    Attributes
    ----------
    spans : tuple of (n_k, 2) float64, read-only, per segment: ``[s0, s1]`` arc lengths
        (metres from the segment's first point) of the inspected stretches, sorted, disjoint.
    inspectable : (K, 2) float64, read-only: ``[lo, hi]``, the part of each segment that must
        be inspected (free ends trimmed by the end margin); ``lo > hi`` when none.
    inspected : (K,) bool, read-only: every sample of the inspectable part is covered.
    fraction : (K,) float64, read-only: share of the inspectable part's samples covered (1.0
        when nothing is inspectable).
    edge_ids : (K,) int64, read-only: the graph edge of each segment.
    """

    spans: tuple[NDArray[np.float64], ...]
    inspectable: NDArray[np.float64]
    inspected: NDArray[np.bool_]
    fraction: NDArray[np.float64]
    edge_ids: NDArray[np.int64]

    def __post_init__(self) -> None:
        for a in (*self.spans, self.inspectable, self.inspected, self.fraction, self.edge_ids):
            a.flags.writeable = False

    def by_edge(self) -> dict[int, NDArray[np.float64]]:
        """Edge id -> its spans (the form :meth:`MissionStore.update` stores)."""
        return {int(e): s for e, s in zip(self.edge_ids, self.spans, strict=True)}


def executed_runs(poses: ArrayLike, *, max_step_m: float = 0.25) -> list[NDArray[np.float64]]:
    """Split executed poses into runs: consecutive poses at most ``max_step_m`` apart.

    Parameters
    ----------
    poses : (M, 2) or (M, 3) array_like
        Positions (or poses; yaw ignored) in ``map``, in the order executed.
    max_step_m : float
        Longest step between consecutive poses still taken as driven (at the 0.2 m/s speed
        limit and a pose rate of 10 Hz or more, real steps are under 2 cm).

    Returns
    -------
    list of (N_i, 2) float64 arrays, N_i >= 1, in order.

    Raises
    ------
    InvalidInputError
        Poses not a finite (M, 2|3) array, or ``max_step_m`` not > 0.

    Examples
    --------
    >>> [r.shape for r in executed_runs([[0, 0], [0.1, 0], [2, 0], [2.1, 0]])]
    [(2, 2), (2, 2)]
    """
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] not in (2, 3) or not np.isfinite(p).all():
        raise InvalidInputError(f"poses must be a finite (M, 2) or (M, 3) array, got {p.shape}")
    if not (math.isfinite(max_step_m) and max_step_m > 0):
        raise InvalidInputError(f"max_step_m = {max_step_m!r}; expected a finite value > 0")
    xy = p[:, :2]
    if len(xy) == 0:
        return []
    cut = np.flatnonzero(np.hypot(*np.diff(xy, axis=0).T) > max_step_m) + 1
    return np.split(xy, cut)


def inspected_spans(
    bars: Segments,
    poses: ArrayLike,
    *,
    tolerance_m: float = TOLERANCE_M,
    end_margin_m: float = END_MARGIN_M,
    spacing_m: float = 0.005,
    max_step_m: float = 0.25,
) -> Spans:
    """The stretches of each bar segment that the executed poses inspected.

    Parameters
    ----------
    bars : Segments
        Centreline segments in ``map`` (:func:`bridgenav.coverage.segments_from_graph`).
    poses : (M, 2) or (M, 3) array_like
        Executed poses in ``map``, in order (M may be 0).
    tolerance_m, end_margin_m, spacing_m : float
        The inspection rule and its sampling, as :func:`bridgenav.coverage.inspected_segments`.
    max_step_m : float
        Gaps in the record: see :func:`executed_runs`.

    Returns
    -------
    Spans
        With one run and no gap, ``inspected`` and ``fraction`` equal those of
        :func:`~bridgenav.coverage.inspected_segments` on the same poses.

    Raises
    ------
    InvalidInputError
        Malformed poses or non-positive parameters.

    Notes
    -----
    Each segment's inspectable part is sampled every ``spacing_m`` (ends included); all
    samples are tested at once with ``shapely.dwithin`` against the runs as one
    MultiLineString (a one-pose run is a point). A span joins consecutive covered samples.
    O(samples x log(poses)).

    Examples
    --------
    >>> from bridgenav.structure_graph import StructureGraph
    >>> from bridgenav.coverage import segments_from_graph
    >>> g = StructureGraph.from_edges({0: (0, 0), 1: (4, 0), 2: (4, 2)}, [(0, 1), (1, 2)])
    >>> x = np.r_[np.arange(0.5, 1.55, 0.05), np.arange(3.0, 4.05, 0.05)]  # a gap 1.5-3.0
    >>> sp = inspected_spans(segments_from_graph(g), np.column_stack([x, 0.05 + 0 * x]))
    >>> sp.spans[0].round(2).tolist(), sp.spans[1].round(2).tolist(), sp.inspected.tolist()
    ([[0.42, 1.59], [2.92, 4.0]], [[0.0, 0.15]], [False, False])
    """
    for name, value in (("tolerance_m", tolerance_m), ("spacing_m", spacing_m)):
        if not (math.isfinite(value) and value > 0):
            raise InvalidInputError(f"{name} = {value!r}; expected a finite value > 0")
    if not (math.isfinite(end_margin_m) and end_margin_m >= 0):
        raise InvalidInputError(f"end_margin_m = {end_margin_m!r}; expected >= 0")
    runs = executed_runs(poses, max_step_m=max_step_m)
    seg, free = bars.segments, bars.free_ends
    length = np.hypot(*(seg[:, 1] - seg[:, 0]).T)
    eps = 1e-9  # strictly farther than the margin, as coverage.inspected_segments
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
    if runs and len(pts):
        path = shapely.geometrycollections([shapely.points(r[0]) if len(r) == 1
                                            else shapely.linestrings(r) for r in runs])
        shapely.prepare(path)
        near = shapely.dwithin(path, shapely.points(pts), tolerance_m)
    else:
        near = np.zeros(len(pts), dtype=bool)
    hits = np.bincount(bar_of, weights=near.astype(np.float64), minlength=len(seg))
    fraction = np.where(n > 0, hits / np.maximum(n, 1), 1.0)
    inspected = np.where(n > 0, hits == n, True).astype(bool)
    # Spans: runs of covered samples within one segment.
    edges = np.diff(np.concatenate([[0], near.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    # A run of covered samples may straddle two segments: split it where the segment changes.
    cuts = np.flatnonzero(np.diff(bar_of) != 0)
    starts = np.sort(np.concatenate([starts, cuts[near[cuts] & near[cuts + 1]] + 1]))
    stops = np.sort(np.concatenate([stops, cuts[near[cuts] & near[cuts + 1]]]))
    owner = bar_of[starts] if len(starts) else np.zeros(0, np.int64)
    pairs = np.column_stack([s[starts], s[stops]]) if len(starts) else np.zeros((0, 2))
    spans = tuple(pairs[owner == i].copy() for i in range(len(seg)))
    return Spans(spans, np.column_stack([lo, hi]), inspected, fraction.astype(np.float64),
                 bars.edge_ids.copy())


def bar_centrelines(
    graph: StructureGraph, bars: Iterable[int]
) -> dict[int, NDArray[np.float64]]:
    """Each bar's centreline: the polyline of the graph edges along it, in ``map``.

    A perceived bar's edges run end -> centre -> border (or border -> centre -> border);
    chained in order they are the line the robot's reference point travels.

    Parameters
    ----------
    graph : StructureGraph
    bars : iterable of int
        Cluster ids of the bars.

    Returns
    -------
    dict bar id -> (K, 2) float64, read-only, K >= 2.

    Raises
    ------
    InvalidInputError
        A bar has no edge, or its edges do not form one simple path.

    Examples
    --------
    >>> from bridgenav.structure_graph import Edge, Vertex
    >>> g = StructureGraph((Vertex(0, 0, 0, "end"), Vertex(1, 1, 0, "centre"),
    ...                     Vertex(2, 2, 0, "border")), (Edge(0, 1, 0, 1, 7), Edge(1, 1, 2, 1, 7)))
    >>> bar_centrelines(g, [7])[7].tolist()
    [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]
    """
    out: dict[int, NDArray[np.float64]] = {}
    for bar in bars:
        edges = [e for e in graph.edges if e.cluster == bar]
        if not edges:
            raise InvalidInputError(f"bar {bar} has no edge in the graph")
        g = nx.Graph()
        g.add_edges_from((e.u, e.v) for e in edges)
        ends = sorted(v for v, d in g.degree() if d == 1)
        if len(ends) != 2 or g.number_of_edges() != len(edges) or not nx.is_connected(g):
            raise InvalidInputError(f"the edges of bar {bar} do not form one simple path")
        # Start at the free end, if any, so a polyline runs from its end inwards.
        kinds = {v: graph.vertex(v).kind for v in ends}
        first = next((v for v in ends if kinds[v] == "end"), ends[0])
        order = nx.shortest_path(g, first, ends[1] if first == ends[0] else ends[0])
        line = np.array([[graph.vertex(v).x_m, graph.vertex(v).y_m] for v in order],
                        dtype=np.float64)
        line.flags.writeable = False
        out[int(bar)] = line
    return out


@dataclass(frozen=True, slots=True)
class InspectionProgress:
    """Bars inspected so far, kept in ``map`` so that any later frame can use them.

    Attributes
    ----------
    centrelines : tuple of (K, 2) float64
        Centrelines of the inspected bars (``map``, metres), read-only.
    frames : int
        Frames completed.
    """

    centrelines: tuple[NDArray[np.float64], ...] = ()
    frames: int = 0

    def __post_init__(self) -> None:
        for c in self.centrelines:
            c.flags.writeable = False

    def with_frame(self, inspected: Iterable[ArrayLike]) -> InspectionProgress:
        """A copy with one more frame and the given inspected centrelines added."""
        lines = tuple(np.array(c, dtype=np.float64).reshape(-1, 2) for c in inspected)
        return InspectionProgress(self.centrelines + lines, self.frames + 1)

    def inspected_in(
        self,
        bars: Mapping[int, ArrayLike],
        *,
        tolerance_m: float = TOLERANCE_M,
        min_fraction: float = 0.9,
    ) -> tuple[int, ...]:
        """Ids of ``bars`` (id -> (K, 2) centreline in ``map``) already inspected.

        A bar counts as inspected when at least ``min_fraction`` of its centreline (sampled
        every 2 cm) lies within ``tolerance_m`` of an inspected centreline.

        Raises
        ------
        InvalidInputError
            A centreline that is not (K >= 2, 2) finite, or bad thresholds.

        Examples
        --------
        >>> p = InspectionProgress().with_frame([[[0.0, 0.0], [2.0, 0.0]]])
        >>> p.inspected_in({4: [[0.5, 0.05], [1.5, 0.05]], 5: [[0.0, 1.0], [2.0, 1.0]]})
        (4,)
        """
        if not (tolerance_m > 0 and 0 < min_fraction <= 1):
            raise InvalidInputError(
                f"tolerance_m = {tolerance_m}, min_fraction = {min_fraction}; expected > 0 "
                "and in (0, 1]"
            )
        if not self.centrelines:
            return ()
        done = shapely.MultiLineString([shapely.LineString(c) for c in self.centrelines])
        shapely.prepare(done)
        out = []
        for bar, line in bars.items():
            pts = _sample_polyline(line, 0.02)
            near = shapely.distance(done, shapely.points(pts)) <= tolerance_m
            if near.mean() >= min_fraction:
                out.append(int(bar))
        return tuple(sorted(out))


def _sample_polyline(line: ArrayLike, step_m: float) -> NDArray[np.float64]:
    p = np.asarray(line, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 2 or not np.isfinite(p).all():
        raise InvalidInputError(f"a centreline must be a finite (K >= 2, 2) array, got {p.shape}")
    seg = np.hypot(*np.diff(p, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], max(2, math.ceil(s[-1] / step_m) + 1))
    return np.column_stack([np.interp(t, s, p[:, 0]), np.interp(t, s, p[:, 1])])
