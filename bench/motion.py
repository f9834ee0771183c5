"""Benchmark of the motion stack: planner, PIBC, trajectory (and OMPL RRTConnect if installed).

Per paper shape and seed (ground-truth structure, exact route from the vertex nearest the view
pose to the farthest vertex, margin 1 cm):

- planning time per leg (median of the repeats, per leg, then median and max over legs);
- path length against a lower bound: the exact shortest path of a point inside the steel shrunk
  by the margin plus half the foot width, between the same start and goal positions (visibility
  graph over the shrunk polygon's vertices + networkx Dijkstra);
- the same legs (same start and goal poses) planned by OMPL's RRTConnect in SE(2), with the
  same PIBC as its state validity checker (a scalar version of it, since OMPL calls Python one
  state at a time) at 5 mm resolution, plus OMPL's path simplifier;
- PIBC throughput: poses per second of :func:`bridgenav.pibc.poses_safe` (raster + exact edge
  test) against plain shapely ``intersects_xy`` on the prepared geometry;
- preparing a map's steel (the localizer's contoured outline of the truss, the grid and the
  girders, rasterised at 2 cm from the truth): :func:`~bridgenav.pibc.prepare_steel`, whose
  scanline fill is the cost a driver or planner pays on every new map, against the same
  preparation with one shapely line intersection per row of cells;
- trajectory duration (segment-wise ruckig, rest to rest at corners: the time-optimal profile
  for a stop-at-corner rotate-translate path) against one 1-DoF profile over the path's total
  length with no turns (a lower bound no differential drive on these paths can reach).

Run: ``python bench/motion.py [--quick]``.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time
from dataclasses import dataclass
from importlib.metadata import version

import networkx as nx
import numpy as np
import shapely

from bridgenav.pibc import SteelRegion, poses_safe, prepare_steel
from bridgenav.postman import inspection_route
from bridgenav.robot import RobotModel
from bridgenav.rrt import PlannerOptions, plan_path
from bridgenav.sim.structures import PAPER_SHAPES, make_structure
from bridgenav.steel_map import NOT_STEEL, STEEL, StateGrid, SteelMap
from bridgenav.trajectory import profile_duration_s, time_parameterize

MARGIN_M = 0.01
OPTIONS = PlannerOptions(margin_m=MARGIN_M, time_budget_s=2.0)
PIBC_SEED = 7  # the random poses of the PIBC throughput table
ROBOT = RobotModel()

try:
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_NONE)
    OMPL = True
except ImportError:  # the benchmark-only extra is not installed
    OMPL = False


@dataclass
class Case:
    shape: str
    seed: int
    steel: shapely.Geometry
    region: SteelRegion
    waypoints: np.ndarray
    view_pose: np.ndarray


def make_case(shape: str, seed: int) -> Case:
    s = make_structure(shape, seed=seed)
    g = s.graph
    xy = g.xy
    ids = [v.id for v in g.vertices]
    i0 = int(np.argmin(np.hypot(*(xy - s.view_pose[:2]).T)))
    i1 = int(np.argmax(np.hypot(*(xy - xy[i0]).T)))
    walk = inspection_route(g, ids[i0], ids[i1]).walk
    wps = np.array([[g.vertex(v).x_m, g.vertex(v).y_m] for v in walk])
    return Case(shape, seed, s.steel, prepare_steel(s.steel, margin_m=MARGIN_M), wps,
                np.asarray(s.view_pose))


# ------------------------------------------------------------------------- lower bound


def shortest_point_path(free: shapely.Geometry, a: np.ndarray, b: np.ndarray) -> float:
    """Exact shortest path of a point inside ``free`` from a to b (visibility graph)."""
    loose = shapely.buffer(free, 1e-7)
    shapely.prepare(loose)
    direct = shapely.linestrings([a, b])
    if shapely.covers(loose, direct):
        return float(np.hypot(*(b - a)))
    rings = [shapely.get_exterior_ring(p) for p in shapely.get_parts(free)]
    rings += [r for p in shapely.get_parts(free) for r in shapely.get_interior_ring(
        p, range(shapely.get_num_interior_rings(p)))]
    verts = np.vstack([shapely.get_coordinates(r)[:-1] for r in rings])
    nodes = np.vstack([a, b, verts])
    i, j = np.triu_indices(len(nodes), k=1)
    lines = shapely.linestrings(np.stack([nodes[i], nodes[j]], axis=1))
    ok = shapely.covers(loose, lines)
    g = nx.Graph()
    w = np.hypot(*(nodes[i] - nodes[j]).T)
    g.add_weighted_edges_from(zip(i[ok].tolist(), j[ok].tolist(), w[ok].tolist(), strict=True))
    return float(nx.dijkstra_path_length(g, 0, 1))


# -------------------------------------------------------------------------------- OMPL


def scalar_checker(region: SteelRegion, robot: RobotModel):
    """PIBC for one pose at a time, in plain Python (OMPL calls its checker per state)."""
    offsets = [tuple(o) for o in robot.corner_offsets.tolist()]
    cells = region.cells
    ny, nx_ = cells.shape
    rows = cells.tolist()
    ox, oy, inv = float(region.origin_xy[0]), float(region.origin_xy[1]), 1.0 / region.cell_m
    geom = region.geometry

    def safe(x: float, y: float, yaw: float) -> bool:
        c, s = math.cos(yaw), math.sin(yaw)
        for dx, dy in offsets:
            px, py = x + c * dx - s * dy, y + s * dx + c * dy
            ix, iy = int((px - ox) * inv), int((py - oy) * inv)
            if not (0 <= ix < nx_ and 0 <= iy < ny):
                return False
            st = rows[iy][ix]
            if st == 0 or (st == 2 and not shapely.intersects_xy(geom, px, py)):
                return False
        return True

    return safe


def ompl_leg(region: SteelRegion, start: np.ndarray, goal: np.ndarray, budget_s: float):
    """(solve + simplify seconds, solved?) for OMPL RRTConnect in SE(2) on one leg."""
    safe = scalar_checker(region, ROBOT)
    space = ob.SE2StateSpace()
    minx, miny, maxx, maxy = region.geometry.bounds
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(0, minx)
    bounds.setLow(1, miny)
    bounds.setHigh(0, maxx)
    bounds.setHigh(1, maxy)
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    ss.setStateValidityChecker(lambda st: safe(st.getX(), st.getY(), st.getYaw()))
    si = ss.getSpaceInformation()
    extent = max(maxx - minx, maxy - miny)
    si.setStateValidityCheckingResolution(0.005 / extent)
    a, b = space.allocState(), space.allocState()
    for st, p in ((a, start), (b, goal)):
        st.setX(float(p[0]))
        st.setY(float(p[1]))
        st.setYaw(float((p[2] + math.pi) % (2 * math.pi) - math.pi))  # OMPL's [-pi, pi)
    ss.setStartAndGoalStates(a, b, 0.02)
    ss.setPlanner(og.RRTConnect(si))
    t = time.perf_counter()
    ss.solve(budget_s)
    solved = ss.haveExactSolutionPath()
    if solved:
        ss.simplifySolution()
    dt = time.perf_counter() - t
    return dt, solved


# ------------------------------------------------------------------------------- tables


def bench_planning(cases: list[Case], repeat: int) -> None:
    print("\n## Planning per leg (median of repeats per leg; ms)\n")
    head = ("| shape | seed | legs | searched | ours median | ours max | OMPL median | OMPL max |"
            " OMPL solved | ours/OMPL | route path m | route bound m | path/bound | worst leg |"
            " approach path / bound m |")
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for c in cases:
        times: list[list[float]] = []
        path = None
        for r in range(repeat):
            path = plan_path(c.region, c.waypoints, c.view_pose, seed=r, options=OPTIONS)
            times.append([leg.planning_time_s for leg in path.legs])
        assert path is not None
        per_leg = np.median(np.array(times), axis=0) * 1e3
        free = shapely.buffer(c.region.geometry, -ROBOT.foot_width_m / 2, join_style="mitre")
        bounds, lengths = [], []
        for leg in path.legs:
            a, b = leg.poses[0, :2], leg.poses[-1, :2]
            bounds.append(shortest_point_path(free, a, b) if np.hypot(*(b - a)) > 1e-9 else 0.0)
            lengths.append(leg.length_m)
        # the first leg is the approach from the view pose when the route does not start
        # there: reported apart (a point robot shifts sideways for free; ours manoeuvres)
        k0 = 1 if len(path.legs) == len(c.waypoints) else 0
        approach = f"{lengths[0]:.3f} / {bounds[0]:.3f}" if k0 else "-"
        lengths, bounds = lengths[k0:], bounds[k0:]
        ratios = [ln / bd for ln, bd in zip(lengths, bounds, strict=True) if bd > 1e-6]
        searched = sum(leg.method == "rrt-connect" for leg in path.legs)
        if OMPL:
            o_times, o_solved = [], 0
            for leg in path.legs:
                if np.hypot(*(leg.poses[-1, :2] - leg.poses[0, :2])) < 1e-9:
                    continue
                runs = [ompl_leg(c.region, leg.poses[0], leg.poses[-1], 2.0) for _ in range(repeat)]
                o_times.append(statistics.median(t for t, _ in runs) * 1e3)
                o_solved += all(ok for _, ok in runs)
            moving = [t for leg, t in zip(path.legs, per_leg, strict=True)
                      if np.hypot(*(leg.poses[-1, :2] - leg.poses[0, :2])) >= 1e-9]
            om = (f"{statistics.median(o_times):.1f} | {max(o_times):.1f} | "
                  f"{o_solved}/{len(o_times)}")
            ratio = f"{statistics.median(moving) / statistics.median(o_times):.2f}"
        else:
            om, ratio = "not installed | - | -", "-"
        print(f"| {c.shape} | {c.seed} | {len(path.legs)} | {searched} | "
              f"{statistics.median(per_leg):.1f} | {per_leg.max():.1f} | {om} | {ratio} | "
              f"{sum(lengths):.3f} | {sum(bounds):.3f} | {sum(lengths) / sum(bounds):.3f} | "
              f"{max(ratios):.3f} | {approach} |")


def bench_pibc(cases: list[Case], repeat: int, n: int) -> None:
    print(f"\n## PIBC throughput ({n} poses; median of {repeat}; poses per ms)\n")
    print("| shape | seed | raster + exact edge (poses/ms) | plain shapely (poses/ms) | speed-up |"
          " agree |")
    print("|---|---|---|---|---|---|")
    for c in cases:
        rng = np.random.default_rng(PIBC_SEED)
        minx, miny, maxx, maxy = c.region.geometry.bounds
        poses = np.column_stack([rng.uniform(minx, maxx, n), rng.uniform(miny, maxy, n),
                                 rng.uniform(-math.pi, math.pi, n)])
        geom = c.region.geometry

        def plain(poses: np.ndarray = poses, geom: shapely.Geometry = geom) -> np.ndarray:
            k = ROBOT.footprint_corners(poses).reshape(-1, 2)
            return shapely.intersects_xy(geom, k[:, 0], k[:, 1]).reshape(n, 8).all(axis=1)

        def ours(poses: np.ndarray = poses, region: SteelRegion = c.region) -> np.ndarray:
            return poses_safe(region, poses, ROBOT)

        t_ours, t_plain = [], []
        for _ in range(repeat):
            t = time.perf_counter()
            a = ours()
            t_ours.append(time.perf_counter() - t)
            t = time.perf_counter()
            b = plain()
            t_plain.append(time.perf_counter() - t)
        mo, mp = statistics.median(t_ours), statistics.median(t_plain)
        print(f"| {c.shape} | {c.seed} | {n / mo / 1e3:.0f} | {n / mp / 1e3:.0f} | "
              f"{mp / mo:.2f} | {bool((a == b).all())} |")


def map_steel(shape: str, res: float = 0.02) -> shapely.Geometry:
    """The steel of ``shape`` as the localizer's map outlines it: truth cells at ``res``,
    every cell of the bounding box known."""
    steel = make_structure(shape).steel
    minx, miny, maxx, maxy = steel.bounds
    x0, y0 = math.floor(minx / res) - 2, math.floor(miny / res) - 2
    nx, ny = math.ceil(maxx / res) + 2 - x0, math.ceil(maxy / res) + 2 - y0
    xs, ys = (x0 + np.arange(nx) + 0.5) * res, (y0 + np.arange(ny) + 0.5) * res
    gx, gy = np.meshgrid(xs, ys)
    on = shapely.contains_xy(steel, gx, gy)
    grid = StateGrid(np.where(on, STEEL, NOT_STEEL).astype(np.uint8), (x0 * res, y0 * res), res)
    return SteelMap.from_states(grid).steel_geometry()


def rows_by_intersection(region: SteelRegion) -> np.ndarray:
    """The baseline: a region's on-steel cells from one shapely intersection per row."""
    ny, nx = region.cells.shape
    cell, (ox, oy) = region.cell_m, region.origin_xy
    yc = oy + (np.arange(ny) + 0.5) * cell
    rows = shapely.linestrings(np.stack(
        [np.full(ny, ox - cell), yc, np.full(ny, ox + (nx + 1) * cell), yc], axis=1
    ).reshape(ny, 2, 2))
    parts, row = shapely.get_parts(shapely.intersection(rows, region.geometry),
                                   return_index=True)
    keep = (shapely.get_type_id(parts) == 1) & ~shapely.is_empty(parts)
    b, row = shapely.bounds(parts[keep]), row[keep]
    i0 = np.clip(np.ceil((b[:, 0] - ox) / cell - 0.5), 0, nx).astype(np.intp)
    i1 = np.clip(np.floor((b[:, 2] - ox) / cell - 0.5) + 1, 0, nx).astype(np.intp)
    diff = np.zeros((ny, nx + 1), dtype=np.int32)
    np.add.at(diff, (row, i0), 1)
    np.add.at(diff, (row, i1), -1)
    return np.cumsum(diff[:, :nx], axis=1) > 0


def bench_prepare(repeat: int) -> None:
    print(f"\n## Preparing a map's steel (1 cm cells, margin {MARGIN_M} m; median of {repeat}; "
          "ms)\n")
    print("| structure | outline vertices | cells | prepare_steel | row intersections alone |"
          " ratio | agree off the boundary |")
    print("|---|---|---|---|---|---|---|")
    for shape in ("truss", "grid", "girders"):
        geom = map_steel(shape)
        t_ours, t_rows = [], []
        for _ in range(repeat):
            t = time.perf_counter()
            region = prepare_steel(geom, margin_m=MARGIN_M)
            t_ours.append(time.perf_counter() - t)
            t = time.perf_counter()
            rows = rows_by_intersection(region)
            t_rows.append(time.perf_counter() - t)
        inner = region.cells != 2  # the raster's state of cells that meet the boundary
        agree = bool(((region.cells == 1) == rows)[inner].all())
        mo, mr = statistics.median(t_ours) * 1e3, statistics.median(t_rows) * 1e3
        print(f"| {shape} | {shapely.get_num_coordinates(geom)} | {region.cells.size} | "
              f"{mo:.1f} | {mr:.1f} | {mr / mo:.1f} | {agree} |")


def bench_trajectory(cases: list[Case]) -> None:
    print("\n## Trajectory duration (s)\n")
    print("| shape | seed | path m | turning rad | segments | ruckig segment-wise | "
          "one 1-DoF profile over the length | ratio |")
    print("|---|---|---|---|---|---|---|---|")
    for c in cases:
        path = plan_path(c.region, c.waypoints, c.view_pose, seed=0, options=OPTIONS)
        traj = time_parameterize(path, ROBOT)
        base = profile_duration_s(path.length_m, ROBOT.max_speed_mps, ROBOT.max_accel_mps2,
                                  ROBOT.max_jerk_mps3)
        print(f"| {c.shape} | {c.seed} | {path.length_m:.3f} | {path.turning_rad:.2f} | "
              f"{len(traj.segments)} | {traj.duration_s:.2f} | {base:.2f} | "
              f"{traj.duration_s / base:.2f} |")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="seed 0 only, fewer repeats")
    args = ap.parse_args(argv)
    seeds = (0,) if args.quick else (0, 1, 2, 3)
    repeat = 3 if args.quick else 5
    n_poses = 100_000 if args.quick else 400_000
    print("# bench/motion.py" + (" --quick" if args.quick else ""))
    print(f"python {platform.python_version()}, numpy {np.__version__}, shapely "
          f"{shapely.__version__}, networkx {nx.__version__}, ruckig "
          f"{version('ruckig')}, OMPL "
          f"{version('ompl') if OMPL else 'not installed'}; CPUs {os.cpu_count()}; planner seeds "
          f"0..{repeat - 1} (per repeat), structure seeds {list(seeds)}, PIBC pose seed "
          f"{PIBC_SEED}, margin {MARGIN_M} m. "
          "OMPL's global RNG is not seedable from its Python bindings: its runs are unseeded.")
    cases = [make_case(shape, seed) for shape in PAPER_SHAPES for seed in seeds]
    bench_planning(cases, repeat)
    bench_pibc(cases, repeat, n_poses)
    bench_prepare(repeat)
    bench_trajectory(cases)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
