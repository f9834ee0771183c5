"""One call for one frame: raw points to the structure (clusters, polygons, graph).

:func:`perceive` chains the stages of DESIGN.md's perception half::

    raw (N, 3) points --preprocess--> 2-D steel points --segment (Alg. 1)--> clusters
        --boundaries (NCBE)--> one polygon per cluster --Alg. 2--> structure graph

and returns a :class:`Structure` that carries what a caller needs to trust it: the ratio
``r`` of every cluster count tried, the count chosen, and the time each stage took.

Coordinates: clusters, polygons and graph are in the 2-D frame of the steel plane. When the
plane is near-horizontal at ``z ~ 0`` in the target frame (the ``map`` frame, where the steel
top is ``top_z_m = 0``, or ``base_link``), those are exactly the target frame's ``x, y``
(``Structure.diagnostics.plane_level`` says so); pass ``transform`` (``T_target_input``) to
map raw camera points there first.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import networkx as nx
import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage
from shapely.geometry import Polygon

from bridgenav.boundary import cluster_polygons
from bridgenav.errors import InvalidInputError, NoPlaneError, SegmentationError
from bridgenav.graph_construction import D_MIN_M, build_structure_graph
from bridgenav.preprocess import PreprocessConfig, preprocess
from bridgenav.segmentation import MAX_EMPTY_FRACTION, Segmentation, SegmentationConfig, segment
from bridgenav.strip_rule import BarAxis, ClusterKind
from bridgenav.structure_graph import StructureGraph
from bridgenav.transform import Transform

__all__ = [
    "Cluster",
    "Diagnostics",
    "PerceptionConfig",
    "Structure",
    "perceive",
    "perceive_xy",
    "plane_heights",
]


@dataclass(frozen=True, slots=True)
class PerceptionConfig:
    """Options of :func:`perceive`.

    Attributes
    ----------
    preprocess : PreprocessConfig
        Crop, voxel grid, outlier filter, plane fit.
    segmentation : SegmentationConfig
        Selection rule (``"geometric"`` or the paper's), grid cell, seed, thresholds.
    simplify_m : float
        Tolerance of the polygon simplification (shared borders stay shared).
    d_min_m : float
        Algorithm 2's threshold for adding a bar end (default 0.3 x the 0.58 m body).
    edge_margin_m : float
        The steel polygons are pulled in by the grid's edge bias (the median overshoot of
        the outline) and by this much more, so that where the outline overshoots by more
        than the median the robot's feet are still judged on steel. Measured: with junction
        vertices where the axes meet, the K seed 1 frame's route turns at its acute junction
        where the outline overshoots the true edge by 1.4 cm, and a foot corner of the plan
        (0.01 m margin) lay 0.5 mm off the true steel at 0 m; none at 0.005 m.
    max_tilt_deg : float
        With a ``transform`` given, a dominant plane tilted more than this from its up axis
        (z) is a wall or a web, not the steel's walking surface: :func:`perceive` refuses it.
    any_plane : bool
        Segment the dominant plane whatever its tilt (a flange scanned on its side).
    robot_length_m : float
        The robot's body length (0.58 m): when every bar is shorter, a warning (nothing to
        drive on, or a cloud in the wrong units).
    """

    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)
    simplify_m: float = 0.01
    d_min_m: float = D_MIN_M
    edge_margin_m: float = 0.005
    max_tilt_deg: float = 30.0
    any_plane: bool = False
    robot_length_m: float = 0.58

    def __post_init__(self) -> None:
        if not isinstance(self.preprocess, PreprocessConfig):
            raise InvalidInputError("preprocess must be a PreprocessConfig")
        if not isinstance(self.segmentation, SegmentationConfig):
            raise InvalidInputError("segmentation must be a SegmentationConfig")
        for name in ("simplify_m", "d_min_m", "edge_margin_m", "max_tilt_deg", "robot_length_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise InvalidInputError(f"{name} must be >= 0, got {value!r}")


@dataclass(frozen=True, slots=True)
class Cluster:
    """One region of the steel: a bar piece or a junction (cross area).

    Attributes
    ----------
    id : int
        Cluster id; the graph's centre vertex of this cluster has the same id, and every
        graph edge along it has ``cluster == id``.
    kind : {"bar", "junction"}
    polygon : shapely.Polygon
        Valid, exterior counter-clockwise, metres in the steel plane.
    centroid_xy : (2,) float64
        Metres.
    n_points : int
        Preprocessed (voxel) points labelled with this cluster.
    axis : BarAxis or None
        A bar's axis (point + direction form); None for junctions.
    """

    id: int
    kind: ClusterKind
    polygon: Polygon
    centroid_xy: NDArray[np.float64]
    n_points: int
    axis: BarAxis | None = None

    def __post_init__(self) -> None:
        c = np.array(self.centroid_xy, dtype=np.float64)
        c.flags.writeable = False
        object.__setattr__(self, "centroid_xy", c)

    @property
    def area_m2(self) -> float:
        return float(self.polygon.area)

    def to_dict(self) -> dict[str, Any]:
        ring = np.asarray(self.polygon.exterior.coords)[:-1]
        out: dict[str, Any] = {
            "id": self.id,
            "kind": self.kind,
            "polygon": ring.round(5).tolist(),
            "centroid": [float(v) for v in self.centroid_xy],
            "area_m2": self.area_m2,
            "n_points": self.n_points,
        }
        if self.polygon.interiors:
            out["holes"] = [
                np.asarray(r.coords)[:-1].round(5).tolist() for r in self.polygon.interiors
            ]
        if self.axis is not None:
            out["axis"] = {
                "point": [float(v) for v in self.axis.point_xy],
                "direction": [float(v) for v in self.axis.direction_xy],
                "width_m": self.axis.width_m,
            }
        return out


@dataclass(frozen=True, slots=True)
class Diagnostics:
    """What a caller needs to trust a :class:`Structure`.

    Attributes
    ----------
    scores : dict int -> float
        The paper's ratio ``r`` for every cluster count tried (geometric rule: of its own
        partition).
    chosen_count : int
        Clusters returned.
    selection : str
        The segmentation rule used.
    timings_s : dict str -> float
        Wall time per stage: ``preprocess``, ``segment``, ``boundaries``, ``graph``, ``total``.
    n_points_in : int
        Raw points given (NaN included).
    n_points_steel : int
        Points on the steel plane after preprocessing (voxel centroids).
    flange_width_m : float
        Flange width estimated from the data.
    plane_level : bool
        True when 2-D coordinates are the target frame's x, y (plane near z = 0).
    plane_normal : (3,) float64
        The steel plane's unit normal in the target frame.
    plane_offset_m : float
        Its offset (``normal . p = offset``).
    spacing_m : float
        Median distance between neighbouring steel points on the plane.
    cell_m : float
        The occupancy-grid cell used (chosen from the spacing unless configured).
    close_radius_cells : int
        The grid's closing radius, in cells.
    voxel_m : float
        The voxel grid of preprocessing (0 for :func:`perceive_xy`).
    empty_fraction : float
        Share of the grid's steel cells holding no point.
    warnings : tuple of str
        Doubts about a result that was still returned (see :func:`perceive`).
    """

    scores: dict[int, float]
    chosen_count: int
    selection: str
    timings_s: dict[str, float]
    n_points_in: int
    n_points_steel: int
    flange_width_m: float
    plane_level: bool = True
    plane_normal: NDArray[np.float64] = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    plane_offset_m: float = 0.0
    spacing_m: float = 0.0
    cell_m: float = 0.0
    close_radius_cells: int = 0
    voxel_m: float = 0.0
    empty_fraction: float = 0.0
    warnings: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {
            "scores": {str(k): v for k, v in sorted(self.scores.items())},
            "chosen_count": self.chosen_count,
            "selection": self.selection,
            "timings_s": dict(self.timings_s),
            "n_points_in": self.n_points_in,
            "n_points_steel": self.n_points_steel,
            "flange_width_m": self.flange_width_m,
            "plane_level": self.plane_level,
            "plane_normal": [float(v) for v in self.plane_normal],
            "plane_offset_m": self.plane_offset_m,
            "spacing_m": self.spacing_m,
            "cell_m": self.cell_m,
            "close_radius_cells": self.close_radius_cells,
            "voxel_m": self.voxel_m,
            "empty_fraction": self.empty_fraction,
            "warnings": list(self.warnings),
        }


@dataclass(frozen=True, slots=True)
class Structure:
    """The perceived structure of one frame.

    Attributes
    ----------
    clusters : tuple of Cluster
        Bars and junctions, ids ``0 .. C-1``.
    graph : StructureGraph
        Vertex kinds ``centre``/``border``/``end``/``frontier``; each edge's ``cluster`` is a
        cluster id.
    steel : shapely.Polygon or MultiPolygon
        The union of the cluster polygons (what the robot may stand on).
    diagnostics : Diagnostics
    points_xy : (M, 2) float64
        The 2-D steel points the clusters were computed from.
    labels : (M,) int64
        Cluster id of each of those points (``-1``: dropped as a stray island).
    """

    clusters: tuple[Cluster, ...]
    graph: StructureGraph
    steel: Any
    diagnostics: Diagnostics
    points_xy: NDArray[np.float64]
    labels: NDArray[np.int64]

    def __post_init__(self) -> None:
        for name in ("points_xy", "labels"):
            arr = np.array(getattr(self, name))
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)

    @property
    def polygons(self) -> tuple[Polygon, ...]:
        return tuple(c.polygon for c in self.clusters)

    def to_dict(self) -> dict[str, Any]:
        """The perception JSON: ``{"graph": {...}, "clusters": [...], "diagnostics": {...}}``
        (metres, the 2-D frame of the steel plane)."""
        return {
            "graph": self.graph.to_dict(),
            "clusters": [c.to_dict() for c in self.clusters],
            "diagnostics": self.diagnostics.to_dict(),
        }


def perceive(
    points: ArrayLike,
    config: PerceptionConfig | None = None,
    *,
    transform: Transform | None = None,
    view: Any | None = None,
) -> Structure:
    """Perceive the steel structure in one raw depth frame.

    Parameters
    ----------
    points : (N, 3) array_like
        Raw points (camera or any frame in which the steel is the dominant plane), metres;
        NaN rows (invalid pixels) are dropped.
    config : PerceptionConfig, optional
        Defaults to ``PerceptionConfig()`` (geometric segmentation).
    transform : Transform, optional
        ``T_target_input``: maps the points into the target frame first (e.g.
        ``Frame.map_from_camera``, so the result is in ``map``).
    view : shapely Polygon or MultiPolygon, optional
        The camera's view footprint on the steel plane (frustum ∩ range), in the output's
        2-D frame (the target frame's x, y when the plane is level). Bars cut by its edge
        end in ``frontier`` vertices, not ``end``, and no junction or bar is made of the
        edge (see :func:`bridgenav.segmentation.segment`). None: the frame shows the whole
        structure.

    Returns
    -------
    Structure

    Raises
    ------
    InvalidInputError
        Not (N, 3), empty, all NaN, a bad config, transform or view.
    NoPlaneError
        No dominant plane, or (with ``transform``) one tilted more than ``max_tilt_deg``
        from its up axis; the message lists the horizontal plane heights when the cloud has
        several levels, and says when the cloud looks like millimetres.
    SegmentationError
        Too sparse for the grid (the spacing and the cell are named), the width test
        failed (which), too little steel, points on one line, or no bar-shaped region.

    Notes
    -----
    Density: the grid cell is chosen from the spacing of the steel points on the plane
    (:data:`bridgenav.segmentation.CELL_LADDER_M`, 2-8 cm, closing radius 2 cells); the
    voxel grid stays at ``config.preprocess.voxel_m`` (2 cm): finer buys no accuracy on a
    2 cm grid and costs time on a dense cloud, coarser would merge a sparse scan's points.
    The diagnostics report spacing, cell, closing radius, voxel and the empty share.

    Warnings (``diagnostics.warnings``; the result is still returned): the points are
    sparse even for the coarsest grid cell; the graph falls
    into several pieces; most steel points are in no cluster; every bar is shorter than
    the robot; the plane is tilted from the cloud's z axis (no transform
    given); the cloud has several levels.

    A single bar gives one bar cluster and the graph end -- centre -- end. Cost: the
    preprocessing's O(N) passes, then O(M) for the M steel points and O(cells) for the grid
    stages (see :func:`bridgenav.segmentation.segment`).
    """
    cfg = config if config is not None else PerceptionConfig()
    if not isinstance(cfg, PerceptionConfig):
        raise InvalidInputError(f"config must be a PerceptionConfig, got {type(cfg).__name__}")
    t0 = time.perf_counter()
    try:
        pre = preprocess(points, transform=transform, config=cfg.preprocess)
    except NoPlaneError as err:
        levels = plane_heights(points, transform=transform, config=cfg.preprocess)
        hint = _units_hint(points)
        if len(levels) >= 2:
            hint += (f"; the cloud has several levels: horizontal planes at z = "
                     f"{', '.join(f'{z:.2f}' for z in levels)} m (in the target frame); keep "
                     f"one with a z range (--z-range LO HI)")
        raise NoPlaneError(f"{err}{hint}") from err
    except InvalidInputError as err:
        raise InvalidInputError(f"{err}{_units_hint(points)}") from err
    t_pre = time.perf_counter() - t0
    tilt = pre.plane.tilt_deg
    normal = ", ".join(f"{v:.2f}" for v in pre.plane.normal)
    doubts: list[str] = []
    if tilt > cfg.max_tilt_deg and not cfg.any_plane:
        if transform is not None:
            raise NoPlaneError(
                f"the dominant plane is {tilt:.1f} deg from the up axis (z) of the given "
                f"transform (normal [{normal}]): a wall or a web, not the steel's walking "
                f"surface; crop it away, or segment it anyway with any_plane (--any-plane)"
            )
        doubts.append(
            f"the steel plane is {tilt:.1f} deg from the cloud's z axis (normal [{normal}]); "
            "if z is up this is a wall or a web: give the transform to the map "
            "(--transform) to have it refused"
        )
    levels = plane_heights(points, transform=transform, config=cfg.preprocess)
    if len(levels) >= 2 and pre.level:
        doubts.append(
            f"the cloud has several levels (horizontal planes at z = "
            f"{', '.join(f'{z:.2f}' for z in levels)} m): the one at z = "
            f"{pre.plane.offset_m:.2f} m was segmented; pick one with --z-range"
        )
    return _from_xy(
        pre.xy,
        cfg,
        t_pre=t_pre,
        t_start=t0,
        n_in=pre.n_input,
        level=bool(pre.level),
        normal=np.asarray(pre.plane.normal),
        offset=float(pre.plane.offset_m),
        view=view,
        voxel_m=cfg.preprocess.voxel_m,
        doubts=doubts,
        raw=points,
    )


def perceive_xy(
    points_xy: ArrayLike,
    config: PerceptionConfig | None = None,
    *,
    view: Any | None = None,
) -> Structure:
    """:func:`perceive` for points already projected to the steel plane, (N, 2) metres.

    For example the centres of the steel cells of a fused steel map (``map`` x, y), with
    ``view`` its known area: a bar that runs into unknown space ends in a ``frontier``
    vertex there. The grid of segmentation should be no finer than the points' spacing
    (``config.segmentation.cell_m``).

    Parameters
    ----------
    points_xy : (N, 2) array_like
        Steel points, metres.
    config : PerceptionConfig, optional
        Its ``preprocess`` part is not used.
    view : shapely Polygon or MultiPolygon, optional
        The region seen or known, same frame; see :func:`perceive`.

    Returns
    -------
    Structure

    Raises
    ------
    InvalidInputError
        Points not (N, 2) finite numbers; a bad config or view.
    SegmentationError
        As :func:`perceive`.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> s = perceive_xy(rng.uniform([0.0, 0.0], [2.0, 0.6], size=(20_000, 2)))
    >>> [c.kind for c in s.clusters], sorted(v.kind for v in s.graph.vertices)
    (['bar'], ['centre', 'end', 'end'])
    """
    cfg = config if config is not None else PerceptionConfig()
    if not isinstance(cfg, PerceptionConfig):
        raise InvalidInputError(f"config must be a PerceptionConfig, got {type(cfg).__name__}")
    t0 = time.perf_counter()
    xy = np.asarray(points_xy)
    return _from_xy(xy, cfg, t_pre=0.0, t_start=t0, n_in=int(xy.shape[0]) if xy.ndim else 0,
                    view=view)


def _from_xy(
    xy: ArrayLike,
    cfg: PerceptionConfig,
    *,
    t_pre: float,
    t_start: float,
    n_in: int,
    level: bool = True,
    normal: NDArray[np.float64] | None = None,
    offset: float = 0.0,
    view: Any | None = None,
    voxel_m: float = 0.0,
    doubts: list[str] | None = None,
    raw: ArrayLike | None = None,
) -> Structure:
    t1 = time.perf_counter()
    try:
        seg: Segmentation = segment(xy, cfg.segmentation, view=view)
    except SegmentationError as err:
        raise SegmentationError(f"{err}{_units_hint(xy if raw is None else raw)}") from err
    t2 = time.perf_counter()
    polygons = cluster_polygons(
        seg.grid, seg.cell_labels, seg.n_clusters, simplify_m=cfg.simplify_m
    )
    polygons = _trim(polygons, seg.edge_bias_m + cfg.edge_margin_m)
    t3 = time.perf_counter()
    axes = [None if a is None else (a.point_xy, a.direction_xy) for a in seg.axes]
    # A bar's exit lies on its trimmed outline, within a cell or two of where the points
    # stop: the view's edge when the frame cut it.
    graph = build_structure_graph(
        polygons, seg.kinds, neighbours=seg.neighbours, axes=axes, d_min_m=cfg.d_min_m,
        view=view, frontier_m=2.5 * seg.grid.cell_m,
    )
    steel = shapely.coverage_union_all(polygons) if polygons else Polygon()
    t4 = time.perf_counter()
    counts = np.bincount(seg.labels[seg.labels >= 0], minlength=seg.n_clusters)
    clusters = tuple(
        Cluster(
            id=k,
            kind=seg.kinds[k],
            polygon=polygons[k],
            centroid_xy=np.array([graph.vertices[k].x_m, graph.vertices[k].y_m]),
            n_points=int(counts[k]),
            axis=seg.axes[k],
        )
        for k in range(seg.n_clusters)
    )
    diagnostics = Diagnostics(
        scores=dict(seg.scores),
        chosen_count=seg.chosen_count,
        selection=seg.selection,
        timings_s={
            "preprocess": t_pre,
            "segment": t2 - t1,
            "boundaries": t3 - t2,
            "graph": t4 - t3,
            "total": t4 - t_start,
        },
        n_points_in=n_in,
        n_points_steel=int(np.asarray(xy).shape[0]),
        flange_width_m=seg.flange_width_m,
        plane_level=level,
        plane_normal=np.array([0.0, 0.0, 1.0]) if normal is None else normal,
        plane_offset_m=offset,
        spacing_m=seg.spacing_m,
        cell_m=seg.grid.cell_m,
        close_radius_cells=cfg.segmentation.close_radius_cells,
        voxel_m=voxel_m,
        empty_fraction=seg.empty_fraction,
        warnings=tuple(doubts or ()) + _doubts(graph, seg, cfg),
    )
    return Structure(
        clusters=clusters,
        graph=graph,
        steel=steel,
        diagnostics=diagnostics,
        points_xy=np.asarray(xy, dtype=np.float64),
        labels=seg.labels,
    )


def plane_heights(
    points: ArrayLike,
    *,
    transform: Transform | None = None,
    config: PreprocessConfig | None = None,
    bin_m: float = 0.05,
    min_fraction: float = 0.03,
) -> tuple[float, ...]:
    """Heights (metres, target-frame z) of the horizontal planes in a cloud: the levels of
    a multi-storey scan.

    The finite points (transformed, inside the crop box of ``config``) are binned in z; a
    level is a run of bins each holding at least ``min_fraction`` of the points, reported at
    its points' mean height, lowest first. O(N).

    Raises
    ------
    InvalidInputError
        Points not (N, 3) numbers.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InvalidInputError(f"points must have shape (N, 3), got {p.shape}")
    p = p[np.isfinite(p).all(axis=1)]
    if transform is not None:
        p = transform.apply(p)
    box = config if config is not None else PreprocessConfig()
    lo, hi = np.asarray(box.crop_min_m), np.asarray(box.crop_max_m)
    z = p[((p >= lo) & (p <= hi)).all(axis=1), 2]
    if z.size == 0 or np.ptp(z) < 2 * bin_m:
        return ()
    idx = np.floor((z - z.min()) / bin_m).astype(np.int64)
    counts = np.bincount(idx)
    dense = counts >= min_fraction * z.size
    runs, n = ndimage.label(dense)
    sums = np.bincount(idx, weights=z)
    return tuple(
        float(sums[runs == k].sum() / counts[runs == k].sum()) for k in range(1, n + 1)
    )


def _units_hint(points: ArrayLike) -> str:
    """'; likely millimetres ...' when a cloud spans more than 100 m, else ''."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.size == 0:
        return ""
    p = p[np.isfinite(p).all(axis=1)]
    span = float(np.ptp(p, axis=0).max()) if len(p) else 0.0
    if span <= 100.0:
        return ""
    return (f"; the cloud spans {span:.0f} in its units: likely millimetres (scale by 0.001: "
            f"--units mm)")


def _doubts(graph: StructureGraph, seg: Segmentation, cfg: PerceptionConfig) -> tuple[str, ...]:
    """Warnings on a result that is returned all the same."""
    out = []
    pieces = nx.number_connected_components(graph.to_networkx())
    if pieces > 1:
        out.append(f"the graph falls into {pieces} pieces: no walk crosses between them")
    if seg.empty_fraction > MAX_EMPTY_FRACTION:
        out.append(f"the points are sparse for the grid: {seg.spacing_m:.3f} m between "
                   f"neighbours, {seg.empty_fraction:.0%} of the {seg.grid.cell_m:.3f} m cells "
                   f"on the steel hold no point (the closing filled them)")
    unlabelled = float(np.mean(seg.labels < 0)) if seg.labels.size else 0.0
    if unlabelled > 0.5:
        out.append(f"{unlabelled:.0%} of the steel points are in no cluster (isolated cells)")
    lengths = [float(np.ptp(a.t_range_m)) for a in seg.axes if a is not None]
    if lengths and max(lengths) < cfg.robot_length_m:
        out.append(f"every bar is shorter than the robot ({max(lengths):.3f} m at most, the "
                   f"body is {cfg.robot_length_m} m): nothing to drive on, or wrong units")
    return tuple(out)


def _trim(polygons: tuple[Polygon, ...], bias_m: float) -> tuple[Polygon, ...]:
    """Pull the outer outline in by the grid's edge bias; shared borders stay shared."""
    if bias_m <= 0 or not polygons:
        return polygons
    inner = shapely.coverage_union_all(polygons).buffer(-bias_m, join_style="mitre")
    out = []
    for p in polygons:
        q = p.intersection(inner)
        parts = [g for g in shapely.get_parts(q) if isinstance(g, Polygon) and g.area > 0]
        out.append(shapely.orient_polygons(max(parts, key=lambda g: g.area)) if parts else p)
    return tuple(out)
