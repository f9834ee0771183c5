"""The mission service and its state directory (real processes on loopback): it keeps the
newest steel map, the state is readable while it runs, a reset is refused while it runs, a
second mission on the same directory is refused, and a whole-bridge (``mode = "bridge"``)
mission SIGKILLed and restarted keeps its pose record and never repeats a goal id."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from bridgenav.config import ZenohSettings
from bridgenav.mission_store import MissionStore, StoreError
from bridgenav.msgs import (
    Header,
    MissionGoalMsg,
    RobotPoseMsg,
    SteelMapMsg,
    decode,
    encode,
    keys,
)
from bridgenav.services.launcher import Stack, door_is_free, free_door
from bridgenav.services.runner import zenoh_config


def _map(frames: int) -> SteelMapMsg:
    cells = np.zeros((20, 30), dtype=np.uint8)
    cells[5:10, :] = 1
    return SteelMapMsg(header=Header(stamp_ns=time.time_ns(), frame_id="map"),
                       resolution_m=0.02, origin_x_m=-1.0, origin_y_m=0.5, rows=20, cols=30,
                       cells_zlib=np.frombuffer(zlib.compress(cells.tobytes()), np.uint8),
                       frames_fused=frames)


def _stored_map(state: Path) -> SteelMapMsg | None:
    try:
        with MissionStore(state, readonly=True) as store:
            raw = store.blob("steel_map")
    except StoreError:  # not created yet
        return None
    return None if raw is None else decode(raw, SteelMapMsg)


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    script = Path(sys.executable).with_name("bridgenav")
    argv = [str(script)] if script.is_file() else [
        sys.executable, "-c", "from bridgenav.cli import main; main()"]
    return subprocess.run([*argv, *args], capture_output=True, text=True, timeout=60,
                          check=False)


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_the_running_mission_keeps_the_map_and_holds_its_state(
        tmp_path: Path, wait_until: Callable[..., Any]) -> None:
    state = tmp_path / "state"
    door = free_door()
    with Stack(tmp_path, door=door) as stack:
        stack.start("hub")
        assert wait_until(lambda: not door_is_free(door), 60.0, 0.1)  # before the observer
        stack.start("mission", services=[], autostart=False, state_dir=str(state))
        stack.wait_live(["hub", "mission"], timeout_s=60)
        session = zenoh.open(zenoh_config(ZenohSettings(mode="client", connect=(door,))))
        try:
            pub = session.declare_publisher(keys.steel_map())
            sent = _map(3)

            def stored() -> SteelMapMsg | None:
                pub.put(encode(sent))  # again until it lands: the subscriber may be late
                return _stored_map(state)

            got = wait_until(stored, 30.0, 0.2)
            assert got is not None, stack.procs["mission"].log_tail()
            assert got.frames_fused == 3
            np.testing.assert_array_equal(got.states(), sent.states())
        finally:
            session.close()

        status = _cli("mission", "status", "--state-dir", str(state))
        assert status.returncode == 0, status.stderr
        assert "steel_map" in status.stdout and "phase: idle" in status.stdout
        reset = _cli("mission", "reset", "--state-dir", str(state))
        assert reset.returncode == 1 and "in use by process" in reset.stderr

        second = stack.start("mission", instance="mission2", services=[], autostart=False,
                             state_dir=str(state))
        assert second.popen.wait(timeout=60) != 0
        assert "in use by process" in second.log_tail(40)
        assert stack.procs["mission"].alive()


def _bar_map() -> SteelMapMsg:
    """A 3 m x 0.6 m bar along x from the origin, seen with not-steel around it."""
    res, x0, y0 = 0.02, -0.5, -1.0
    xs = x0 + (np.arange(200) + 0.5) * res
    ys = y0 + (np.arange(100) + 0.5) * res
    steel = (np.abs(ys)[:, None] <= 0.3) & (xs[None, :] >= 0.0) & (xs[None, :] <= 3.0)
    cells = np.where(steel, 1, 2).astype(np.uint8)
    return SteelMapMsg(header=Header(stamp_ns=time.time_ns(), frame_id="map"),
                       resolution_m=res, origin_x_m=x0, origin_y_m=y0, rows=100, cols=200,
                       cells_zlib=np.frombuffer(zlib.compress(cells.tobytes()), np.uint8),
                       frames_fused=1)


def _pose(x: float) -> RobotPoseMsg:
    return RobotPoseMsg(header=Header(stamp_ns=time.time_ns(), frame_id="map"),
                        x_m=x, y_m=0.0, yaw_rad=0.0)


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_a_bridge_mode_mission_continues_its_record_and_ids_after_sigkill(
        tmp_path: Path, wait_until: Callable[..., Any]) -> None:
    state = tmp_path / "state"
    door = free_door()
    settings = {"mode": "bridge", "services": [], "state_dir": str(state),
                "frame_timeout_s": 600.0, "route_timeout_s": 600.0}
    goals: list[MissionGoalMsg] = []
    with Stack(tmp_path, door=door) as stack:
        stack.start("hub")
        assert wait_until(lambda: not door_is_free(door), 60.0, 0.1)  # before the observer
        stack.start("mission", **settings)
        stack.wait_live(["hub", "mission"], timeout_s=60)
        session = zenoh.open(zenoh_config(ZenohSettings(mode="client", connect=(door,))))
        try:
            sub = session.declare_subscriber(
                keys.goal(), lambda s: goals.append(decode(s.payload.to_bytes(),
                                                           MissionGoalMsg)))
            poses = session.declare_publisher(keys.pose())
            maps = session.declare_publisher(keys.steel_map())

            def drive(x0: float, n: int) -> None:
                for k in range(n):
                    poses.put(encode(_pose(x0 + 0.01 * k)))

            def stored_poses() -> int:
                with MissionStore(state, readonly=True) as store:
                    return store.record().n_poses

            def goal_after(n_before: int) -> Callable[[], bool]:
                def seen() -> bool:
                    drive(1.0, 1)  # a pose first: the mission plans from where it stands
                    maps.put(encode(_bar_map()))
                    return len(goals) > n_before
                return seen

            assert wait_until(goal_after(0), 60.0, 0.3), stack.procs["mission"].log_tail()
            first = goals[-1]
            drive(0.5, 50)
            assert wait_until(lambda: stored_poses() >= 50, 30.0, 0.1)
            n_first = stored_poses()

            stack.procs["mission"].signal(signal.SIGKILL)
            stack.procs["mission"].popen.wait(timeout=10)
            with MissionStore(state, readonly=True) as store:
                killed = store.record()
                kept = store.poses()
            assert killed.n_poses >= n_first and killed.next_ids["goal"] > first.goal_id

            n_goals = len(goals)
            stack.start("mission", **settings)
            stack.wait_live(["mission"], timeout_s=60)
            assert wait_until(goal_after(n_goals), 60.0, 0.3), stack.procs["mission"].log_tail()
            again = goals[-1]
            assert again.goal_id > first.goal_id  # ids never repeat across lives
            assert "continuing mission" in stack.procs["mission"].log_tail(200)
            drive(2.0, 30)
            assert wait_until(lambda: stored_poses() >= killed.n_poses + 30, 30.0, 0.1)
            with MissionStore(state, readonly=True) as store:
                after = store.record()
                np.testing.assert_array_equal(store.poses()[:len(kept)], kept)  # nothing lost
            assert after.mission_id == killed.mission_id
            assert after.blobs.get("bridge_graph", 0) > 0
            del sub
        finally:
            session.close()
