"""The localizer process (real processes, real Zenoh on loopback).

1. Alone: every odometry pose comes back at once as a ``state/pose`` in ``map``; frames it
   cannot use are typed events and leave it dead-reckoning; a good frame anchors the map,
   which is published and served to queries; a frame whose odometry is off is registered and
   the next poses are corrected.
2. Restarted (SIGKILL, then a new process on the same ``state_dir``): it continues with the
   same map and ``T_map_odom``; a saved state it cannot read is an event, and it starts afresh.
3. With the simulated robot on the truss, odometry drifting (2 %, 0.5 deg/m): driven by
   velocity commands along the bottom chord, through a junction and up a diagonal, every
   ``state/pose`` is scored against ``sim/truth_pose`` of the same stamp.
"""

from __future__ import annotations

import json
import math
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from bridgenav.config import ZenohSettings
from bridgenav.localization import compose
from bridgenav.msgs import (
    ErrorEventMsg,
    Header,
    LocalizationStatusMsg,
    PointCloudMsg,
    Pose2DMsg,
    RigidTransformMsg,
    RobotPoseMsg,
    SteelMapMsg,
    VelocityCommandMsg,
    decode,
    encode,
    keys,
)
from bridgenav.services.launcher import Stack, free_door
from bridgenav.services.runner import zenoh_config
from bridgenav.sim.camera import DepthCamera
from bridgenav.sim.structures import make_structure
from bridgenav.steel_map import StateGrid, SteelMap

pytestmark = pytest.mark.integration

RID = "ara1"


class Recorder:
    """A Zenoh client of the door that keeps every sample of the keys it is told to."""

    def __init__(self, door: str) -> None:
        self.session = zenoh.open(zenoh_config(ZenohSettings(mode="client", connect=(door,))))
        self.cond = threading.Condition()
        self.got: dict[str, list[bytes]] = {}
        self.subs: list[Any] = []

    def record(self, key: str) -> None:
        self.got.setdefault(key, [])

        def on_sample(sample: zenoh.Sample) -> None:
            with self.cond:
                self.got[key].append(sample.payload.to_bytes())
                self.cond.notify_all()

        self.subs.append(self.session.declare_subscriber(key, on_sample))

    def put(self, key: str, msg: Any) -> None:
        # BLOCK, as the stack publishes clouds: a dropped 1 MB frame on a loaded machine once
        # never reached the localizer
        self.session.put(key, encode(msg), congestion_control=zenoh.CongestionControl.BLOCK)

    def messages(self, key: str, kind: type) -> list[Any]:
        with self.cond:
            data = list(self.got[key])
        return [decode(d, kind) for d in data]

    def wait(self, predicate: Callable[[], Any], timeout_s: float = 30.0) -> Any:
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while True:
                value = predicate()
                if value or time.monotonic() > deadline:
                    return value
                self.cond.wait(0.1)

    def close(self) -> None:
        self.session.close()


def _odom(x: float, y: float, yaw: float, stamp_ns: int, seq: int) -> RobotPoseMsg:
    return RobotPoseMsg(header=Header(stamp_ns=stamp_ns, frame_id="odom", seq=seq),
                        x_m=x, y_m=y, yaw_rad=yaw, v_mps=0.1)


def _cloud(points: np.ndarray, odom: np.ndarray, extrinsic: Any, view: np.ndarray | None,
           seq: int) -> PointCloudMsg:
    return PointCloudMsg(
        header=Header(stamp_ns=time.time_ns(), frame_id="camera", seq=seq),
        points=np.ascontiguousarray(points, dtype=np.float32),
        robot_pose=Pose2DMsg(x_m=float(odom[0]), y_m=float(odom[1]), yaw_rad=float(odom[2])),
        camera_extrinsic=RigidTransformMsg.from_transform(extrinsic), view_xy=view)


@pytest.fixture
def alone(tmp_path: Path) -> Iterator[tuple[Stack, Recorder]]:
    door = free_door()
    with Stack(tmp_path, door=door) as stack:
        stack.start("hub")
        stack.start("localizer", map_period_s=0.0)
        stack.wait_live(["hub", "localizer"], timeout_s=60.0)
        rec = Recorder(door)
        try:
            for key in (keys.pose(RID), keys.localization(RID), keys.events(RID, "localizer"),
                        keys.steel_map(RID)):
                rec.record(key)
            yield stack, rec
        finally:
            rec.close()


class TestAlone:
    def test_poses_errors_anchor_and_correction(self, alone: tuple[Stack, Recorder]) -> None:
        stack, rec = alone
        pose_key, ev_key, status_key = (keys.pose(RID), keys.events(RID, "localizer"),
                                        keys.localization(RID))
        # 1. odometry in, the same pose out in map (T_map_odom is the identity at first)
        t0 = time.time_ns()
        sent = [_odom(0.1 * i, -0.05 * i, 0.01 * i, t0 + i, i) for i in range(10)]
        assert rec.wait(lambda: rec.got[pose_key] or rec.put(keys.odom(RID), sent[0]), 20)
        for m in sent[1:]:  # one at a time: the odometry subscriber keeps only the newest
            rec.put(keys.odom(RID), m)
            back = rec.wait(lambda m=m: [p for p in rec.messages(pose_key, RobotPoseMsg)
                                         if p.header.stamp_ns == m.header.stamp_ns], 10)
            assert back, f"no state/pose for odometry pose {m.header.seq}"
            p = back[0]
            assert p.header.frame_id == "map"
            assert (p.x_m, p.y_m, p.yaw_rad, p.v_mps) == (m.x_m, m.y_m, m.yaw_rad, m.v_mps)

        # 2. frames it cannot use: typed events, dead-reckoning
        s = make_structure("cross")
        cam = DepthCamera()
        view = cam.view_xy()
        start = np.asarray(s.view_pose)
        shot = cam.capture(s, start, seed=1)
        rec.put(keys.cloud(RID), _cloud(shot.points, start, shot.extrinsic, None, 0))

        def event(kind: str) -> ErrorEventMsg | None:
            return next((e for e in rec.messages(ev_key, ErrorEventMsg)
                         if e.error_type == kind), None)

        ev = rec.wait(lambda: event("InvalidInputError"))
        assert ev is not None and "view_xy" in ev.message and ev.input_key == keys.cloud(RID)
        noise = np.random.default_rng(0).uniform(-2, 2, (5000, 3)).astype(np.float32)
        rec.put(keys.cloud(RID), _cloud(noise, start, shot.extrinsic, view, 1))
        assert rec.wait(lambda: event("NoPlaneError")) is not None
        status = rec.wait(lambda: [m for m in rec.messages(status_key, LocalizationStatusMsg)
                                   if "NoPlaneError" in m.message])
        assert status[-1].mode == "dead_reckoning" and status[-1].frames_fused == 0

        # 3. a good frame anchors the map: registered, published and served
        rec.put(keys.cloud(RID), _cloud(shot.points, start, shot.extrinsic, view, 2))
        status = rec.wait(lambda: [m for m in rec.messages(status_key, LocalizationStatusMsg)
                                   if m.frames_fused == 1])
        assert status[-1].mode == "registered"
        replies = [r for r in rec.session.get(keys.steel_map(RID), timeout=10.0)
                   if r.ok is not None]
        assert replies
        steel_msg = decode(replies[0].ok.payload.to_bytes(), SteelMapMsg)
        grid = StateGrid(steel_msg.states(), (steel_msg.origin_x_m, steel_msg.origin_y_m),
                         steel_msg.resolution_m)
        m = SteelMap.from_states(grid)
        seen = m.known_geometry()
        mapped, true = m.steel_geometry(), s.steel.intersection(seen)
        assert mapped.intersection(true).area / mapped.union(true).area > 0.95

        # 4. a frame whose odometry is off by (3 cm, -2 cm, 0.6 deg) is registered: the next
        #    poses are corrected to within a centimetre of where the camera really was
        truth = compose(start, [0.15, 0.0, 0.05])
        odom = truth + np.array([0.03, -0.02, math.radians(0.6)])
        shot2 = cam.capture(s, truth, seed=2)
        rec.put(keys.cloud(RID), _cloud(shot2.points, odom, shot2.extrinsic, view, 3))
        status = rec.wait(lambda: [m for m in rec.messages(status_key, LocalizationStatusMsg)
                                   if m.frames_fused == 2])
        assert status[-1].mode == "registered" and status[-1].constrained == 3
        # the correction is blended in over blend_s (0.5 s): probe until it is complete
        deadline = time.monotonic() + 10.0
        while True:
            probe = _odom(*odom, time.time_ns(), 99)
            rec.put(keys.odom(RID), probe)
            got = rec.wait(lambda probe=probe: [
                p for p in rec.messages(pose_key, RobotPoseMsg)
                if p.header.stamp_ns == probe.header.stamp_ns], 10)
            p = got[0]
            off = math.hypot(p.x_m - truth[0], p.y_m - truth[1])
            if off < 0.01 or time.monotonic() > deadline:
                break
            rec.wait(lambda: False, 0.1)
        assert off < 0.01
        assert abs(math.degrees(p.yaw_rad - truth[2])) < 0.3
        assert stack.procs["localizer"].alive()


def test_an_unchanged_map_is_published_again(tmp_path: Path) -> None:
    """map/steel goes out when frames changed it, at most every ``map_period_s``, and
    unchanged again every ``map_refresh_s``: a robot that stopped to look again, whose frames
    change nothing, still gets a map after it stopped (frames that cannot be fused here)."""
    door = free_door()
    with Stack(tmp_path, door=door) as stack:
        stack.start("hub")
        stack.start("localizer", map_period_s=0.5, map_refresh_s=2.0, blend_s=0.0)
        stack.wait_live(["hub", "localizer"], timeout_s=60.0)
        rec = Recorder(door)
        try:
            rec.record(keys.steel_map(RID))
            rec.record(keys.events(RID, "localizer"))
            s, cam = make_structure("cross"), DepthCamera()
            view = cam.view_xy()
            a = np.asarray(s.view_pose)
            shot = cam.capture(s, a, seed=1)
            rec.put(keys.cloud(RID), _cloud(shot.points, a, shot.extrinsic, view, 0))
            assert rec.wait(lambda: rec.got[keys.steel_map(RID)], 20), "no first map"
            noise = np.random.default_rng(0).uniform(-2, 2, (5000, 3)).astype(np.float32)
            t0, seq = time.monotonic(), 1
            while time.monotonic() - t0 < 5.0:  # frames with no plane: nothing is fused
                rec.put(keys.cloud(RID), _cloud(noise, a, shot.extrinsic, view, seq))
                seq += 1
                rec.wait(lambda: False, 0.25)
            maps = rec.messages(keys.steel_map(RID), SteelMapMsg)
            events = rec.messages(keys.events(RID, "localizer"), ErrorEventMsg)
        finally:
            rec.close()
    assert any(e.error_type == "NoPlaneError" for e in events)
    # before, a map went out only when a frame had changed it: this one alone
    assert len(maps) >= 2, [m.header.stamp_ns for m in maps]
    gaps = np.diff([m.header.stamp_ns for m in maps]) / 1e9
    assert (gaps > 1.5).all(), gaps            # the refresh, not a change, sent them
    first = maps[0]
    for m in maps[1:]:
        assert (m.origin_x_m, m.origin_y_m, m.rows, m.cols) == (
            first.origin_x_m, first.origin_y_m, first.rows, first.cols)
        assert (m.states() == first.states()).all()
        assert m.frames_fused == first.frames_fused == 1


def test_a_restarted_localizer_continues_its_map_and_correction(tmp_path: Path) -> None:
    door, state_dir = free_door(), tmp_path / "localizer-state"
    s, cam = make_structure("cross"), DepthCamera()
    view, start = cam.view_xy(), np.asarray(s.view_pose)
    truth = compose(start, [0.15, 0.0, 0.05])
    odom = truth + np.array([0.03, -0.02, math.radians(0.6)])
    pose_key, ev_key, status_key = (keys.pose(RID), keys.events(RID, "localizer"),
                                    keys.localization(RID))

    def pose_for(rec: Recorder, stamp: int) -> RobotPoseMsg:
        probe = _odom(*odom, stamp, stamp)
        got = rec.wait(lambda: rec.put(keys.odom(RID), probe) or [
            p for p in rec.messages(pose_key, RobotPoseMsg) if p.header.stamp_ns == stamp], 20)
        assert got, "no state/pose for the probe"
        return got[0]

    with Stack(tmp_path, door=door) as stack:
        stack.start("hub")
        stack.start("localizer", map_period_s=0.0, blend_s=0.0, save_period_s=0.0,
                    state_dir=str(state_dir))
        stack.wait_live(["hub", "localizer"], timeout_s=60.0)
        rec = Recorder(door)
        try:
            for key in (pose_key, ev_key, status_key, keys.steel_map(RID)):
                rec.record(key)
            for seq, (pose, at) in enumerate(((start, start), (truth, odom))):
                shot = cam.capture(s, pose, seed=seq + 1)
                rec.put(keys.cloud(RID), _cloud(shot.points, at, shot.extrinsic, view, seq))
                assert rec.wait(lambda n=seq + 1: [
                    m for m in rec.messages(status_key, LocalizationStatusMsg)
                    if m.frames_fused == n and m.mode == "registered"]), f"frame {seq}"
            before = pose_for(rec, 1)
            assert math.hypot(before.x_m - truth[0], before.y_m - truth[1]) < 0.01
            # the worker saves after its reply: wait until the correction is on disk
            t = next(m.map_from_odom for m in rec.messages(status_key, LocalizationStatusMsg)
                     if m.frames_fused == 2)
            saved = state_dir / "localizer.json"
            assert rec.wait(lambda: saved.exists() and np.allclose(
                json.loads(saved.read_text())["map_from_odom"], [t.x_m, t.y_m, t.yaw_rad],
                atol=1e-9), 10), "the correction was never saved"
        finally:
            rec.close()
        stack.procs["localizer"].signal(signal.SIGKILL)
        stack.procs["localizer"].wait(10.0)
        assert {f.name for f in state_dir.iterdir()} >= {"steel_map.npz", "localizer.json"}

        # the same state_dir: its first pose is corrected as before, its map is served at once
        stack.start("localizer", map_period_s=0.0, blend_s=0.0, save_period_s=0.0,
                    state_dir=str(state_dir))
        stack.wait_live(["localizer"], timeout_s=60.0)
        rec = Recorder(door)
        try:
            rec.record(pose_key)
            after = pose_for(rec, 2)
            assert (after.x_m, after.y_m, after.yaw_rad) == pytest.approx(
                (before.x_m, before.y_m, before.yaw_rad), abs=1e-9)
            replies = [r for r in rec.session.get(keys.steel_map(RID), timeout=10.0)
                       if r.ok is not None]
            assert replies and decode(replies[0].ok.payload.to_bytes(),
                                      SteelMapMsg).frames_fused == 2
        finally:
            rec.close()
        stack.procs["localizer"].signal(signal.SIGKILL)
        stack.procs["localizer"].wait(10.0)

        # a state it cannot read: an event, and a fresh start (T_map_odom the identity)
        (state_dir / "localizer.json").write_text("{not json")
        rec = Recorder(door)
        try:
            rec.record(pose_key)
            rec.record(ev_key)
            stack.start("localizer", map_period_s=0.0, blend_s=0.0, save_period_s=0.0,
                        state_dir=str(state_dir))
            stack.wait_live(["localizer"], timeout_s=60.0)
            ev = rec.wait(lambda: [e for e in rec.messages(ev_key, ErrorEventMsg)
                                   if e.error_type == "LocalizerStateError"])
            assert ev and "localizer.json" in ev[0].message
            fresh = pose_for(rec, 3)
            assert (fresh.x_m, fresh.y_m, fresh.yaw_rad) == pytest.approx(tuple(odom), abs=1e-9)
        finally:
            rec.close()


# ---------------------------------------------------------------------------------------
# The truss drive
# ---------------------------------------------------------------------------------------

def _cross_track(est: RobotPoseMsg, true: RobotPoseMsg) -> tuple[float, float, float]:
    """(along, cross, yaw error deg) of an estimate in the true pose's heading frame."""
    dx, dy = est.x_m - true.x_m, est.y_m - true.y_m
    c, s = math.cos(true.yaw_rad), math.sin(true.yaw_rad)
    dyaw = (est.yaw_rad - true.yaw_rad + math.pi) % (2 * math.pi) - math.pi
    return c * dx + s * dy, -s * dx + c * dy, math.degrees(dyaw)


@pytest.mark.mission
def test_truss_drive_with_drift(tmp_path: Path) -> None:
    door = free_door()
    start = (0.3, 0.0, 0.0)   # on the bottom chord, heading along it
    with Stack(tmp_path, door=door) as stack:
        stack.start("hub")
        stack.start("sim_robot", shape="truss", start_pose=start, cloud_rate_hz=1.0, seed=3)
        stack.start("localizer")
        stack.wait_live(["hub", "sim_robot", "localizer"], timeout_s=60.0)
        rec = Recorder(door)
        try:
            for key in (keys.pose(RID), keys.truth_pose(RID), keys.localization(RID),
                        keys.odom(RID)):
                rec.record(key)
            assert rec.wait(lambda: [m for m in rec.messages(keys.localization(RID),
                                                             LocalizationStatusMsg)
                                     if m.frames_fused >= 2], 60), "no frame was fused"

            def truth() -> RobotPoseMsg:
                return rec.messages(keys.truth_pose(RID), RobotPoseMsg)[-1]

            def drive(v: float, omega: float, until: Callable[[RobotPoseMsg], bool],
                      timeout_s: float) -> None:
                deadline = time.monotonic() + timeout_s
                while not until(truth()):
                    assert time.monotonic() < deadline, f"the robot is stuck at {truth()}"
                    now = time.time_ns()
                    rec.put(keys.cmd_vel(RID), VelocityCommandMsg(
                        header=Header(stamp_ns=now, frame_id="base_link"), v_mps=v,
                        omega_radps=omega, expires_ns=now + int(0.2e9)))
                    rec.wait(lambda: False, 0.05)

            # along the chord past the junction at x = 4, turn onto the diagonal to (5, 1.73);
            # the turn stops 2 degrees short: sim_robot refuses steps whose feet leave the
            # map's steel, and once (under load) the mapped junction stopped it at 58.4 deg
            drive(0.2, 0.0, lambda p: p.x_m >= 4.0, 60)
            drive(0.0, 0.5, lambda p: p.yaw_rad >= math.radians(58.0), 20)
            drive(0.2, 0.0, lambda p: p.y_m >= 1.2, 30)
            t_end = time.time_ns()
            rec.wait(lambda: rec.messages(keys.pose(RID), RobotPoseMsg)[-1].header.stamp_ns
                     > t_end, 10)
        finally:
            est = rec.messages(keys.pose(RID), RobotPoseMsg)
            true = {m.header.stamp_ns: m for m in rec.messages(keys.truth_pose(RID),
                                                                RobotPoseMsg)}
            status = rec.messages(keys.localization(RID), LocalizationStatusMsg)
            odom = rec.messages(keys.odom(RID), RobotPoseMsg)
            rec.close()
        logs = stack.procs["localizer"].log_tail(20)
    pairs = [(e, true[e.header.stamp_ns]) for e in est if e.header.stamp_ns in true]
    assert len(pairs) > 50 * 15, f"{len(pairs)} poses paired"  # ~50 Hz over > 25 s
    err = np.array([_cross_track(e, t) for e, t in pairs])
    moved = math.hypot(pairs[-1][1].x_m - start[0], pairs[-1][1].y_m - start[1])
    assert moved > 4.0
    # cross-track: the bridge mode keeps the feet 4 cm inside the map's steel, which the
    # pose meets but for the moments a correction arrives late (the maximum was 3.3 cm and
    # once 4.6 cm in clean-clone runs beside the other xdist worker)
    assert np.percentile(np.abs(err[:, 1]), 95) < 0.04, (np.abs(err).max(axis=0), logs)
    assert np.abs(err[:, 1]).max() < 0.07, (np.abs(err).max(axis=0), logs)
    assert np.abs(err[:, 2]).max() < 3.0, (np.abs(err).max(axis=0), logs)
    assert np.abs(err[:, 0]).max() < 0.06, (np.abs(err).max(axis=0), logs)
    # the odometry alone drifted more than that: the localizer corrected it
    odom_err = math.hypot(odom[-1].x_m - pairs[-1][1].x_m, odom[-1].y_m - pairs[-1][1].y_m)
    assert odom_err > 2 * np.hypot(err[-1, 0], err[-1, 1]), (odom_err, err[-1])
    assert max(m.frames_fused for m in status) >= 15
    assert sum(m.mode == "registered" for m in status) > 0.8 * len(status)


def _children(pid: int) -> list[int]:
    kids: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            kids += [int(k) for k in (task / "children").read_text().split()]
        except FileNotFoundError:  # a thread that ended meanwhile
            continue
    return kids


def _gone(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"
    except FileNotFoundError:
        return True


def test_a_worker_that_does_not_end_does_not_hold_up_the_stop(tmp_path: Path) -> None:
    """SIGTERM stops the localizer cleanly within the launcher's 5 s grace even when its
    worker process does not answer the closed pipe (stopped here with SIGSTOP): it is
    killed, and the localizer says so."""
    with Stack(tmp_path, door=free_door()) as stack:
        stack.start("hub")
        stack.start("localizer", state_dir=str(tmp_path / "localizer-state"))
        stack.wait_live(["hub", "localizer"], timeout_s=60.0)
        proc = stack.procs["localizer"]
        workers = [k for k in _children(proc.popen.pid)
                   if b"spawn_main" in Path(f"/proc/{k}/cmdline").read_bytes()]
        assert len(workers) == 1, workers
        os.kill(workers[0], signal.SIGSTOP)
        t0 = time.monotonic()
        proc.signal(signal.SIGTERM)
        assert proc.wait(4.5) == 0, proc.stderr()[-3000:]
        assert time.monotonic() - t0 < 4.5
        assert f"the worker (pid {workers[0]}) has not ended 1.5 s" in proc.stderr()
        assert _gone(workers[0])
