"""Benchmark of one frame's preprocessing (bridgenav.preprocess) and of cloud file I/O.

Three tables:

1. ``preprocess`` on camera frames: median and best wall time over repeated calls, the median
   of each step, and the sizes (raw points N, voxels M, points on the plane). Frames come from
   the simulated depth camera (``bridgenav.sim.camera``) when it is installed: a flat steel
   plate filling the view (about 400 000 points, the largest frame the default sensor makes),
   the same plate from the default mast mount (the most voxels), and the view-pose frames of
   the truss deck and the cross. A synthetic frame is always added (it needs no simulator):
   a 400 000-pixel depth image of a plate with noise, 5 % NaN dropouts and 0.1 % strays.
2. The voxel step against a comparison-sort baseline on the same points: ``np.unique`` with
   ``return_inverse`` and ``np.bincount`` centroids.
3. Read and write of the 400 000-point frame as PCD (binary, binary_compressed, ascii), PLY
   and NPY through ``bridgenav.cloud``, against ``np.save``/``np.load`` of the same buffer
   (and a plain copy), plus pypcd4's own reader as a reference.

Usage: ``python bench/preprocess.py [--quick] [--seed 7]``. Target (issue 2): preprocessing a
400k-point frame in under 60 ms median on the 2-core machine.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import importlib.util
import math
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from bridgenav import cloud
from bridgenav.preprocess import (
    PreprocessConfig,
    Preprocessed,
    StepDurations,
    preprocess,
    voxel_downsample,
)
from bridgenav.transform import Transform


@dataclass(frozen=True)
class Case:
    label: str
    points: np.ndarray  # (N, 3) float32, camera frame
    transform: Transform  # base_link <- camera


def _timed(fn: Callable[[], object], repeat: int, warmup: int = 1) -> list[float]:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def synthetic_frame(seed: int) -> Case:
    """A depth image of a flat plate without the simulator: an 800 x 500 pinhole camera
    (87 x 58 degrees) 1.2 m above z = 0 of base_link, 60 degrees down and rolled 5 degrees;
    depth noise 0.5 mm + 1.5 mm/m^2 z^2 along each ray; 5 % dropouts kept as NaN (an organized
    cloud) and 0.1 % stray returns at a random depth. 400 000 points in pixel order."""
    rng = np.random.default_rng(seed)
    width, height = 800, 500
    u = np.tan(math.radians(87 / 2)) * np.linspace(-1.0, 1.0, width)
    v = np.tan(math.radians(58 / 2)) * np.linspace(-1.0, 1.0, height)
    rays = np.stack(np.broadcast_arrays(u[None, :], v[:, None], 1.0), -1).reshape(-1, 3)
    body_optical = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    pose = Transform.from_xyz_rpy([0.0, 0.0, 1.2], [math.radians(5), math.radians(60), 0.0])
    t_base_cam = Transform(pose.rotation @ body_optical, pose.translation)
    down = rays @ t_base_cam.rotation.T  # ray directions in base_link, per unit depth
    depth = -t_base_cam.translation[2] / down[:, 2]  # depth at which each ray meets z = 0
    depth += rng.standard_normal(len(depth)) * (0.0005 + 0.0015 * depth**2)
    stray = rng.random(len(depth)) < 0.001
    depth[stray] = rng.uniform(0.3, 3.0, int(stray.sum()))
    depth[rng.random(len(depth)) < 0.05] = np.nan
    cam = (rays * depth[:, None]).astype(np.float32)
    return Case("synthetic depth image of a plate (no simulator)", cam, t_base_cam)


def looking_down(*, height_m: float, pitch_down_deg: float) -> Transform:
    """``base_link <- camera`` of an optical camera (z forward, x right, y down) above the
    origin, looking forward and ``pitch_down_deg`` below the horizontal."""
    body_optical = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    pitch = Transform.from_xyz_rpy([0.0, 0.0, height_m], [0.0, math.radians(pitch_down_deg), 0])
    return Transform(pitch.rotation @ body_optical, pitch.translation)


def sim_frames(seed: int, quick: bool) -> list[Case]:
    """Frames of the simulated depth camera (empty when the simulator is not installed)."""
    if importlib.util.find_spec("bridgenav.sim.camera") is None:
        return []
    import shapely

    from bridgenav.sim import camera as cam
    from bridgenav.sim.structures import SteelStructure, make_structure
    from bridgenav.structure_graph import StructureGraph

    plate = SteelStructure(
        name="plate", seed=0, members=(), junctions=(), graph=StructureGraph((), ()),
        steel=shapely.box(-20.0, -20.0, 20.0, 20.0), view_pose=np.zeros(3),
    )  # fmt: skip
    down = cam.CameraConfig(extrinsic=looking_down(height_m=1.2, pitch_down_deg=75.0))
    shots = [("sim plate, full view (1.2 m up, 75 deg down)", cam.DepthCamera(down), plate,
              np.zeros(3))]  # fmt: skip
    if not quick:
        shots.append(("sim plate, default mast mount", cam.DepthCamera(), plate, np.zeros(3)))
        for shape in ("truss", "cross"):
            s = make_structure(shape, seed=0)
            shots.append((f"sim {shape}, view pose", cam.DepthCamera(), s, s.view_pose))
    cases = []
    for label, camera, structure, pose in shots:
        frame = camera.capture(structure, pose, seed=seed)
        cases.append(Case(label, np.asarray(frame.points), frame.extrinsic))
    return cases


def bench_preprocess(cases: list[Case], repeat: int) -> None:
    steps = [f.name for f in fields(StepDurations)]
    print("\n## 1. preprocess(points, transform=T_base_link_camera), default PreprocessConfig")
    cfg = PreprocessConfig()
    print(f"voxel {cfg.voxel_m} m, k = {cfg.outlier_neighbours}, std ratio "
          f"{cfg.outlier_std_ratio}, RANSAC {cfg.plane_hypotheses} hypotheses (the best 32 "
          f"scored again on {cfg.plane_score_points} points), {cfg.plane_distance_m} m; "
          f"{repeat} runs each\n")
    head = ["input", "N raw", "M voxels", "on plane", "median ms", "best ms",
            *(s.removesuffix("_s") + " ms" for s in steps)]  # fmt: skip
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for case in cases:
        results: list[Preprocessed] = []

        def run(case: Case = case, results: list[Preprocessed] = results) -> None:
            results.append(preprocess(case.points, transform=case.transform))

        times = _timed(run, repeat)
        last = results[-1]
        r = last.removed
        m = len(last.xy) + r.off_plane + r.outliers
        per_step = [statistics.median(getattr(x.durations, s) for x in results[-repeat:])
                    for s in steps]  # fmt: skip
        row = [case.label, f"{len(case.points):,}", f"{m:,}", f"{len(last.xy):,}",
               f"{statistics.median(times) * 1e3:.1f}", f"{min(times) * 1e3:.1f}",
               *(f"{v * 1e3:.1f}" for v in per_step)]  # fmt: skip
        print("| " + " | ".join(row) + " |")
    print("\n(a step's column is its median over the runs; the steps need not add up to the "
          "median of the whole)")  # fmt: skip


def bench_voxel(case: Case, repeat: int) -> None:
    pts = case.transform.apply(case.points)
    pts = pts[np.isfinite(pts).all(axis=1)]
    voxel = PreprocessConfig().voxel_m

    def reference() -> np.ndarray:
        keys = np.floor(pts / voxel + 0.5).astype(np.int64)
        keys -= keys.min(axis=0)
        span = keys.max(axis=0) + 1
        flat = keys[:, 0] + span[0] * (keys[:, 1] + span[1] * keys[:, 2])
        _, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
        sums = np.stack([np.bincount(inverse, weights=pts[:, i]) for i in range(3)], axis=1)
        return sums / counts[:, None]

    ours = statistics.median(_timed(lambda: voxel_downsample(pts, voxel_m=voxel), repeat))
    base = statistics.median(_timed(reference, repeat))
    print(f"\n## 2. voxel downsampling of {len(pts):,} points ({case.label}), {voxel} m")
    print("\n| method | median ms | ratio to baseline |\n|---|---|---|")
    print(f"| baseline: np.unique(return_inverse) + np.bincount | {base * 1e3:.1f} | 1.00 |")
    print(f"| voxel_downsample (16-bit LSD radix argsort + reduceat) | {ours * 1e3:.1f} | "
          f"{ours / base:.2f} |")  # fmt: skip
    print("(voxel_downsample includes its input checks and the (N, 3) -> (3, N) copy)")


def bench_io(points: np.ndarray, repeat: int, quick: bool) -> None:
    pts = np.ascontiguousarray(points, dtype=np.float32)
    rows: list[tuple[str, str, int, float, float, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        base_path = Path(tmp) / "baseline.npy"
        save = statistics.median(_timed(lambda: np.save(base_path, pts), repeat))
        load = statistics.median(_timed(lambda: np.load(base_path), repeat))
        copy = statistics.median(_timed(pts.copy, repeat))
        mb = base_path.stat().st_size / 1e6
        cases = [(".pcd", "binary"), (".pcd", "binary_compressed"), (".ply", "binary"),
                 (".ply", "binary_big_endian"), (".npy", "binary")]  # fmt: skip
        if not quick:
            cases += [(".pcd", "ascii"), (".ply", "ascii")]
        for suffix, encoding in cases:
            path = Path(tmp) / f"c{suffix}"
            n = repeat if encoding != "ascii" else 1  # text: seconds per run
            w = statistics.median(_timed(lambda p=path, e=encoding: cloud.write(p, pts, encoding=e),
                                         n))  # fmt: skip
            r = statistics.median(_timed(lambda p=path: cloud.read(p), n))
            rows.append((suffix[1:], encoding, n, path.stat().st_size / 1e6, w, r))
        from pypcd4 import PointCloud

        path = Path(tmp) / "c.pcd"
        cloud.write(path, pts, encoding="binary")
        ref = statistics.median(
            _timed(lambda: PointCloud.from_path(path).numpy(("x", "y", "z")), repeat)
        )
    print(f"\n## 3. cloud file I/O, {len(pts):,} points (float32 x, y, z), median of the runs")
    print("\n| format | encoding | runs | file MB | write ms | read ms | write / np.save | "
          "read / np.load |\n|---|---|---|---|---|---|---|---|")  # fmt: skip
    print(f"| baseline: np.save / np.load | - | {repeat} | {mb:.1f} | {save * 1e3:.1f} | "
          f"{load * 1e3:.1f} | 1.00 | 1.00 |")  # fmt: skip
    print(f"| baseline: in-memory copy | - | {repeat} | - | - | {copy * 1e3:.2f} | - | "
          f"{copy / load:.2f} |")  # fmt: skip
    for fmt, enc, n, size, w, r in rows:
        print(f"| {fmt} | {enc} | {n} | {size:.1f} | {w * 1e3:.1f} | {r * 1e3:.1f} | "
              f"{w / save:.2f} | {r / load:.2f} |")  # fmt: skip
    print(f"| reference: pypcd4 PointCloud.from_path + numpy() | binary | {repeat} | - | - | "
          f"{ref * 1e3:.1f} | - | {ref / load:.2f} |")


def _versions() -> str:
    names = ["numpy", "scipy", "pypcd4", "plyfile", "python-neo-lzf"]
    found = []
    for name in names:
        try:
            found.append(f"{name} {importlib.metadata.version(name)}")
        except importlib.metadata.PackageNotFoundError:
            found.append(f"{name} ?")
    return ", ".join(found)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer frames and runs (< 60 s)")
    parser.add_argument("--seed", type=int, default=7, help="seed of the frames")
    args = parser.parse_args(argv)
    repeat = 5 if args.quick else 25

    load1, load5, _ = os.getloadavg()
    print(f"# bench/preprocess.py  seed {args.seed}  CPUs {os.cpu_count()}  load average "
          f"{load1:.2f} (1 min) {load5:.2f} (5 min)")  # fmt: skip
    print(f"python {platform.python_version()}, {_versions()}")
    synthetic = synthetic_frame(args.seed)
    cases = sim_frames(args.seed, args.quick)
    if not cases:
        print("(bridgenav.sim.camera not installed: synthetic frame only)")
    cases.append(synthetic)
    bench_preprocess(cases, repeat)
    bench_voxel(cases[0], repeat)
    bench_io(cases[0].points, repeat, args.quick)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
