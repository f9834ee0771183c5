"""A mission process SIGKILLed mid-structure and restarted on the same state directory
continues the same mission (real processes on loopback): the frame stored by the first life
is continued with the bars its poses inspected, goal ids never repeat, the plan the first
life left is handled explicitly (the controller aborts it when the mission's token goes; the
new life adopts it until no sign of it is left), and the mission ends DONE with every bar
inspected and no pose of the record lost."""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from bridgenav.mission_store import MissionStore
from bridgenav.msgs import MissionState
from bridgenav.services.demo import DEFAULT_SEED, DEFAULT_SHAPE, DEMO_SERVICES, demo_settings
from bridgenav.services.launcher import Stack, door_is_free, free_door
from bridgenav.services.observer import Observer

_FINAL = {MissionState.DONE, MissionState.FAILED, MissionState.STOPPED}


def _status_where(obs: Observer, pred, since_s: float):  # type: ignore[no-untyped-def]
    """The first mission status received after ``since_s`` that satisfies ``pred``."""
    return next((r for r in obs.received("mission/status")
                 if r.t_s >= since_s and pred(r.msg)), None)


@pytest.mark.integration
@pytest.mark.mission
@pytest.mark.timeout(300)
def test_a_mission_killed_mid_structure_continues_after_a_restart(
        tmp_path: Path, wait_until: Callable[..., Any]) -> None:
    state = tmp_path / "state"
    # The demo's structure: the single-frame shape the stack is kept reliable on.
    settings = demo_settings(DEFAULT_SHAPE, DEFAULT_SEED)
    settings["mission"] |= {"state_dir": str(state)}
    with Stack(tmp_path, door=free_door()) as stack:
        stack.start("hub")
        # the hub listens before the observer connects (its start is slow on a loaded machine)
        assert wait_until(lambda: not door_is_free(stack.door), 60.0, 0.1)
        obs = stack.observer()
        for name in DEMO_SERVICES[1:]:
            stack.start(name, **settings[name])
        stack.wait_live(DEMO_SERVICES, timeout_s=60)
        t_live = time.monotonic()

        # drive until some bars, not all, are inspected: progress to keep
        executing = obs.wait_for(lambda o: _status_where(
            o, lambda m: m.state is MissionState.EXECUTING
            and 0 < sum(b.inspected for b in m.coverage) < len(m.coverage), t_live), 120)
        assert executing is not None, stack.procs["mission"].log_tail()
        before = obs.last("mission/status").msg
        first_goals = [r.msg.goal_id for r in obs.received("mission/goal")]

        mission = stack.procs["mission"]
        mission.signal(signal.SIGKILL)
        mission.popen.wait(timeout=10)
        t_kill = time.monotonic()
        with MissionStore(state, readonly=True) as store:
            stored = store.record()
        inspected_before = {b.bar_id for b in before.coverage if b.inspected}
        assert stored.n_poses > 0 and stored.goal is not None
        assert stored.goal.goal_id == max(first_goals)

        stack.start("mission", **settings["mission"])
        adopting = obs.wait_for(lambda o: _status_where(
            o, lambda m: "adopting plan" in m.message, t_kill), 30)
        assert adopting is not None, stack.procs["mission"].log_tail()
        goal_rec = obs.wait_for(lambda o: next(
            (r for r in o.received("mission/goal") if r.t_s > t_kill), None), 60)
        assert goal_rec is not None, stack.procs["mission"].log_tail()
        goal = goal_rec.msg
        assert goal.goal_id > max(first_goals)  # ids never repeat across lives
        assert goal.request_frame is False  # the stored frame is continued, not re-perceived
        assert inspected_before <= set(goal.inspected_bars)

        final = obs.wait_for(lambda o: _status_where(o, lambda m: m.state in _FINAL, t_kill),
                             120)
        assert final is not None, stack.procs["mission"].log_tail()
        assert final.msg.state is MissionState.DONE, final.msg.message
        assert final.msg.goal_id == goal.goal_id
        assert final.msg.coverage and all(b.inspected for b in final.msg.coverage)
        assert {b.bar_id for b in final.msg.coverage} == {b.bar_id for b in before.coverage}
        assert not [p.name for p in stack.dead()]
    with MissionStore(state, readonly=True) as store:
        after = store.record()
    assert after.mission_id == stored.mission_id
    assert after.n_poses > stored.n_poses  # the record only grows
    assert after.phase == "stopped" or after.phase == "done"
    print(f"\nkill after {len(inspected_before)} of {len(before.coverage)} bars; "
          f"restart -> goal {goal_rec.t_s - t_kill:.1f} s; live -> done "
          f"{final.t_s - t_live:.1f} s; poses stored {stored.n_poses} -> {after.n_poses}")
