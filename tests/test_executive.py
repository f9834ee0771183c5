"""The mission executive's pure logic: the state machine (deadlines, typed errors, coverage,
done, lost services) and continuing after a restart."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bridgenav.errors import InvalidInputError
from bridgenav.executive import (
    Deadlines,
    FrameRecord,
    MissionExecutive,
    Phase,
    PriorState,
    Stages,
)
from bridgenav.structure_graph import Edge, StructureGraph, Vertex

# ---------------------------------------------------------------------------------------
# The state machine
# ---------------------------------------------------------------------------------------

# Two bars meeting at a corner: bar 0 from the free end (0, 0) to (2, 0), bar 1 on to the
# free end (2, 2).
GRAPH = StructureGraph(
    (Vertex(0, 0.0, 0.0, "end"), Vertex(1, 2.0, 0.0, "border"), Vertex(2, 2.0, 2.0, "end")),
    (Edge(0, 0, 1, 2.0, 0), Edge(1, 1, 2, 2.0, 1)),
)
BARS = (0, 1)


def _walk(n: int = 200) -> np.ndarray:
    """Poses driving along both bars: (0,0) -> (2,0) -> (2,2)."""
    a = np.column_stack([np.linspace(0, 2, n), np.zeros(n), np.zeros(n)])
    b = np.column_stack([np.full(n, 2.0), np.linspace(0, 2, n), np.full(n, np.pi / 2)])
    return np.vstack([a, b])


def _to_executing(ex: MissionExecutive, t: float = 0.0) -> int:
    goal = ex.start(t, [0.0, 0.0, 0.0], goal_stamp_ns=100)
    assert ex.on_structure(t + 1, 150, GRAPH, BARS)
    assert ex.on_route(t + 2, goal.goal_id, 4.0)
    assert ex.on_path(t + 3, goal.goal_id, 4.0)
    assert ex.on_trajectory(t + 4, goal.goal_id, 30.0)
    assert ex.phase is Phase.EXECUTING
    return goal.goal_id


class TestMissionExecutive:
    def test_a_frame_goes_through_every_phase_to_done(self) -> None:
        ex = MissionExecutive()
        gid = _to_executing(ex)
        for pose in _walk():
            ex.on_pose(pose)
        assert ex.tick(10.0)  # coverage changed
        assert [b.inspected for b in ex.report.bars] == [True, True]
        assert ex.on_progress(35.0, gid, "done")
        r = ex.report
        assert (r.phase, r.progress, r.goal_id) == (Phase.DONE, 1.0, gid)
        assert ex.progress.frames == 1 and len(ex.progress.centrelines) == 2
        # the next frame starts with the progress kept and a new goal id
        nxt = ex.start(40.0, [2.0, 2.0, 0.0], goal_stamp_ns=500)
        assert (nxt.goal_id, nxt.frame_index) == (gid + 1, 1)

    def test_a_structure_from_before_the_goal_is_not_the_frame(self) -> None:
        ex = MissionExecutive()
        ex.start(0.0, [0, 0, 0], goal_stamp_ns=100)
        assert not ex.on_structure(0.5, 99, GRAPH, BARS)
        assert ex.phase is Phase.WAITING_FOR_FRAME
        assert ex.on_structure(0.6, 100, GRAPH, BARS)

    def test_messages_of_another_plan_are_ignored(self) -> None:
        ex = MissionExecutive()
        goal = ex.start(0.0, [0, 0, 0], goal_stamp_ns=0)
        ex.on_structure(1.0, 0, GRAPH, BARS)
        assert not ex.on_route(2.0, goal.goal_id + 7, 1.0)
        assert ex.phase is Phase.PLANNING_ROUTE

    def test_bars_missed_fail_the_frame(self) -> None:
        ex = MissionExecutive()
        gid = _to_executing(ex)
        for pose in _walk()[:200]:  # only the first bar
            ex.on_pose(pose)
        assert ex.on_progress(35.0, gid, "done")
        r = ex.report
        assert r.phase is Phase.FAILED and "bars [1] not inspected" in r.message
        assert ex.progress.frames == 0  # nothing is recorded as done

    @pytest.mark.parametrize(
        ("phase_steps", "t_fail", "reason"),
        [(0, 31.0, "no structure"), (1, 22.0, "no route"), (2, 93.0, "no path"),
         (3, 24.0, "no trajectory")],
    )
    def test_every_wait_has_a_deadline(self, phase_steps: int, t_fail: float,
                                       reason: str) -> None:
        ex = MissionExecutive(Deadlines())
        goal = ex.start(0.0, [0, 0, 0], goal_stamp_ns=0)
        steps = [lambda: ex.on_structure(1.0, 0, GRAPH, BARS),
                 lambda: ex.on_route(2.0, goal.goal_id, 1.0),
                 lambda: ex.on_path(3.0, goal.goal_id, 1.0)]
        for step in steps[:phase_steps]:
            assert step()
        assert not ex.tick(t_fail - 1.5)
        assert ex.tick(t_fail)
        assert ex.phase is Phase.FAILED and ex.report.message.startswith(f"goal 0: {reason}")

    def test_execution_deadline_follows_the_trajectory(self) -> None:
        ex = MissionExecutive(Deadlines(execution_factor=1.5, execution_slack_s=20.0))
        _to_executing(ex, t=0.0)  # a 30 s trajectory received at t = 4
        assert not ex.tick(4.0 + 45.0 + 19.0)
        assert ex.tick(4.0 + 45.0 + 21.0)
        assert "execution not finished" in ex.report.message

    def test_an_error_of_the_current_stage_fails_with_its_reason(self) -> None:
        ex = MissionExecutive()
        goal = ex.start(0.0, [0, 0, 0], goal_stamp_ns=0)
        ex.on_structure(1.0, 0, GRAPH, BARS)
        ex.on_route(2.0, goal.goal_id, 1.0)
        # an error of another stage's service does not
        assert not ex.on_error(2.5, "perception", "SegmentationError", "no bar")
        assert ex.on_error(3.0, "path_planner", "TurnImpossibleError", "leg 3: needs inch-worm")
        r = ex.report
        assert r.phase is Phase.FAILED
        assert r.message == ("goal 0: path_planner reported TurnImpossibleError: leg 3: needs "
                             "inch-worm")

    def test_feet_off_the_steel_fail_at_any_stage(self) -> None:
        ex = MissionExecutive()
        _to_executing(ex)
        assert ex.on_error(5.0, "sim_robot", "OffSteelError", "feet off the steel")
        assert ex.phase is Phase.FAILED

    def test_the_controller_aborting_fails_the_frame(self) -> None:
        ex = MissionExecutive()
        gid = _to_executing(ex)
        assert ex.on_progress(6.0, gid, "aborted", "no pose for 0.6 s")
        assert "aborted: no pose" in ex.report.message

    def test_start_only_when_idle_or_done(self) -> None:
        ex = MissionExecutive()
        ex.start(0.0, [0, 0, 0], goal_stamp_ns=0)
        with pytest.raises(InvalidInputError, match="while waiting_for_frame"):
            ex.start(1.0, [0, 0, 0], goal_stamp_ns=0)
        with pytest.raises(InvalidInputError, match="pose"):
            MissionExecutive().start(0.0, [0, np.nan, 0], goal_stamp_ns=0)

    def test_bad_configuration(self) -> None:
        with pytest.raises(InvalidInputError, match="frame_s"):
            Deadlines(frame_s=0.0)
        with pytest.raises(InvalidInputError, match="end policy"):
            MissionExecutive(end="nowhere")  # type: ignore[arg-type]

    def test_the_stage_services_are_given_not_assumed(self) -> None:
        stages = Stages(robot="driver", motion_controller="tracker")
        ex = MissionExecutive(stages=stages)
        _to_executing(ex)
        assert not ex.on_service_lost(9.0, "motion_controller")  # not a stage's name here
        assert not ex.on_error(9.5, "motion_controller", "NoPathError", "x")
        assert ex.on_service_lost(10.0, "tracker") and ex.phase is Phase.PAUSED
        assert "tracker gone" in ex.report.message
        ex = MissionExecutive(stages=stages)
        _to_executing(ex)
        assert ex.on_error(10.0, "tracker", "TrackingError", "lost") and ex.phase is Phase.FAILED
        with pytest.raises(InvalidInputError, match="distinct"):
            Stages(perception="sim_robot")

    def test_stop_and_fail_are_final(self) -> None:
        ex = MissionExecutive()
        ex.start(0.0, [0, 0, 0], goal_stamp_ns=0)
        assert ex.stop("shutting down")
        assert ex.phase is Phase.STOPPED
        assert not ex.fail("later")
        assert not ex.tick(1e6)


class TestLostServices:
    """Liveliness of the other services: pause, re-plan from the current pose, or fail."""

    def test_controller_lost_while_executing_pauses_and_names_it(self) -> None:
        ex = MissionExecutive()
        gid = _to_executing(ex)
        for pose in _walk()[:200]:  # bar 0 driven
            ex.on_pose(pose)
        assert ex.on_service_lost(10.0, "motion_controller")
        r = ex.report
        assert r.phase is Phase.PAUSED and r.goal_id == gid
        assert "paused while executing: motion_controller gone" in r.message
        assert [b.inspected for b in r.bars] == [True, False]
        assert not ex.can_resume
        # the old goal's late "done" or "aborted" is not taken while paused
        assert not ex.on_progress(10.5, gid, "aborted", "no pose")
        assert ex.phase is Phase.PAUSED

    def test_back_resumes_from_the_current_pose_with_the_progress(self) -> None:
        ex = MissionExecutive()
        gid = _to_executing(ex)
        walk = _walk()
        for pose in walk[:200]:
            ex.on_pose(pose)
        ex.on_service_lost(10.0, "motion_controller")
        assert not ex.on_service_back(11.0, "perception")  # never lost: nothing changes
        assert ex.on_service_back(12.0, "motion_controller")
        assert ex.can_resume and "re-plan" in ex.report.message
        goal = ex.resume(12.1, [2.0, 0.1, 0.5], goal_stamp_ns=900)
        assert goal.goal_id == gid + 1 and goal.frame_index == 0
        assert goal.start_pose.tolist() == [2.0, 0.1, 0.5]
        assert goal.inspected_bars == (0,) and goal.request_frame is False
        assert goal.structure_stamp_ns == 150  # named: the planners may hold newer frames
        assert ex.phase is Phase.PLANNING_ROUTE and ex.report.goal_id == goal.goal_id
        # the new goal's plan runs to DONE; the poses before the pause still count
        assert not ex.on_route(12.5, gid, 2.0)  # the old plan id is not the goal
        assert ex.on_route(12.5, goal.goal_id, 2.0)
        assert ex.on_path(13.0, goal.goal_id, 2.0)
        assert ex.on_trajectory(13.5, goal.goal_id, 15.0)
        for pose in walk[200:]:
            ex.on_pose(pose)
        assert ex.on_progress(30.0, goal.goal_id, "done")
        assert ex.report.phase is Phase.DONE and ex.progress.frames == 1

    def test_not_back_before_the_deadline_fails_naming_the_service(self) -> None:
        ex = MissionExecutive(Deadlines(services_back_s=5.0))
        _to_executing(ex)
        ex.on_service_lost(10.0, "motion_controller")
        assert not ex.tick(14.9)
        assert ex.tick(15.1)
        r = ex.report
        assert r.phase is Phase.FAILED
        assert r.message == ("goal 0: motion_controller not back within 5 s (lost while "
                             "executing)")

    @pytest.mark.parametrize("name", ["perception", "route_planner", "path_planner", "hub"])
    def test_a_service_the_execution_does_not_need_is_ignored(self, name: str) -> None:
        ex = MissionExecutive()
        gid = _to_executing(ex)
        assert not ex.on_service_lost(10.0, name)
        assert ex.phase is Phase.EXECUTING and ex.lost_services == (name,)
        for pose in _walk():
            ex.on_pose(pose)
        assert ex.on_progress(30.0, gid, "done") and ex.phase is Phase.DONE

    def test_a_restarted_planner_makes_the_re_plan_ask_for_a_fresh_frame(self) -> None:
        ex = MissionExecutive()
        _to_executing(ex)
        for pose in _walk()[:200]:
            ex.on_pose(pose)
        ex.on_service_lost(9.0, "route_planner")  # ignored while executing, but it forgot
        ex.on_service_back(9.5, "route_planner")  # the structure: a re-plan needs a frame
        ex.on_service_lost(10.0, "motion_controller")
        ex.on_service_lost(10.1, "perception")  # needed now: the re-plan is a fresh frame
        ex.on_service_back(11.0, "motion_controller")
        assert not ex.can_resume and "perception gone" in ex.report.message
        ex.on_service_back(11.5, "perception")
        goal = ex.resume(12.0, [2.0, 0.0, 0.0], goal_stamp_ns=900)
        assert goal.request_frame is True and goal.inspected_bars == ()
        assert ex.phase is Phase.WAITING_FOR_FRAME
        assert not ex.on_structure(12.5, 899, GRAPH, BARS)  # older than the new goal
        assert ex.on_structure(13.0, 950, GRAPH, BARS)

    def test_lost_in_a_planning_phase_pauses_too(self) -> None:
        ex = MissionExecutive()
        goal = ex.start(0.0, [0, 0, 0], goal_stamp_ns=0)
        ex.on_structure(1.0, 0, GRAPH, BARS)
        assert not ex.on_service_lost(1.5, "perception")  # its frame has arrived
        assert ex.on_service_lost(2.0, "motion_controller")  # it will take the path
        assert ex.phase is Phase.PAUSED and "paused while planning_route" in ex.report.message
        ex.on_service_back(3.0, "motion_controller")
        nxt = ex.resume(3.1, [0, 0, 0], goal_stamp_ns=10)
        assert nxt.goal_id == goal.goal_id + 1 and ex.phase is Phase.PLANNING_ROUTE

    def test_retries_are_bounded(self) -> None:
        ex = MissionExecutive(max_replans=1)
        _to_executing(ex)
        ex.on_service_lost(10.0, "motion_controller")
        ex.on_service_back(11.0, "motion_controller")
        goal = ex.resume(11.1, [0, 0, 0], goal_stamp_ns=0)
        ex.on_route(12.0, goal.goal_id, 4.0)
        ex.on_path(13.0, goal.goal_id, 4.0)
        assert ex.on_service_lost(14.0, "motion_controller")
        r = ex.report
        assert r.phase is Phase.FAILED
        assert r.message == ("goal 1: motion_controller lost (liveliness token gone) while "
                             "executing, after 1 re-plans of this frame")

    def test_every_bar_already_inspected_is_done_at_resume(self) -> None:
        ex = MissionExecutive()
        _to_executing(ex)
        for pose in _walk():
            ex.on_pose(pose)
        ex.on_service_lost(30.0, "sim_robot")
        ex.on_service_back(31.0, "sim_robot")
        goal = ex.resume(31.0, [2.0, 2.0, 0.0], goal_stamp_ns=0)
        assert goal.inspected_bars == (0, 1)
        assert ex.phase is Phase.DONE and "before the pause" in ex.report.message

    def test_resume_errors(self) -> None:
        ex = MissionExecutive()
        with pytest.raises(InvalidInputError, match="cannot resume while idle"):
            ex.resume(0.0, [0, 0, 0], goal_stamp_ns=0)
        _to_executing(ex)
        ex.on_service_lost(10.0, "motion_controller")
        with pytest.raises(InvalidInputError, match="motion_controller still lost"):
            ex.resume(10.5, [0, 0, 0], goal_stamp_ns=0)
        with pytest.raises(InvalidInputError, match="max_replans"):
            MissionExecutive(max_replans=-1)
        with pytest.raises(InvalidInputError, match="services_back_s"):
            Deadlines(services_back_s=0.0)


# ---------------------------------------------------------------------------------------
# Continuing after a restart
# ---------------------------------------------------------------------------------------


def _first_life(n_poses: int = 200) -> tuple[MissionExecutive, int]:
    """A life that perceived the frame, got going and drove ``n_poses`` of the walk."""
    ex = MissionExecutive()
    gid = _to_executing(ex)
    for pose in _walk()[:n_poses]:
        ex.on_pose(pose)
    ex.tick(10.0)
    return ex, gid


def _prior(ex: MissionExecutive, *, in_flight: int | None = None) -> PriorState:
    frame = ex.frame_record
    assert frame is not None
    back = FrameRecord.from_dict(json.loads(json.dumps(frame.to_dict())))  # as stored
    return PriorState(poses=ex.record, next_goal_id=ex.report.goal_id + 1,  # type: ignore[operator]
                      plan_in_flight=in_flight, frame=back)


class TestRestart:
    def test_the_stored_frame_is_continued_with_its_progress(self) -> None:
        first, gid = _first_life(200)  # bar 0 driven
        assert [b.inspected for b in first.report.bars] == [True, False]
        ex = MissionExecutive(prior=_prior(first))
        assert ex.phase is Phase.IDLE and len(ex.record) == 200
        goal = ex.start(100.0, [2.0, 0.0, np.pi / 2], goal_stamp_ns=10_000)
        assert goal.goal_id == gid + 1  # never a previous life's id
        assert (goal.request_frame, goal.inspected_bars) == (False, (0,))
        assert goal.structure_stamp_ns == 150  # the planners plan on the stored frame
        assert ex.phase is Phase.PLANNING_ROUTE
        assert [b.inspected for b in ex.report.bars] == [True, False]
        assert ex.on_route(101.0, goal.goal_id, 2.0, structure_stamp_ns=150)
        assert ex.on_path(102.0, goal.goal_id, 2.0)
        assert ex.on_trajectory(103.0, goal.goal_id, 15.0)
        for pose in _walk()[200:]:
            ex.on_pose(pose)
        assert ex.on_progress(120.0, goal.goal_id, "done")
        assert ex.report.phase is Phase.DONE, ex.report.message

    def test_a_stale_abort_of_the_previous_life_cannot_fail_the_new_one(self) -> None:
        first, gid = _first_life(200)
        ex = MissionExecutive(prior=_prior(first))
        goal = ex.start(100.0, [2.0, 0.0, 0.0], goal_stamp_ns=10_000)
        assert not ex.on_progress(100.5, gid, "aborted", "preempted")
        assert not ex.on_route(100.6, gid, 9.0)
        assert ex.phase is Phase.PLANNING_ROUTE and goal.goal_id != gid

    def test_the_plan_in_flight_is_adopted_until_it_ends(self) -> None:
        first, gid = _first_life(200)
        ex = MissionExecutive(prior=_prior(first, in_flight=gid))
        assert (ex.phase, ex.adopting) == (Phase.EXECUTING, gid)
        assert f"adopting plan {gid}" in ex.report.message
        assert not ex.tick(100.0)  # the adoption clock starts
        # the controller still drives the old plan: its poses count
        for t, pose in enumerate(_walk()[200:300]):
            assert ex.on_pose(pose)
            ex.on_progress(100.0 + t * 0.04, gid, "tracking")
        assert not ex.tick(104.5) and ex.phase is Phase.EXECUTING
        # errors of a stage while adopting fail nothing: no goal of this life is in flight
        assert not ex.on_error(104.6, "motion_controller", "NoPathError", "x")
        assert ex.on_progress(105.0, gid, "done")
        assert (ex.phase, ex.adopting) == (Phase.IDLE, None)
        assert f"plan {gid} of the previous life done" in ex.report.message
        goal = ex.start(105.1, [2.0, 1.0, np.pi / 2], goal_stamp_ns=20_000)
        assert goal.goal_id == gid + 1 and goal.inspected_bars == (0,)
        assert len(ex.record) == 300

    def test_an_aborted_plan_in_flight_ends_the_adoption_not_the_mission(self) -> None:
        first, gid = _first_life(50)
        ex = MissionExecutive(prior=_prior(first, in_flight=gid))
        ex.tick(0.0)
        assert ex.on_progress(1.0, gid, "aborted", "the service stops")
        assert ex.phase is Phase.IDLE and "aborted (the service stops)" in ex.report.message

    def test_no_sign_of_the_plan_ends_the_adoption(self) -> None:
        first, gid = _first_life(50)
        ex = MissionExecutive(Deadlines(adopt_s=2.0), prior=_prior(first, in_flight=gid))
        assert not ex.tick(10.0)
        assert not ex.tick(11.9)
        ex.on_trajectory(11.95, gid, 30.0)  # a sign: the deadline moves on
        assert not ex.tick(13.0)
        assert ex.tick(14.0)
        assert ex.phase is Phase.IDLE and "no sign of it for 2 s" in ex.report.message

    def test_feet_off_the_steel_fail_while_adopting(self) -> None:
        first, gid = _first_life(50)
        ex = MissionExecutive(prior=_prior(first, in_flight=gid))
        assert ex.on_error(1.0, "sim_robot", "OffSteelError", "rear foot")
        assert ex.phase is Phase.FAILED

    def test_every_bar_done_before_the_restart_is_done_at_start(self) -> None:
        first, _ = _first_life(400)
        ex = MissionExecutive(prior=_prior(first))
        ex.start(100.0, [2.0, 2.0, 0.0], goal_stamp_ns=1)
        assert ex.report.phase is Phase.DONE
        assert "inspected before the restart" in ex.report.message

    def test_a_route_on_another_structure_fails_naming_both(self) -> None:
        first, _ = _first_life(200)
        ex = MissionExecutive(prior=_prior(first))
        goal = ex.start(100.0, [2.0, 0.0, 0.0], goal_stamp_ns=10_000)
        assert ex.on_route(101.0, goal.goal_id, 2.0, structure_stamp_ns=9_999)
        assert ex.phase is Phase.FAILED
        assert "stamped 9999, not on this frame's (150)" in ex.report.message

    def test_a_gap_in_the_record_is_not_inspected(self) -> None:
        # The previous life drove to x = 1.0; the robot then moved on unrecorded to x = 1.6.
        first, _ = _first_life(100)
        later = np.column_stack([np.linspace(1.6, 2.0, 40), np.zeros(40), np.zeros(40)])
        prior = _prior(first)
        ex = MissionExecutive(prior=PriorState(poses=np.vstack([prior.poses, later]),
                                               next_goal_id=prior.next_goal_id,
                                               frame=prior.frame))
        goal = ex.start(100.0, [2.0, 0.0, 0.0], goal_stamp_ns=1)
        assert goal.inspected_bars == ()
        assert 0.5 < ex.report.bars[0].fraction < 0.8

    def test_frame_record_errors(self) -> None:
        with pytest.raises(InvalidInputError, match="malformed frame record"):
            FrameRecord.from_dict({"frame_index": 0})

    def test_the_record_grows_without_repeats(self) -> None:
        ex = MissionExecutive()
        _to_executing(ex)
        walk = _walk(1500)
        for pose in walk:
            assert ex.on_pose(pose)
        assert not ex.on_pose(walk[-1] + [0.0005, 0.0, 0.001])  # standing still
        assert ex.on_pose(walk[-1] + [0.0, 0.0, 0.05])  # turning in place is recorded
        np.testing.assert_array_equal(ex.record[:3000], walk)
        assert ex.record.shape == (3001, 3) and not ex.record.flags.writeable
