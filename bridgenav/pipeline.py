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

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from shapely.geometry import Polygon

from bridgenav.boundary import cluster_polygons
from bridgenav.errors import InvalidInputError
from bridgenav.graph_construction import D_MIN_M, build_structure_graph
from bridgenav.preprocess import PreprocessConfig, preprocess
from bridgenav.segmentation import Segmentation, SegmentationConfig, segment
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
    """

    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)
    simplify_m: float = 0.01
    d_min_m: float = D_MIN_M
    edge_margin_m: float = 0.005

    def __post_init__(self) -> None:
        if not isinstance(self.preprocess, PreprocessConfig):
            raise InvalidInputError("preprocess must be a PreprocessConfig")
        if not isinstance(self.segmentation, SegmentationConfig):
            raise InvalidInputError("segmentation must be a SegmentationConfig")
        for name in ("simplify_m", "d_min_m", "edge_margin_m"):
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
        No dominant plane (a frame with no steel).
    SegmentationError
        Too little steel, points on one line, or no bar-shaped region.

    Notes
    -----
    A single bar gives one bar cluster and the graph end -- centre -- end. Cost: the
    preprocessing's O(N) passes, then O(M) for the M steel points and O(cells) for the grid
    stages (see :func:`bridgenav.segmentation.segment`).
    """
    cfg = config if config is not None else PerceptionConfig()
    if not isinstance(cfg, PerceptionConfig):
        raise InvalidInputError(f"config must be a PerceptionConfig, got {type(cfg).__name__}")
    t0 = time.perf_counter()
    pre = preprocess(points, transform=transform, config=cfg.preprocess)
    t_pre = time.perf_counter() - t0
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
) -> Structure:
    t1 = time.perf_counter()
    seg: Segmentation = segment(xy, cfg.segmentation, view=view)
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
    )
    return Structure(
        clusters=clusters,
        graph=graph,
        steel=steel,
        diagnostics=diagnostics,
        points_xy=np.asarray(xy, dtype=np.float64),
        labels=seg.labels,
    )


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
