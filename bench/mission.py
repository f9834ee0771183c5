"""Benchmark of whole-bridge missions: frames, distance, mission time and the lower bound.

Each mission is :func:`bridgenav.sim.mission.simulate_mission`: the stack's loop (steel map
fused frame by frame, bridge graph, route to the next frame, footprint-safe path over the
known steel, trajectory at the controller's share of the limits) in one process, with ideal
localisation and tracking, so a policy can be compared on whole missions in minutes.

One table per structure (the truss, the grid and the 30 m two-girder bridge), one row per
frontier policy:

- ``frames``: frames the loop planned from (the camera also streams frames while driving);
- ``dist m``: path length driven;
- ``mission s`` = drive time (trajectory) + compute time (perception and planning, measured
  here, while the robot stands);
- ``LB s``: the lower bound, every bar's inspectable length once at the speed limit
  (:func:`bridgenav.sim.mission.lower_bound_s`); ``ratio`` = mission / LB;
- what the time above the bound is made of: ``extra dist s`` (distance beyond the bars'
  length, at the speed limit), ``accel s`` (moves slower than the speed limit: every move
  starts and ends at rest, and the controller plans at 90 % of the limits), ``turn s``
  (turns in place), ``compute s``;
- ``true``: true bars inspected / all (the inspection rule on the truth graph), ``off``:
  executed poses with a foot off the true steel.

A run repeats for a seed while every leg's search ends on its iteration bound (3000) before
its 60 s wall-time budget; on a heavily loaded machine some do not, and runs differ
(measured: 68.1 m and 87.4 m for the truss with ``cheapest`` at load 18 and 13). The compute
times always vary with the machine.

Usage: ``python bench/mission.py [--quick] [--seed 1] [--shapes truss grid girders]
[--policies nearest cheapest lookahead]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np
import shapely

from bridgenav.frontier import POLICIES
from bridgenav.robot import RobotModel
from bridgenav.sim.mission import MissionRun, simulate_mission
from bridgenav.sim.structures import make_structure


def _row(run: MissionRun, wall_s: float) -> list[str]:
    v = RobotModel().max_speed_mps
    lb_m = run.lower_bound_s * v
    move_s = sum(f.drive_s - f.turn_s for f in run.frames)
    turn_s = sum(f.turn_s for f in run.frames)
    extra = (run.distance_m - lb_m) / v
    accel = move_s - run.distance_m / v
    return [
        run.policy, "yes" if run.complete else "NO", str(len(run.frames)),
        f"{run.distance_m:.1f}", f"{run.mission_s:.0f}", f"{run.lower_bound_s:.0f}",
        f"{run.ratio:.2f}", f"{extra:.0f}", f"{accel:.0f}", f"{turn_s:.0f}",
        f"{run.compute_s:.0f}", f"{int(run.true_inspected.sum())}/{len(run.true_inspected)}",
        str(run.off_steel_poses), f"{wall_s:.0f}",
    ]


HEADER = ["policy", "complete", "frames", "dist m", "mission s", "LB s", "ratio",
          "extra dist s", "accel s", "turn s", "compute s", "true", "off", "wall s"]


def _table(rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in [HEADER, *rows]) for i in range(len(HEADER))]
    line = lambda r: "  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True))  # noqa: E731
    return "\n".join([line(HEADER), line(["-" * w for w in widths]), *map(line, rows)])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="the truss with one policy")
    ap.add_argument("--seed", type=int, default=1, help="structure seed (widths, angles)")
    ap.add_argument("--shapes", nargs="+", default=["truss", "grid", "girders"])
    ap.add_argument("--policies", nargs="+", default=list(POLICIES), choices=POLICIES)
    args = ap.parse_args(argv)
    shapes = ["truss"] if args.quick else args.shapes
    policies = ["cheapest"] if args.quick else args.policies
    print(f"# bench/mission.py  seed {args.seed}  cpus {os.cpu_count()}  python "
          f"{platform.python_version()}  numpy {np.__version__}  shapely {shapely.__version__}"
          f"  load {os.getloadavg()[0]:.1f}")
    print("# one run per row; compute s is wall time on this machine (see the module "
          "docstring on repeatability)")
    for shape in shapes:
        structure = make_structure(shape, seed=args.seed)
        rows = []
        for policy in policies:
            t0 = time.perf_counter()
            run = simulate_mission(structure, policy=policy)  # type: ignore[arg-type]
            rows.append(_row(run, time.perf_counter() - t0))
            print(f"  {shape} {policy}: {rows[-1]}", file=sys.stderr, flush=True)
        print(f"\n## {shape} (seed {args.seed}, {len(structure.members)} members)")
        print(_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
