"""The mission notices a stage's service dying while the robot drives (real processes on
loopback): SIGKILL of the motion controller pauses the mission at once, naming it; once the
controller is restarted the mission re-plans the same frame from the current pose with the
bars already inspected, and goes on to DONE with every bar inspected."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest

from bridgenav.msgs import MissionState
from bridgenav.services.demo import DEMO_SERVICES, demo_settings
from bridgenav.services.launcher import Stack, free_door
from bridgenav.services.observer import Observer

_FINAL = {MissionState.DONE, MissionState.FAILED, MissionState.STOPPED}


def _status_where(obs: Observer, pred, since_s: float):  # type: ignore[no-untyped-def]
    """The first mission status received after ``since_s`` that satisfies ``pred``."""
    return next((r for r in obs.received("mission/status")
                 if r.t_s >= since_s and pred(r.msg)), None)


@pytest.mark.integration
@pytest.mark.mission
@pytest.mark.timeout(150)
def test_controller_killed_while_driving_pauses_then_resumes_to_done(tmp_path: Path) -> None:
    settings = demo_settings("L", 1)
    settings["mission"] |= {"services_back_timeout_s": 40.0}
    with Stack(tmp_path, door=free_door()) as stack:
        stack.start("hub")
        obs = stack.observer()
        for name in DEMO_SERVICES[1:]:
            stack.start(name, **settings[name])
        stack.wait_live(DEMO_SERVICES, timeout_s=60)
        t_live = time.monotonic()

        # drive until the first bar is inspected (the L has two), so there is progress to keep
        executing = obs.wait_for(lambda o: _status_where(
            o, lambda m: m.state is MissionState.EXECUTING
            and 0 < sum(b.inspected for b in m.coverage) < len(m.coverage), t_live), 90)
        assert executing is not None, stack.procs["mission"].log_tail()
        first_goal = obs.last("mission/goal").msg

        controller = stack.procs["motion_controller"]
        t_kill = time.monotonic()
        controller.signal(signal.SIGKILL)
        controller.popen.wait(timeout=10)
        paused = obs.wait_for(lambda o: _status_where(
            o, lambda m: m.state is MissionState.PAUSED, t_kill), 10)
        assert paused is not None, stack.procs["mission"].log_tail()
        assert "motion_controller gone" in paused.msg.message
        assert paused.t_s - t_kill < 3.0, paused.t_s - t_kill
        # still paused (not failed, not executing) while the controller is away
        time.sleep(1.0)
        assert obs.last("mission/status").msg.state is MissionState.PAUSED

        t_restart = time.monotonic()
        stack.start("motion_controller", **settings["motion_controller"])
        replan = obs.wait_for(lambda o: next(
            (r for r in o.received("mission/goal") if r.t_s > t_restart), None), 30)
        assert replan is not None, stack.procs["mission"].log_tail()
        goal = replan.msg
        assert goal.goal_id == first_goal.goal_id + 1 and goal.request_frame is False
        assert goal.frame_index == first_goal.frame_index
        inspected = {b.bar_id for b in paused.msg.coverage if b.inspected}
        assert inspected and set(goal.inspected_bars) == inspected

        final = obs.wait_for(lambda o: _status_where(o, lambda m: m.state in _FINAL, t_restart),
                             90)
        assert final is not None, stack.procs["mission"].log_tail()
        assert final.msg.state is MissionState.DONE, final.msg.message
        assert final.msg.goal_id == goal.goal_id
        assert final.msg.coverage and all(b.inspected for b in final.msg.coverage)
        assert not [p.name for p in stack.dead()]
        print(f"\nSIGKILL -> paused status {paused.t_s - t_kill:.2f} s; restart -> re-plan goal "
              f"{replan.t_s - t_restart:.2f} s; live -> done {final.t_s - t_live:.1f} s; "
              f"bars inspected before the kill {sorted(inspected)}")


@pytest.mark.integration
@pytest.mark.timeout(30)
def test_a_token_counts_as_back_only_once_it_has_stayed(hub, open_session, wait_until) -> None:  # type: ignore[no-untyped-def]
    """The mission's view of the liveliness tokens, over a real hub on loopback: a token is
    present only once it has stayed the hold; a loss is reported at once, also of a token
    not yet held; a token that flickers up and down within the hold after a loss (as the
    base station's did while the link was still cut) changes nothing."""
    from bridgenav.msgs import keys
    from bridgenav.services.mission import _Alive

    alive = _Alive(open_session(connect=[hub.endpoint]), "ara1", hold_s=1.0)
    peer = open_session(connect=[hub.endpoint])
    key = keys.health("ara1", "path_planner")

    def collect(for_s: float) -> list[tuple[bool, str]]:
        seen: list[tuple[bool, str]] = []
        end = time.monotonic() + for_s
        while time.monotonic() < end:
            seen.extend(alive.changes())
            time.sleep(0.02)
        return seen

    # up at start, and gone before the hold: not present, and the loss is reported
    token = peer.liveliness().declare_token(key)
    assert collect(0.5) == [] and alive.missing(("path_planner",)) == ["path_planner"]
    token.undeclare()
    assert wait_until(lambda: alive.changes() == [(False, "path_planner")], 5)

    # up for good: present once it has stayed the hold
    t0 = time.monotonic()
    token = peer.liveliness().declare_token(key)
    assert wait_until(lambda: alive.changes() == [(True, "path_planner")], 5)
    assert time.monotonic() - t0 >= 1.0
    assert alive.missing(("path_planner",)) == []

    # lost, reported at once; then a flicker within the hold: nothing more
    token.undeclare()
    t0 = time.monotonic()
    assert wait_until(lambda: alive.changes() == [(False, "path_planner")], 5)
    assert time.monotonic() - t0 < 1.0
    flicker = peer.liveliness().declare_token(key)
    seen = collect(0.5)
    flicker.undeclare()
    seen += collect(1.5)
    assert seen == [] and alive.missing(("path_planner",)) == ["path_planner"]
