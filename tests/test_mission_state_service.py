"""The mission service and its state directory (real processes on loopback): it keeps the
newest steel map, the state is readable while it runs, a reset is refused while it runs, and
a second mission on the same directory is refused."""

from __future__ import annotations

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
from bridgenav.msgs import Header, SteelMapMsg, decode, encode, keys
from bridgenav.services.demo import Stack, free_door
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
