"""Benchmark of localisation and the steel map (bridgenav.registration, .localization, .steel_map).

A drive is the open postman route over every bar of a simulated layout (``truss``: 52 m,
``grid``), driven as rotate-translate moves at 0.2 m/s and 0.5 rad/s with a frame every
second of driving; odometry drifts with the defaults (2 % scale, 0.5 deg/m, seeded).

1. Registration time per frame: the distance-field Gauss-Newton (``field``, used) against
   point-to-point ICP (``icp``, scipy cKDTree) on the same frames, map and guesses; the
   error of each against the truth.
2. Pose error over the whole drive, map-frame pose against the truth at every frame:
   odometry alone, and localised (registration on). Cross- and along-track in the true
   heading's frame; along-track split by frames where registration constrained all three
   directions (a junction or bar end in view) and where it left one to odometry (a bar).
3. Steel-map memory per 100 m^2 seen, fusion time per frame, registration + fusion per
   frame against the 50 ms target.
4. The resolution: the outline of ``steel_geometry()`` against the true steel (inside the
   area seen) after fusing the drive's first frames at their true poses, 1-3 cm cells, a
   cell steel when it holds any point (fraction 0) or half its neighbourhood's typical
   count (0.5, used).

Timings are medians over the frames (best in brackets); the machine is shared, so they
are upper bounds. Usage: ``python bench/localisation.py [--quick] [--seed 1]
[--layouts truss grid]``.
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import platform
import statistics
import sys
import time
from dataclasses import dataclass, field

import numpy as np
import scipy
import shapely

from bridgenav.errors import BridgenavError
from bridgenav.localization import Localizer, LocalizerConfig, PlaneFrame, plane_frame
from bridgenav.postman import inspection_route
from bridgenav.registration import RegistrationError, register
from bridgenav.sim.camera import DepthCamera
from bridgenav.sim.drive import walk_poses
from bridgenav.sim.odometry import WheelOdometry
from bridgenav.sim.structures import SteelStructure, make_structure
from bridgenav.steel_map import SteelMap

SPEED_MPS, TURN_RADPS, FRAME_PERIOD_S = 0.2, 0.5, 1.0


@dataclass
class Drive:
    """One layout's drive: true poses of the frames, odometry poses, the frames."""

    name: str
    structure: SteelStructure
    truth: np.ndarray
    odom: np.ndarray
    frames: list[PlaneFrame | BridgenavError]
    length_m: float
    extra: dict[str, float] = field(default_factory=dict)


def make_drive(name: str, *, seed: int, max_frames: int | None) -> Drive:
    s = make_structure(name)
    ends = [v.id for v in s.graph.vertices if v.kind == "end"]
    route = inspection_route(s.graph, ends[0], ends[-1])
    poses = walk_poses(s.graph, route.walk, step_m=0.01, turn_step_rad=math.radians(1.0))
    d = np.diff(poses, axis=0)
    dt = np.maximum(np.hypot(d[:, 0], d[:, 1]) / SPEED_MPS, np.abs(d[:, 2]) / TURN_RADPS)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    idx = np.searchsorted(t, np.arange(0.0, t[-1], FRAME_PERIOD_S))[:max_frames]
    odo = WheelOdometry(poses[0], seed=seed)
    odom = [odo.pose]
    for a, b in itertools.pairwise(poses):
        odom.append(odo.update(a, b))
    cam = DepthCamera()
    frames: list[PlaneFrame | BridgenavError] = []
    for k, i in enumerate(idx):
        try:
            shot = cam.capture(s, poses[i], seed=seed * 100_000 + k)
            frames.append(plane_frame(shot.points, shot.extrinsic))
        except BridgenavError as err:
            frames.append(err)
    length = float(np.hypot(d[: idx[-1], 0], d[: idx[-1], 1]).sum())
    return Drive(name, s, poses[idx], np.array(odom)[idx], frames, length)


def _errors(est: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(N, 3): along, cross (m) and yaw (deg) of estimates in the true heading's frame."""
    e = est - truth
    c, s = np.cos(truth[:, 2]), np.sin(truth[:, 2])
    yaw = (e[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return np.column_stack([c * e[:, 0] + s * e[:, 1], -s * e[:, 0] + c * e[:, 1],
                            np.degrees(yaw)])


def _ms(v: list[float]) -> str:
    return f"{1e3 * statistics.median(v):7.1f} ({1e3 * min(v):5.1f})" if v else "     -"


def run_drive(drive: Drive, view: np.ndarray) -> dict[str, object]:
    """Localise along the drive; time registration (both methods) and fusion per frame."""
    loc = Localizer(LocalizerConfig())
    est, kinds = [], []
    t_field, t_icp, t_fuse, t_total, cpu_total = [], [], [], [], []
    err_field, err_icp = [], []
    for frame, odom, truth in zip(drive.frames, drive.odom, drive.truth, strict=True):
        guess = loc.map_pose(odom)
        if isinstance(frame, PlaneFrame) and loc.map.frames_fused:
            for method, times, errs in (("icp", t_icp, err_icp), ("field", t_field, err_field)):
                t0 = time.perf_counter()
                try:
                    reg = register(frame.xy, view, loc.map, guess, method=method,
                                   max_correction=loc.max_correction())
                except RegistrationError:
                    continue
                times.append(time.perf_counter() - t0)
                e = reg.optimum - truth
                errs.append(float(np.hypot(e[0], e[1])))
        c0 = time.process_time()
        out = loc.process(frame, view, odom)
        if "fuse" in out.timings_s:
            t_fuse.append(out.timings_s["fuse"])
            t_total.append(sum(out.timings_s.values()))
            cpu_total.append(time.process_time() - c0)
        est.append(out.pose)
        reg = out.registration
        kinds.append("none" if reg is None else "junction" if reg.n_constrained == 3 else "bar")
    known = loc.map.known_geometry().area
    return {"est": np.array(est), "kinds": kinds, "field": t_field, "icp": t_icp,
            "fuse": t_fuse, "total": t_total, "cpu": cpu_total, "err_field": err_field,
            "err_icp": err_icp,
            "memory_per_100m2": loc.map.memory_bytes / known * 100.0 if known else math.nan,
            "known_m2": known, "tiles": loc.map.n_tiles}


def resolution_table(drive: Drive, view: np.ndarray, n_frames: int) -> None:
    print(f"\n4. Resolution: {drive.name}, first {n_frames} frames fused at their true poses; "
          "outline of steel_geometry() against the true steel within the area seen")
    print(f"{'cell':>6} {'fraction':>8} {'mean offset':>12} {'signed':>8} {'steel missed':>13} "
          f"{'holes':>6} {'MB/100 m2':>10} {'fuse ms':>14}")
    for res, fraction in itertools.product((0.01, 0.02, 0.03), (0.0, 0.5)):
        m = SteelMap(resolution_m=res)
        times = []
        for frame, pose in zip(drive.frames[:n_frames], drive.truth[:n_frames], strict=True):
            if isinstance(frame, PlaneFrame):
                t0 = time.perf_counter()
                m.fuse(frame.xy, view, pose=pose, min_fraction=fraction)
                times.append(time.perf_counter() - t0)
        seen = m.known_geometry().buffer(-0.05)
        steel = m.steel_geometry().intersection(seen)
        truth = drive.structure.steel.intersection(seen)
        outline = truth.boundary.intersection(seen).length
        mean = steel.symmetric_difference(truth).area / outline
        signed = (steel.area - truth.area) / outline
        missed = truth.difference(steel).area / truth.area
        holes = sum(len(p.interiors) for p in getattr(steel, "geoms", [steel]))
        mb = m.memory_bytes / m.known_geometry().area * 100 / 1e6
        print(f"{res * 100:4.0f} cm {fraction:8.1f} {mean * 100:9.2f} cm {signed * 100:+6.2f} cm "
              f"{100 * missed:11.2f} % {holes:6d} {mb:10.2f} {_ms(times):>14}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="the truss's first 40 frames only")
    ap.add_argument("--seed", type=int, default=1, help="odometry and camera seed")
    ap.add_argument("--layouts", nargs="+", choices=("truss", "grid"),
                    default=("truss", "grid"), help="which drives (default both)")
    args = ap.parse_args()
    print(f"bench/localisation.py seed {args.seed}, {os.cpu_count()} CPUs, "
          f"python {platform.python_version()}, numpy {np.__version__}, scipy "
          f"{scipy.__version__}, shapely {shapely.__version__}; frames every "
          f"{FRAME_PERIOD_S:g} s at {SPEED_MPS} m/s, {TURN_RADPS} rad/s; odometry 2 %, 0.5 deg/m")
    view = DepthCamera().view_xy()
    layouts = ("truss",) if args.quick else tuple(args.layouts)
    drives = [make_drive(n, seed=args.seed, max_frames=40 if args.quick else None)
              for n in layouts]
    results = {d.name: run_drive(d, view) for d in drives}

    print("\n1. Registration time per frame (ms, median (best)) and error of the optimum "
          "against the truth (mm, median / max), same frames, map and guesses")
    print(f"{'layout':8} {'frames':>6} {'field ms':>15} {'icp ms':>15} {'icp/field':>9} "
          f"{'field mm':>13} {'icp mm':>13}")
    for d in drives:
        r = results[d.name]
        ratio = statistics.median(r["icp"]) / statistics.median(r["field"])
        print(f"{d.name:8} {len(r['field']):6d} {_ms(r['field']):>15} {_ms(r['icp']):>15} "
              f"{ratio:9.2f} "
              f"{1e3 * statistics.median(r['err_field']):5.1f} / {1e3 * max(r['err_field']):5.1f}"
              f" {1e3 * statistics.median(r['err_icp']):5.1f} / {1e3 * max(r['err_icp']):5.1f}")

    print("\n2. Map-frame pose against the truth at every frame (max |error|; cm, deg)")
    print(f"{'layout':8} {'drive m':>7} {'frames':>6} {'mode':12} {'cross':>7} {'along':>7} "
          f"{'yaw':>6} {'along@bar':>9} {'along@junction':>14}")
    for d in drives:
        r = results[d.name]
        for mode, est in (("odometry", d.odom), ("localised", r["est"])):
            e = _errors(est, d.truth)
            kinds = np.array(r["kinds"])
            bar = np.abs(e[kinds == "bar", 0]).max() * 100 if (kinds == "bar").any() else math.nan
            junc = (np.abs(e[kinds == "junction", 0]).max() * 100
                    if (kinds == "junction").any() else math.nan)
            if mode == "odometry":
                bar = junc = math.nan
            print(f"{d.name:8} {d.length_m:7.1f} {len(est):6d} {mode:12} "
                  f"{np.abs(e[:, 1]).max() * 100:7.2f} {np.abs(e[:, 0]).max() * 100:7.2f} "
                  f"{np.abs(e[:, 2]).max():6.2f} {bar:9.2f} {junc:14.2f}")
        kinds = r["kinds"]
        print(f"{'':8} registration constrained 3/3 in {kinds.count('junction')} frames, "
              f"2/3 in {kinds.count('bar')}, none (first frame / failed) in "
              f"{kinds.count('none')}")

    print("\n3. Steel map: memory and per-frame time (ms, median (best))")
    print(f"{'layout':8} {'seen m2':>8} {'tiles':>6} {'MB/100 m2':>10} {'fuse ms':>15} "
          f"{'register+fuse ms':>17} {'  (CPU time ms)':>16} {'target':>7}")
    for d in drives:
        r = results[d.name]
        print(f"{d.name:8} {r['known_m2']:8.1f} {r['tiles']:6d} "
              f"{r['memory_per_100m2'] / 1e6:10.2f} {_ms(r['fuse']):>15} "
              f"{_ms(r['total']):>17} {_ms(r['cpu']):>16} {'50 ms':>7}")
    print(f"load average at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs "
          "(wall times above include waiting for a CPU; CPU time does not)")

    resolution_table(drives[0], view, 10 if args.quick else 30)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
