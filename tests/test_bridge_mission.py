"""A whole-bridge mission with real processes on loopback: the robot sees only part of the
structure at first, drives frame after frame over the localiser's steel map with odometry
drift on, and finishes with every true bar inspected and no foot off the true steel (judged
from ``sim/truth_pose``, which no service reads)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from _scenarios import MULTI_FRAME_SEED, MULTI_FRAME_SHAPE, MULTI_FRAME_START

from bridgenav.config import ZenohSettings
from bridgenav.coverage import inspected_segments, segments_from_graph
from bridgenav.executive import Phase
from bridgenav.msgs import MissionStatusMsg, RobotPoseMsg, StructureMsg, decode, keys
from bridgenav.pibc import poses_safe, prepare_steel
from bridgenav.services.demo import BRIDGE_MARGIN_M
from bridgenav.services.launcher import Stack, free_door
from bridgenav.services.runner import zenoh_config
from bridgenav.sim.structures import make_structure

SHAPE, SEED, START = MULTI_FRAME_SHAPE, MULTI_FRAME_SEED, MULTI_FRAME_START


class _Watch:
    """Truth poses, statuses and bridge graphs, recorded from callbacks."""

    def __init__(self, door: str) -> None:
        self.session = zenoh.open(zenoh_config(ZenohSettings(mode="client", connect=(door,))))
        self.lock = threading.Lock()
        self.truth: list[np.ndarray] = []
        self.status: list[MissionStatusMsg] = []
        self.bridges = 0
        self.subs = [
            self.session.declare_subscriber(keys.truth_pose(), self._truth),
            self.session.declare_subscriber(keys.status(), self._status),
            self.session.declare_subscriber(keys.bridge(), self._bridge),
        ]

    def _truth(self, sample: zenoh.Sample) -> None:
        msg = decode(sample.payload.to_bytes(), RobotPoseMsg)
        with self.lock:
            self.truth.append(msg.pose.as_array())

    def _status(self, sample: zenoh.Sample) -> None:
        msg = decode(sample.payload.to_bytes(), MissionStatusMsg)
        with self.lock:
            self.status.append(msg)

    def _bridge(self, sample: zenoh.Sample) -> None:
        decode(sample.payload.to_bytes(), StructureMsg)
        with self.lock:
            self.bridges += 1

    def last(self) -> MissionStatusMsg | None:
        with self.lock:
            return self.status[-1] if self.status else None

    def close(self) -> None:
        self.session.close()


@pytest.mark.integration
@pytest.mark.mission
@pytest.mark.timeout(900)
def test_a_structure_larger_than_one_view_is_inspected_frame_by_frame(tmp_path: Path) -> None:
    structure = make_structure(SHAPE, seed=SEED)
    door = free_door()
    services = ["sim_robot", "localizer", "route_planner", "path_planner", "motion_controller"]
    with Stack(tmp_path, door=door) as stack:
        stack.start("hub")
        watch = _Watch(door)
        try:
            stack.start("sim_robot", shape=SHAPE, structure_seed=SEED, start_pose=list(START),
                        cloud_rate_hz=1.0, odometry_drift=True)
            for name in services[1:]:
                # the map is built from drifting odometry registered frame by frame: the feet
                # keep the demo's bridge-mode margin inside its steel (see BRIDGE_MARGIN_M)
                stack.start(name, **({"planner": {"margin_m": BRIDGE_MARGIN_M}}
                                     if name == "path_planner" else {}))
            stack.start("mission", mode="bridge", services=services,
                        bridge_margin_m=BRIDGE_MARGIN_M)
            stack.wait_live(["hub", *services, "mission"], timeout_s=120)
            deadline = time.monotonic() + 600
            while time.monotonic() < deadline:
                last = watch.last()
                if last is not None and last.state in (Phase.DONE, Phase.FAILED):
                    break
                dead = stack.dead()
                assert not dead, [(p.name, p.log_tail(30)) for p in dead]
                time.sleep(0.5)
            last = watch.last()
            assert last is not None and last.state is Phase.DONE, (
                f"{last}\n{stack.procs['mission'].log_tail(60)}\n"
                f"{stack.procs['path_planner'].log_tail(20)}")
            with watch.lock:
                truth = np.array(watch.truth).reshape(-1, 3)
                lines = [s.message for s in watch.status]
        finally:
            watch.close()
    assert watch.bridges >= 2, "more than one frame was planned"
    assert any("frontiers left" in m for m in lines)
    assert len(last.coverage) == 5 and all(b.inspected for b in last.coverage)
    # the judgement of the truth: no foot off the true steel, every true bar inspected
    off = ~poses_safe(prepare_steel(structure.steel), truth)
    assert not off.any(), truth[off][:5]
    cov = inspected_segments(segments_from_graph(structure.graph), truth[:, :2])
    assert cov.inspected.all(), cov.covered_fraction
