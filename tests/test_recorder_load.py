"""The recorder under load: a 10 Hz stream of 300k-point clouds for 30 s, with 50 Hz poses and
velocity commands beside it, loses no message (the file's counts against what was
published) and keeps up (its lag is reported: ``-rP`` or the junit properties).

The end of the stream is a marker published last at the lowest priority (it is scheduled
after everything published before it on every hop), and the recorder logs each new key when
its writer thread writes its first message: once the marker's line is in the log, every
message before it has been written.
"""

from __future__ import annotations

import re
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from bridgenav.msgs import (
    Header,
    PointCloudMsg,
    Pose2DMsg,
    RigidTransformMsg,
    RobotPoseMsg,
    VelocityCommandMsg,
    encode,
    keys,
)
from bridgenav.services.recorder import RAW_ENCODING
from bridgenav.services.runner import QOS
from bridgenav.transform import Transform

RID = "ara1"
SEED = 11
SECONDS = 30.0
N_POINTS = 300_000


def _publisher(session, key: str, kind: str):
    """The kind's priority, but BLOCK congestion control for every key: a publisher that
    drops (the poses' and commands' DROP) would lose messages before they reach the
    recorder; with BLOCK, a recorder that cannot keep up shows as the publisher running
    late (reported) rather than as a loss upstream of it."""
    q = QOS[kind]
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                     priority=q.priority, express=q.express)


@pytest.mark.integration
@pytest.mark.mission  # 300k-point clouds at 10 Hz take a core: not beside a mission
def test_a_30_s_stream_of_300k_point_clouds_loses_nothing(
        tmp_path: Path, launch, bridgenav_cmd, hub, open_session, tokens,
        record_property) -> None:
    out = tmp_path / "load.mcap"
    proc = launch([*bridgenav_cmd, "record", str(out), "--connect", hub.endpoint],
                  name="recorder")
    session = open_session(connect=[hub.endpoint])
    assert tokens(session).wait_present(keys.health(RID, "recorder"), 60), proc.stderr()
    points = np.random.default_rng(SEED).normal(size=(N_POINTS, 3)).astype(np.float32)
    extrinsic = RigidTransformMsg.from_transform(Transform.from_xyz_rpy([0.2, 0.0, 0.4]))
    clouds = _publisher(session, keys.cloud(RID), "point_cloud")
    poses = _publisher(session, keys.odom(RID), "robot_pose")
    cmds = _publisher(session, keys.cmd_vel(RID), "velocity_command")
    sent = {keys.cloud(RID): 0, keys.odom(RID): 0, keys.cmd_vel(RID): 0}
    late = []
    stop = threading.Event()

    def stream() -> None:  # 100 Hz ticks: clouds every 10th, poses and commands every 2nd
        start = time.monotonic()
        for tick in range(int(SECONDS * 100)):
            due = start + tick / 100
            if stop.wait(max(due - time.monotonic(), 0.0)):
                return
            late.append(time.monotonic() - due)
            now = time.time_ns()
            if tick % 10 == 0:
                clouds.put(encode(PointCloudMsg(
                    header=Header(stamp_ns=now, frame_id="camera", seq=tick // 10),
                    points=points, robot_pose=Pose2DMsg(x_m=0.0, y_m=0.0, yaw_rad=0.0),
                    camera_extrinsic=extrinsic)))
                sent[keys.cloud(RID)] += 1
            if tick % 2 == 0:
                poses.put(encode(RobotPoseMsg(header=Header(stamp_ns=now, frame_id="odom",
                                                            seq=tick // 2),
                                              x_m=tick * 1e-4, y_m=0.0, yaw_rad=0.0)))
                cmds.put(encode(VelocityCommandMsg(
                    header=Header(stamp_ns=now, frame_id="base_link", seq=tick // 2),
                    v_mps=0.1, omega_radps=0.0, expires_ns=now + 200_000_000)))
                sent[keys.odom(RID)] += 1
                sent[keys.cmd_vel(RID)] += 1

    writer = threading.Thread(target=stream)
    t0 = time.monotonic()
    writer.start()
    try:
        writer.join(SECONDS + 60)
    finally:
        stop.set()
    publish_s = time.monotonic() - t0
    marker = f"bridgenav/{RID}/test/end"
    session.put(marker, b"end", priority=zenoh.Priority.BACKGROUND,
                congestion_control=zenoh.CongestionControl.BLOCK)
    proc.wait_for_log(re.escape(f"recording {marker} "), 120)
    proc.signal(signal.SIGTERM)
    assert proc.wait(120) == 0, proc.stderr()[-3000:]
    with out.open("rb") as f:
        summary = make_reader(f).get_summary()
    counts = {summary.channels[c].topic: n
              for c, n in summary.statistics.channel_message_counts.items()
              if summary.channels[c].message_encoding == RAW_ENCODING}
    m = re.search(r"max lag ([\d.]+) s, mean lag ([\d.]+) s", proc.stderr())
    assert m is not None, proc.stderr()[-2000:]
    max_lag, mean_lag = float(m.group(1)), float(m.group(2))
    record_property("recorder_max_lag_s", max_lag)
    record_property("recorder_mean_lag_s", mean_lag)
    record_property("recorder_file_mb", out.stat().st_size / 1e6)
    print(f"\nrecorder under load: {sent[keys.cloud(RID)]} clouds of {N_POINTS} points, "
          f"{sent[keys.odom(RID)]} poses, {sent[keys.cmd_vel(RID)]} commands in "
          f"{publish_s:.1f} s (publisher late by at most {max(late):.3f} s); recorder max lag "
          f"{max_lag:.3f} s, mean lag {mean_lag:.4f} s; file {out.stat().st_size / 1e6:.0f} MB")
    out.unlink()  # about 1.5 GB: not kept for the next runs
    assert sent[keys.cloud(RID)] == 300
    assert {k: counts.get(k, 0) for k in sent} == sent
    assert counts[marker] == 1
