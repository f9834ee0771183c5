"""Recording benchmarks: MCAP writing against raw file writes, file sizes, replay timing.

Usage: ``python bench/record.py [--quick]``

Tables (inputs built outside the timer; each case repeated; median and best):

1. Throughput: one second of the demo's traffic at the target rates (10 Hz x 300k-point
   clouds, 50 Hz poses, 50 Hz velocity commands, 2 Hz mission status and control progress,
   1 path and 1 structure), written by :class:`RecordingWriter` (the recorder's writer
   thread: decode, Foxglove conversion, MCAP framing, compression) against raw
   ``file.write`` of the same bytes in the same run. MB/s and messages/s of bridgenav
   payload; "realtime x" is how many seconds of traffic one second of writing absorbs (>= 1:
   the recorder keeps up), by wall time and by this process's CPU time (what one free core
   does: on a loaded machine the wall time also counts waiting for a core). The load
   average is printed with the table.
2. File size of that second with and without compression (and without the Foxglove
   channels, which double the clouds).
3. Replay timing: a recording of poses at 50 Hz and clouds at 10 Hz replayed through a hub
   (``bridgenav.services.replay``, in-process) to a subscriber; the error of each arrival
   against the recorded schedule (arrival - first arrival - recorded offset / rate).

The clouds are simulator frames (``DepthCamera`` 1280 x 720 over the demo's T), cut to
300 000 points, so compression sees real depth data rather than noise.
"""

from __future__ import annotations

import argparse
import os
import platform
import socket
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import mcap
import numpy as np
import zenoh
import zstandard

from bridgenav.config import ReplaySettings, ZenohSettings
from bridgenav.msgs import (
    ControlProgressMsg,
    Header,
    MissionState,
    MissionStatusMsg,
    PathMsg,
    PointCloudMsg,
    Pose2DMsg,
    RigidTransformMsg,
    RobotPoseMsg,
    VelocityCommandMsg,
    encode,
    keys,
)
from bridgenav.services import replay, runner
from bridgenav.services.recorder import RecordingWriter
from bridgenav.sim.camera import CameraConfig, DepthCamera, mount
from bridgenav.sim.structures import make_structure

SEED = 42
N_POINTS = 300_000
RID = "ara1"


def _clouds(n: int, seed: int) -> list[np.ndarray]:
    structure = make_structure("T", seed=1)
    cam = DepthCamera(CameraConfig(width_px=1280, height_px=720, extrinsic=mount("mast")))
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        x, y, yaw = structure.view_pose
        pose = (x + rng.normal(0, 0.05), y + rng.normal(0, 0.05), yaw + rng.normal(0, 0.05))
        pts = cam.capture(structure, pose, seed=seed + i).points
        reps = -(-N_POINTS // len(pts))
        out.append(np.ascontiguousarray(np.tile(pts, (reps, 1))[:N_POINTS], dtype=np.float32))
    return out


def traffic(seconds: float, seed: int = SEED) -> list[tuple[str, bytes, int]]:
    """(key, bytes, receipt_ns) of ``seconds`` of the demo's traffic at the target rates."""
    rng = np.random.default_rng(seed)
    clouds = _clouds(min(10, max(1, int(10 * seconds))), seed)
    t0 = 1_800_000_000_000_000_000
    extr = RigidTransformMsg.from_transform(mount("mast"))
    items: list[tuple[int, str, bytes]] = []
    for i in range(int(10 * seconds)):
        t = t0 + i * 100_000_000
        msg = PointCloudMsg(header=Header(stamp_ns=t, frame_id="camera", seq=i),
                            points=clouds[i % len(clouds)],
                            robot_pose=Pose2DMsg(x_m=1.0, y_m=0.5, yaw_rad=0.1),
                            camera_extrinsic=extr)
        items.append((t, keys.cloud(RID), encode(msg)))
    for i in range(int(50 * seconds)):
        t = t0 + i * 20_000_000
        x, y = 0.002 * i, 0.001 * i
        items.append((t, keys.pose(RID), encode(RobotPoseMsg(
            header=Header(stamp_ns=t, frame_id="map", seq=i), x_m=x, y_m=y, yaw_rad=0.1,
            v_mps=0.1, omega_radps=0.0))))
        items.append((t + 1000, keys.cmd_vel(RID), encode(VelocityCommandMsg(
            header=Header(stamp_ns=t, frame_id="base_link", seq=i), v_mps=0.1,
            omega_radps=0.05, expires_ns=t + 200_000_000))))
    for i in range(int(2 * seconds)):
        t = t0 + i * 500_000_000
        items.append((t, keys.status(RID), encode(MissionStatusMsg(
            header=Header(stamp_ns=t, frame_id="map", seq=i), state=MissionState.EXECUTING,
            progress=0.5))))
        items.append((t, keys.progress(RID), encode(ControlProgressMsg(
            header=Header(stamp_ns=t, frame_id="map", seq=i), plan_id=1, state="tracking",
            elapsed_s=i / 2, duration_s=60.0))))
    items.append((t0, keys.path(RID), encode(PathMsg(
        header=Header(stamp_ns=t0, frame_id="map"), plan_id=1,
        poses=rng.normal(size=(2000, 3)), length_m=8.0))))
    items.sort(key=lambda x: x[0])
    return [(k, b, t) for t, k, b in items]


def _time(fn: Callable[[], object], repeat: int) -> tuple[float, float, float]:
    """Best and median wall time, and median CPU time of this process (s)."""
    fn()
    ts, cpu = [], []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        fn()
        ts.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return min(ts), statistics.median(ts), statistics.median(cpu)


def bench_throughput(items, seconds: float, repeat: int, tmp: Path) -> None:
    payload = sum(len(b) for _, b, _ in items)
    path = tmp / "bench.mcap"

    def raw() -> None:
        with open(path, "wb") as f:
            for _, b, _ in items:
                f.write(b)
            f.flush()
            os.fsync(f.fileno())

    def recorded(**kw) -> Callable[[], None]:
        def run() -> None:
            w = RecordingWriter(path, **kw)
            for key, b, t in items:
                w.write_message(key, b, t)
            w.finish()
            with open(path, "rb") as f:
                os.fsync(f.fileno())
        return run

    cases = [("raw file.write (baseline)", raw, None),
             ("MCAP, no compression, bridgenav only", recorded(compression="none",
                                                               foxglove=False), None),
             ("MCAP, zstd, bridgenav only", recorded(foxglove=False), None),
             ("MCAP, zstd + Foxglove, clouds at 100k (default)",
              recorded(cloud_max_points=100_000), None),
             ("MCAP, zstd + Foxglove, clouds whole", recorded(), None)]
    print(f"\n1. Throughput: {seconds:g} s of traffic, {len(items)} messages, "
          f"{payload / 1e6:.1f} MB of bridgenav payload; {repeat} runs")
    print(f"{'case':48s} {'median s':>9s} {'best s':>8s} {'CPU s':>7s} {'MB/s':>8s} "
          f"{'msgs/s':>9s} {'x raw':>7s} {'realtime x':>10s} {'(CPU)':>7s}")
    base = None
    sizes = {}
    for name, fn, _ in cases:
        best, med, cpu = _time(fn, repeat)
        base = base or med
        sizes[name] = path.stat().st_size
        print(f"{name:48s} {med:9.3f} {best:8.3f} {cpu:7.3f} {payload / med / 1e6:8.1f} "
              f"{len(items) / med:9.0f} {med / base:7.2f} {seconds / med:10.2f} "
              f"{seconds / max(cpu, 1e-9):7.2f}")
    print("realtime x: seconds of traffic written per second (wall); (CPU): per CPU second "
          "of this process, what one free core would do")
    print(f"\n2. File size of the {seconds:g} s ({payload / 1e6:.1f} MB payload)")
    print(f"{'case':48s} {'MB':>8s} {'x payload':>10s}")
    for name, size in sizes.items():
        print(f"{name:48s} {size / 1e6:8.1f} {size / payload:10.3f}")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def bench_replay(seconds: float, rate: float, tmp: Path) -> None:
    path = tmp / "replay.mcap"
    items = [it for it in traffic(seconds) if it[0] in (keys.pose(RID), keys.cloud(RID))]
    w = RecordingWriter(path, foxglove=False)
    for key, b, t in items:
        w.write_message(key, b, t)
    w.finish()
    door = f"tcp/127.0.0.1:{_free_port()}"
    hub = zenoh.open(runner.zenoh_config(ZenohSettings(mode="router", listen=(door,),
                                                       connect=())))
    sub_session = zenoh.open(runner.zenoh_config(ZenohSettings(connect=(door,))))
    arrivals: list[tuple[int, str]] = []
    lock = threading.Lock()

    def on(sample: zenoh.Sample) -> None:
        with lock:
            arrivals.append((time.monotonic_ns(), str(sample.key_expr)))

    sub = sub_session.declare_subscriber(f"bridgenav/{RID}/**", on)
    settings = ReplaySettings(input=path, rate=rate, zenoh=ZenohSettings(connect=(door,)))
    stats = replay.run(settings)
    deadline = time.monotonic() + 10
    while len(arrivals) < len(items) and time.monotonic() < deadline:
        time.sleep(0.01)
    sub.undeclare()
    sub_session.close()
    hub.close()
    # Each key arrives in order (priorities reorder keys, not one key's messages): pair the
    # i-th arrival of a key with its i-th recorded message; the constant offset between the
    # two clocks is removed (the median), what is left is the replay's timing error.
    errs = []
    for key in (keys.pose(RID), keys.cloud(RID)):
        rec = np.array([t for k, _, t in items if k == key], dtype=np.float64)
        arr = np.array([t for t, k in arrivals if k == key], dtype=np.float64)
        n = min(len(rec), len(arr))
        errs.append(arr[:n] - rec[:n] / rate)
    err = np.concatenate(errs)
    err_ms = np.abs(err - np.median(err)) / 1e6
    print(f"\n3. Replay timing: {len(items)} messages ({seconds:g} s of 50 Hz poses + 10 Hz "
          f"clouds) at rate {rate:g}, {len(arrivals)} received (poses are DROP, as recorded)")
    print(f"{'|error| vs recorded schedule':30s} {'median ms':>10s} {'p99 ms':>8s} "
          f"{'max ms':>8s}")
    print(f"{'arrival at a subscriber':30s} {np.median(err_ms):10.2f} "
          f"{np.percentile(err_ms, 99):8.2f} {np.max(err_ms):8.2f}")
    if stats is not None:
        print(f"{'publication (replay itself)':30s} {1e3 * stats.mean_late_s:10.2f} "
              f"{'':>8s} {1e3 * stats.max_late_s:8.2f}   (mean and max lateness)")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer seconds and runs")
    args = ap.parse_args(argv)
    runner.configure_logging("WARNING")
    seconds, repeat = (1.0, 2) if args.quick else (3.0, 5)
    print(f"bench/record.py: seed {SEED}, {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}, mcap {mcap.__version__}, zstandard "
          f"{zstandard.__version__}, foxglove-sdk {_sdk_version()}, "
          f"numpy {np.__version__}; load average {os.getloadavg()[0]:.1f}")
    items = traffic(seconds)
    with tempfile.TemporaryDirectory(prefix="bench-record-") as tmp:
        bench_throughput(items, seconds, repeat, Path(tmp))
        bench_replay(2.0 if args.quick else 5.0, 1.0, Path(tmp))
    sys.stdout.flush()


def _sdk_version() -> str:
    from importlib.metadata import version

    return version("foxglove-sdk")


if __name__ == "__main__":
    main()
