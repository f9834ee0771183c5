"""Scoring of perception (segmentation, boundaries, structure graph) against ground truth.

Frames come from the simulator (``bridgenav.sim``), each from a pose on the steel:

- the five paper shapes (``L T cross K I``), each seen whole from its view pose;
- three combined shapes that also fit one frame (``comb``: a bar with two stems, two T
  junctions; ``double-cross``: a bar crossed twice; ``cross-T``: a bar crossed once and,
  further along, a slanted stem), built by the simulator's own layout builder;
- partial frames of the two large layouts (``truss``, ``grid``): from their default view
  pose near one end (``-end``) and from a pose near the junction closest to the middle
  (``-mid``).

Every case runs at three noise levels (the camera's depth noise sigma0 + k z^2 scaled by
0.5, 1 and 3) over several seeds; the seed draws the structure (widths, lengths, angles,
rotation) and the frame's noise. The paper's selection rule runs on the same frames as the
baseline. Per case and noise level the table gives:

- **topology %**: the perceived graph and the truth graph, each with degree-2 vertices
  contracted (repeatedly, keeping the edge), are isomorphic (networkx, as multigraphs);
- **IoU**: mean IoU of the perceived cluster polygons against the truth regions (members and
  junctions) after a Hungarian matching on IoU (scipy ``linear_sum_assignment``); an
  unmatched region on either side counts 0, so the mean is over max(#perceived, #truth);
- **class %**: matched pairs whose kind agrees (bar = member, junction = junction);
- **vtx err cm**: median distance from each truth vertex to the nearest perceived vertex of
  the same role (junction: a junction cluster's centre; end: a degree-1 vertex);
- **ms**: median time per frame of each stage (preprocess, segment, boundaries, graph).

The truth of a frame is the ground truth clipped to what the camera sees, its footprint on
the steel plane (:meth:`DepthCamera.footprint`) placed at the pose:

- a member counts when, along at least ``MIN_VISIBLE_M`` (0.2 m) of its own polygon, at least
  ``MIN_VISIBLE_WIDTH_M`` (0.4 m) of its cross-section is in view (a bar the frame's edge
  cuts into a sliver or a narrow wedge does not count, and its steel is in no truth region);
- a junction counts when at least two counted members meet it along a visible cut of
  ``BORDER_M`` (0.25 m, perception's l_b); with one, its visible part belongs to that
  member's region (seen from the frame it is the bar's end);
- a counted member ends at its junction when it meets a counted junction, else at the end
  of its visible centreline (a free end or the frame's edge).

For the paper and combined shapes the whole structure is in view (97-100 % of the steel), so
the truth is the structure itself. The partial frames are reported apart: there the frame's
edge cuts bars at every angle and a 0.1 m shift of that edge changes the truth.

A last table times the whole pipeline on one raw frame of about 400 000 points (the I-shape
from a higher-resolution camera with the same field of view), preprocessing included.

Two sweeps (issue 13): the paper shapes as sparse scans at 0.4, 1, 2 and 5 cm between points,
without and with 10 % holes (``bridgenav.sim.scan``); and a main bar with an arm leaving it
at 30-90 degrees, the junction vertex against where the centrelines meet.

Usage: ``python bench/perception.py [--quick] [--seeds N] [--seed0 S] [--only SECTIONS]``.
Targets (issue 3), default noise: topology 100 % on the five paper shapes and >= 90 % on the
combined structures; mean IoU >= 0.90; the 400k-point frame in < 250 ms median on 2 cores.
Issue 13: topology 100 % on the paper shapes at every density of the sweep; junction vertex
error < 3 cm at every angle from 30 to 90 degrees.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import networkx as nx
import numpy as np
import shapely
from scipy.optimize import linear_sum_assignment

from bridgenav.errors import BridgenavError
from bridgenav.pipeline import PerceptionConfig, Structure, perceive
from bridgenav.segmentation import SegmentationConfig
from bridgenav.sim.camera import CameraConfig, DepthCamera, find_view_pose
from bridgenav.sim.structures import PAPER_SHAPES, SteelStructure, make_structure
from bridgenav.transform import Transform

MIN_VISIBLE_M = 0.2
MIN_VISIBLE_WIDTH_M = 0.4
BORDER_M = 0.25  # perception's l_b: a member joins a junction along a visible cut this long
NOISE_LEVELS = {"low": 0.5, "default": 1.0, "high": 3.0}
STAGES = ("preprocess", "segment", "boundaries", "graph")


# ------------------------------------------------------------------------------------ truth


@dataclass(frozen=True)
class Truth:
    graph: nx.MultiGraph  # nodes with attribute role in {"junction", "end"} and xy
    regions: list[tuple[str, shapely.Polygon]]  # ("bar" | "junction", polygon)


def _footprint_map(camera: DepthCamera, pose: np.ndarray) -> shapely.Polygon:
    # base_link sits on the steel top: the steel plane is z = 0 of base_link
    fp = camera.footprint(plane_z_m=0.0)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return shapely.affinity.affine_transform(fp, [c, -s, s, c, float(pose[0]), float(pose[1])])


def _largest(geom: shapely.Geometry) -> shapely.Polygon | None:
    parts = [g for g in shapely.get_parts(geom) if isinstance(g, shapely.Polygon) and g.area > 0]
    return max(parts, key=lambda g: g.area) if parts else None


def _visible_run(member, view: shapely.Polygon) -> float:
    """Longest stretch (m) of a member's own polygon (between its junction cuts) along which
    at least ``MIN_VISIBLE_WIDTH_M`` of its cross-section is in view."""
    a, b = member.centreline
    d = (b - a) / float(np.hypot(*(b - a)))
    n = np.array([-d[1], d[0]])
    own = (shapely.get_coordinates(member.polygon) - a) @ d
    t = np.arange(float(own.min()), float(own.max()) + 1e-9, 0.01)
    s = np.linspace(-0.5 * member.width_m, 0.5 * member.width_m, 41)
    pts = a + t[:, None, None] * d + s[None, :, None] * n  # (T, 41, 2)
    inside = shapely.contains_xy(view, pts[..., 0], pts[..., 1])
    ok = inside.mean(axis=1) * member.width_m >= MIN_VISIBLE_WIDTH_M
    if not ok.any():
        return 0.0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
    return float((edges[1::2] - edges[::2]).max() * 0.01)


def frame_truth(structure: SteelStructure, view: shapely.Polygon) -> Truth:
    """The ground truth clipped to the visible region (see the module docstring)."""
    g = nx.MultiGraph()
    kept_members = []
    for m in structure.members:
        part = _largest(m.polygon.intersection(view))
        if part is None or _visible_run(m, view) < MIN_VISIBLE_M:
            continue
        kept_members.append((m, part))
    attached: dict[int, set[int]] = {}  # junction id -> members joined to it in view
    regions: list[tuple[str, shapely.Polygon]] = []
    absorbed: dict[int, list[shapely.Polygon]] = {}  # member id -> junction parts it takes
    for j in structure.junctions:
        part = _largest(j.polygon.intersection(view))
        if part is None:
            continue
        joined = [
            m for m, _ in kept_members
            if j.id in (m.u, m.v)
            and m.polygon.boundary.intersection(j.polygon.boundary).intersection(view).length
            >= BORDER_M
        ]
        if len(joined) >= 2:
            attached[j.id] = {m.id for m in joined}
            g.add_node(("j", j.id), role="junction", xy=np.asarray(j.centre_xy, float))
            regions.append(("junction", part))
        elif len(joined) == 1:
            # One member joined in view: what is seen of the junction is that bar's end.
            absorbed.setdefault(joined[0].id, []).append(part)
    for m, part in kept_members:
        merged = shapely.union_all([part, *absorbed.get(m.id, [])])
        regions.append(("bar", _largest(merged) or part))
    for m, _ in kept_members:
        line = shapely.LineString(m.centreline).intersection(view)
        visible = isinstance(line, shapely.LineString) and not line.is_empty
        seg = np.asarray(line.coords) if visible else np.asarray(m.centreline)
        ends = []
        for vid, xy in ((m.u, seg[0]), (m.v, seg[-1])):
            if m.id in attached.get(vid, ()):
                ends.append(("j", vid))
            else:
                node = ("e", m.id, vid)
                g.add_node(node, role="end", xy=np.asarray(xy, float))
                ends.append(node)
        g.add_edge(*ends)
    return Truth(g, regions)


# -------------------------------------------------------------------------------- scoring


def contract(g: nx.MultiGraph) -> nx.MultiGraph:
    """Contract degree-2 vertices (not on a self-loop) until none is left."""
    h = nx.MultiGraph(g)
    changed = True
    while changed:
        changed = False
        for v in list(h.nodes):
            if h.degree(v) != 2 or h.has_edge(v, v):
                continue
            nbrs = [u for _, u in h.edges(v)]
            h.remove_node(v)
            h.add_edge(nbrs[0], nbrs[1])
            changed = True
    return h


def perceived_graph(structure: Structure) -> nx.MultiGraph:
    g = nx.MultiGraph()
    for v in structure.graph.vertices:
        g.add_node(v.id)
    for e in structure.graph.edges:
        g.add_edge(e.u, e.v)
    return g


@dataclass(frozen=True)
class Score:
    topology_ok: bool
    mean_iou: float
    class_acc: float
    vertex_err_m: list[float]
    timings_s: dict[str, float]


def score(structure: Structure, truth: Truth) -> Score:
    topo = nx.is_isomorphic(contract(perceived_graph(structure)), contract(truth.graph))
    preds = [(c.kind, c.polygon) for c in structure.clusters]
    iou = np.zeros((len(preds), len(truth.regions)))
    for i, (_, p) in enumerate(preds):
        for j, (_, q) in enumerate(truth.regions):
            if p.intersects(q):
                inter = p.intersection(q).area
                iou[i, j] = inter / (p.area + q.area - inter)
    rows, cols = linear_sum_assignment(-iou)
    n = max(len(preds), len(truth.regions))
    mean_iou = float(iou[rows, cols].sum() / n) if n else 1.0
    matched = [(r, c) for r, c in zip(rows, cols, strict=True) if iou[r, c] > 0]
    class_acc = (
        float(np.mean([preds[r][0] == truth.regions[c][0] for r, c in matched])) if matched else 0.0
    )
    g = structure.graph
    deg = perceived_graph(structure).degree
    junction_xy = np.array([c.centroid_xy for c in structure.clusters if c.kind == "junction"])
    leaf_xy = np.array([(v.x_m, v.y_m) for v in g.vertices if deg[v.id] == 1])
    errs = []
    for _, data in truth.graph.nodes(data=True):
        pool = junction_xy if data["role"] == "junction" else leaf_xy
        if len(pool):
            errs.append(float(np.hypot(*(pool - data["xy"]).T).min()))
    return Score(topo, mean_iou, class_acc, errs, dict(structure.diagnostics.timings_s))


# ---------------------------------------------------------------------------------- cases


@dataclass(frozen=True)
class Frame:
    case: str
    seed: int
    points: np.ndarray
    transform: Transform
    truth: Truth
    view: shapely.Polygon  # the camera's footprint on the steel plane, in map


COMBINED = ("comb", "double-cross", "cross-T")


def make_combined(name: str, seed: int) -> SteelStructure:
    """Combined shapes that fit one frame, built by the simulator's own layout builder (its
    junction cuts, ground truth and view pose), with widths, lengths and a rotation drawn from
    ``seed``: ``comb`` (a bar with two stems: two T junctions), ``double-cross`` (one bar
    crossed twice) and ``cross-T`` (one bar crossed once and, further along, a slanted stem:
    a cross and a T)."""
    from bridgenav.sim import structures as sim

    rng = np.random.default_rng(1000 + seed)

    def w(lo: float = 0.50, hi: float = 0.60) -> float:
        return float(rng.uniform(lo, hi))

    if name == "comb":
        x, end, h = rng.uniform(0.5, 0.6), rng.uniform(1.15, 1.3), rng.uniform(0.95, 1.1)
        nodes = [[-x, 0], [x, 0], [-end, 0], [end, 0], [-x, h], [x, h]]
        wm = w()
        pieces = ((2, 0, wm, 0), (0, 1, wm, 0), (1, 3, wm, 0), (0, 4, w(), 1), (1, 5, w(), 2))
    elif name == "double-cross":
        x, end, h = rng.uniform(0.5, 0.6), rng.uniform(1.15, 1.3), rng.uniform(0.8, 0.95)
        nodes = [[-x, 0], [x, 0], [-end, 0], [end, 0], [-x, h], [-x, -h], [x, h], [x, -h]]
        wm, w1, w2 = w(), w(), w()
        pieces = ((2, 0, wm, 0), (0, 1, wm, 0), (1, 3, wm, 0), (0, 4, w1, 1), (0, 5, w1, 1),
                  (1, 6, w2, 2), (1, 7, w2, 2))
    elif name == "cross-T":
        x, end, h = rng.uniform(0.5, 0.6), rng.uniform(1.15, 1.3), rng.uniform(0.85, 1.0)
        tilt = math.radians(rng.uniform(-12.0, 12.0))
        stem = np.array([x, 0.0]) + rng.uniform(0.95, 1.1) * np.array(
            [math.sin(tilt), math.cos(tilt)]
        )
        nodes = [[-x, 0], [x, 0], [-end, 0], [end, 0], [-x, h], [-x, -h], stem.tolist()]
        wm, w1 = w(), w()
        pieces = ((2, 0, wm, 0), (0, 1, wm, 0), (1, 3, wm, 0), (0, 4, w1, 1), (0, 5, w1, 1),
                  (1, 6, w(), 2))
    else:
        raise ValueError(f"unknown combined shape {name!r}")
    layout = sim.StructureLayout(np.asarray(nodes, dtype=float), pieces, 0.025, None)
    return sim.build_structure(sim._rotated(layout, float(rng.uniform(0.0, 2 * math.pi))),
                               name=name, seed=seed)


def _mid_pose(structure: SteelStructure, camera: DepthCamera) -> np.ndarray:
    """A pose near the junction closest to the middle of a large layout."""
    x0, y0, x1, y1 = structure.steel.bounds
    mid = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    j = min(structure.junctions, key=lambda j: float(np.hypot(*(j.centre_xy - mid))))
    region = (float(j.centre_xy[0]), float(j.centre_xy[1]), 1.5)
    return find_view_pose(structure.steel, region=region, camera=camera)


def make_frames(case: str, seeds: Sequence[int], noise: float) -> list[Frame]:
    base = CameraConfig()
    camera = DepthCamera(
        replace(base, noise_sigma0_m=base.noise_sigma0_m * noise,
                noise_k_per_m=base.noise_k_per_m * noise)
    )
    frames = []
    for seed in seeds:
        if case in COMBINED:
            structure = make_combined(case, seed)
        else:
            structure = make_structure(case.split("-")[0], seed=seed)
        pose = _mid_pose(structure, camera) if case.endswith("-mid") else structure.view_pose
        shot = camera.capture(structure, pose, seed=seed)
        view = _footprint_map(camera, np.asarray(pose))
        truth = frame_truth(structure, view)
        frames.append(
            Frame(case, seed, np.asarray(shot.points), shot.map_from_camera, truth, view)
        )
    return frames


# ---------------------------------------------------------------------------------- report


def run_case(frames: list[Frame], config: PerceptionConfig) -> tuple[list[Score], int]:
    scores, failures = [], 0
    for f in frames:
        try:
            s = perceive(f.points, config, transform=f.transform, view=f.view)
        except BridgenavError:
            failures += 1
            continue
        scores.append(score(s, f.truth))
    return scores, failures


def row(noise: str, rule: str, scores: list[Score], failures: int, n: int) -> str:
    if not scores:
        return f"| {noise} | {rule} | {n} | 0 | 0.000 | - | - | - | {failures} |"
    topo = 100.0 * sum(s.topology_ok for s in scores) / n
    iou = statistics.fmean([s.mean_iou for s in scores] + [0.0] * failures)
    acc = 100.0 * statistics.fmean(s.class_acc for s in scores)
    errs = [e for s in scores for e in s.vertex_err_m]
    err = 100.0 * statistics.median(errs) if errs else float("nan")
    ms = " / ".join(
        f"{1e3 * statistics.median(s.timings_s[k] for s in scores):.0f}" for k in STAGES
    )
    return (f"| {noise} | {rule} | {n} | {topo:.0f} | {iou:.3f} | {acc:.0f} | {err:.1f} | {ms} "
            f"| {failures} |")


def bench_big_frame(repeat: int, seed: int, target_points: int = 400_000) -> None:
    base = CameraConfig()
    structure = make_structure("I", seed=seed)
    probe = DepthCamera(base).capture(structure, structure.view_pose, seed=seed)
    scale = math.sqrt(target_points / len(probe.points))
    cam = DepthCamera(replace(base, width_px=round(base.width_px * scale),
                              height_px=round(base.height_px * scale)))
    shot = cam.capture(structure, structure.view_pose, seed=seed)
    pts, tf = np.asarray(shot.points), shot.map_from_camera
    print(f"\n## Whole pipeline on one raw frame: I-shape seed {seed}, camera "
          f"{cam.config.width_px} x {cam.config.height_px} (same field of view), "
          f"N = {len(pts)} points, preprocessing included\n")
    print("| rule | runs | median ms | best ms | " + " | ".join(f"{k} ms" for k in STAGES) + " |")
    print("|---|---|---|---|" + "---|" * len(STAGES))
    for rule in ("geometric", "paper"):
        cfg = PerceptionConfig(segmentation=SegmentationConfig(selection=rule))
        perceive(pts, cfg, transform=tf)  # warm-up
        runs = repeat if rule == "geometric" else max(3, repeat // 3)
        totals, stages = [], {k: [] for k in STAGES}
        for _ in range(runs):
            t0 = time.perf_counter()
            s = perceive(pts, cfg, transform=tf)
            totals.append(time.perf_counter() - t0)
            for k in STAGES:
                stages[k].append(s.diagnostics.timings_s[k])
        print(f"| {rule} | {runs} | {1e3 * statistics.median(totals):.0f} | "
              f"{1e3 * min(totals):.0f} | "
              + " | ".join(f"{1e3 * statistics.median(v):.0f}" for v in stages.values()) + " |")


# ------------------------------------------------------------------------ density / acute

SPACINGS_M = (0.004, 0.01, 0.02, 0.05)
HOLES = (0.0, 0.1)
ANGLES_DEG = (30, 40, 45, 50, 60, 75, 90)


def density_sweep(seeds: Sequence[int]) -> None:
    """The paper shapes as sparse scans (bridgenav.sim.scan: a jittered grid of the given
    pitch on the steel top, 3 mm noise, optionally 10 % of it in round holes 2-6 cm in
    radius), perceived in map with the default (density-adaptive) configuration."""
    from bridgenav.sim.scan import surface_scan

    print("\n## Density sweep: paper shapes scanned at a given point spacing (whole shape, "
          "map frame, identity transform)\n")
    print("| spacing cm | holes % | shape | frames | topology % | IoU | vtx err cm | cell cm "
          "| ms | fail |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for spacing in SPACINGS_M:
        for holes in HOLES:
            for shape in PAPER_SHAPES:
                scores, cells, fails = [], [], 0
                for seed in seeds:
                    structure = make_structure(shape, seed=seed)
                    pts = surface_scan(structure, spacing_m=spacing, hole_fraction=holes,
                                       seed=seed)
                    truth = frame_truth(structure, structure.steel.buffer(1.0))
                    try:
                        st = perceive(pts)
                    except BridgenavError:
                        fails += 1
                        continue
                    scores.append(score(st, truth))
                    cells.append(st.diagnostics.cell_m)
                n = len(seeds)
                if not scores:
                    print(f"| {100 * spacing:g} | {100 * holes:.0f} | {shape} | {n} | 0 | - | - "
                          f"| - | - | {fails} |")
                    continue
                topo = 100.0 * sum(x.topology_ok for x in scores) / n
                iou = statistics.fmean([x.mean_iou for x in scores] + [0.0] * fails)
                errs = [e for x in scores for e in x.vertex_err_m]
                ms = statistics.median(1e3 * x.timings_s["total"] for x in scores)
                print(f"| {100 * spacing:g} | {100 * holes:.0f} | {shape} | {n} | {topo:.0f} | "
                      f"{iou:.3f} | {100 * statistics.median(errs):.1f} | "
                      f"{100 * statistics.median(cells):g} | {ms:.0f} | {fails} |", flush=True)


def acute_sweep(seeds: Sequence[int]) -> None:
    """A main bar with one arm leaving it at an angle, seen by the depth camera from its view
    pose: the junction vertex against the node where the centrelines meet."""
    from bridgenav.sim.structures import StructureLayout, build_structure

    print("\n## Acute-junction sweep: main bar + one arm at the angle (depth camera, default "
          "noise); vertex error = junction vertex to the centrelines' meeting point\n")
    print("| angle deg | view | frames | topology % | IoU | junction err cm (median / max) | ms "
          "| fail |")
    print("|---|---|---|---|---|---|---|---|")
    camera = DepthCamera(CameraConfig())
    for angle, with_view in ((a, v) for a in ANGLES_DEG for v in (True, False)):
        scores, errs, fails = [], [], 0
        for seed in seeds:
            rng = np.random.default_rng(seed)
            a = math.radians(angle)
            w0, w1 = (float(v) for v in rng.uniform(0.50, 0.60, 2))
            arm = float(rng.uniform(1.3, 1.5))
            nodes = np.array([[-1.3, 0.0], [0.0, 0.0], [1.3, 0.0],
                              [arm * math.cos(a), arm * math.sin(a)]])
            layout = StructureLayout(nodes, ((0, 1, w0, 0), (1, 2, w0, 0), (1, 3, w1, 1)))
            structure = build_structure(layout, name=f"acute{angle}", seed=seed)
            shot = camera.capture(structure, structure.view_pose, seed=seed)
            view = _footprint_map(camera, np.asarray(structure.view_pose))
            try:
                st = perceive(np.asarray(shot.points), transform=shot.map_from_camera,
                              view=view if with_view else None)
            except BridgenavError:
                fails += 1
                continue
            scores.append(score(st, frame_truth(structure, view)))
            centres = np.array([c.centroid_xy for c in st.clusters if c.kind == "junction"])
            node = structure.junctions[0].centre_xy
            errs.append(float(np.hypot(*(centres - node).T).min()) if len(centres) else math.inf)
        n = len(seeds)
        topo = 100.0 * sum(x.topology_ok for x in scores) / n
        iou = statistics.fmean([x.mean_iou for x in scores] + [0.0] * fails) if n else 0.0
        ms = statistics.median(1e3 * x.timings_s["total"] for x in scores) if scores else 0.0
        print(f"| {angle} | {'yes' if with_view else 'no'} | {n} | {topo:.0f} | {iou:.3f} | "
              f"{100 * statistics.median(errs):.1f} / {100 * max(errs):.1f} | {ms:.0f} | "
              f"{fails} |", flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="3 seeds, default noise only, paper rule on the paper shapes only")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per case (default 10)")
    ap.add_argument("--seed0", type=int, default=1, help="first seed (0 = nominal shapes)")
    ap.add_argument("--only", default=None,
                    help="comma-separated sections: scoring, big, density, acute (default all)")
    args = ap.parse_args(argv)
    n_seeds = args.seeds if args.seeds is not None else (3 if args.quick else 10)
    seeds = list(range(args.seed0, args.seed0 + n_seeds))
    noises = {"default": 1.0} if args.quick else NOISE_LEVELS
    only = set(args.only.split(",")) if args.only else {"scoring", "big", "density", "acute"}
    versions = ", ".join(
        f"{p} {importlib.metadata.version(p)}"
        for p in ("numpy", "scipy", "scikit-learn", "shapely", "contourpy", "networkx")
    )
    print(f"# Perception scoring: seeds {seeds[0]}..{seeds[-1]}, {os.cpu_count()} CPUs, "
          f"Python {platform.python_version()}, {versions}\n")
    print("Noise: the camera's depth sigma0 + k z^2 scaled by "
          + ", ".join(f"{k} x{v}" for k, v in noises.items())
          + ". ms: median per frame of preprocess / segment / boundaries / graph. fail: "
          "frames that raised a bridgenav error (scored 0).")
    groups = [
        ("paper shapes (whole structure in view)", list(PAPER_SHAPES), True),
        ("combined shapes (whole structure in view)", list(COMBINED), not args.quick),
        ("partial frames of the large layouts (truth clipped to the view)",
         ["truss-end", "truss-mid", "grid-end", "grid-mid"], not args.quick),
    ]
    head = "| noise | rule | frames | topology % | IoU | class % | vtx err cm | ms | fail |"
    for title, cases, with_paper in groups if "scoring" in only else ():
        print(f"\n## {title}")
        for case in cases:
            print(f"\n### {case}\n\n{head}\n|---|---|---|---|---|---|---|---|---|")
            for noise_name, noise in noises.items():
                frames = make_frames(case, seeds, noise)
                for rule in ("geometric", "paper") if with_paper else ("geometric",):
                    cfg = PerceptionConfig(segmentation=SegmentationConfig(selection=rule))
                    scores, failures = run_case(frames, cfg)
                    print(row(noise_name, rule, scores, failures, len(frames)), flush=True)
    if "big" in only:
        bench_big_frame(5 if args.quick else 15, seeds[0])
    if "density" in only:
        density_sweep(seeds)
    if "acute" in only:
        acute_sweep(seeds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
