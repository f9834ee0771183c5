"""The mission process: the executive that drives one inspection frame end to end.

It waits (with a deadline) for the liveliness token of every service in ``services``,
reporting which are missing; then, from the robot's current pose, publishes a
``mission/goal`` that asks for a fresh frame, and follows the frame through structure,
route, path, trajectory and execution, each with a deadline. Coverage is measured from the
executed poses (``state/pose``) over the perceived structure's bars
(:func:`bridgenav.coverage.inspected_bars`, through :class:`bridgenav.mission.MissionExecutive`).
``mission/status`` reports the phase, the progress, the coverage of every bar and a message:
DONE when every bar is inspected and the controller reports the trajectory complete, FAILED
with the reason otherwise (a deadline, a typed error event from the service of the current
stage, the feet off the steel, a bar missed). The liveliness of every other process is fed
to the executive: losing one the frame needs (the controller while executing...) PAUSES it,
reported at once on ``mission/status``; when it is back, a new goal for the same frame is
published from the current pose with the bars inspected so far. The logic is pure and lives in
:mod:`bridgenav.mission`; this module only moves messages in and out.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections import deque

import numpy as np
import zenoh

from bridgenav.config import MissionSettings
from bridgenav.mission import GoalRequest, MissionExecutive, Phase
from bridgenav.msgs import (
    BarCoverageMsg,
    ControlProgressMsg,
    ErrorEventMsg,
    Header,
    MissionGoalMsg,
    MissionStatusMsg,
    PathMsg,
    Pose2DMsg,
    RobotPoseMsg,
    RouteMsg,
    StructureMsg,
    TrajectoryMsg,
    keys,
)
from bridgenav.services import runner
from bridgenav.services.common import drain
from bridgenav.services.runner import Service, TypedPublisher

__all__ = ["run"]

_TICK_S = 0.05


class _Alive:
    """Live liveliness tokens under ``health/*`` (a history subscriber, callback-light), and
    the changes not yet taken by the loop, in order."""

    def __init__(self, session: zenoh.Session, robot_id: str) -> None:
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        self._changes: deque[tuple[bool, str]] = deque()
        self._sub = session.liveliness().declare_subscriber(
            keys.health_all(robot_id), self._on_sample, history=True
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        put = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            if put:
                self._alive.add(name)
            else:
                self._alive.discard(name)
            self._changes.append((put, name))

    def changes(self) -> list[tuple[bool, str]]:
        """(back, name) of every token change since the last call."""
        with self._lock:
            out = list(self._changes)
            self._changes.clear()
            return out

    def missing(self, names: tuple[str, ...]) -> list[str]:
        with self._lock:
            return [n for n in names if n not in self._alive]


def _status(out: TypedPublisher[MissionStatusMsg], ex: MissionExecutive) -> MissionStatusMsg:
    r = ex.report
    return MissionStatusMsg(
        header=out.header("map"), goal_id=r.goal_id, state=r.phase,
        progress=min(1.0, max(0.0, r.progress)),
        coverage=tuple(BarCoverageMsg(bar_id=b.bar_id, inspected=b.inspected,
                                   fraction=min(1.0, max(0.0, b.fraction))) for b in r.bars),
        message=r.message[:2000],
    )


class _Mission:
    def __init__(self, svc: Service, settings: MissionSettings) -> None:
        self.svc = svc
        self.settings = settings
        rid = svc.robot_id
        self.ex = MissionExecutive(settings.deadlines(), end=settings.end,
                                   stages=settings.stages.model(),
                                   max_replans=settings.max_replans)
        self.poses = svc.subscriber(keys.pose(rid), RobotPoseMsg, capacity=256)
        self.inputs = [
            (svc.subscriber(keys.structure(rid), StructureMsg), StructureMsg, self._structure),
            (svc.subscriber(keys.route(rid), RouteMsg), RouteMsg, self._route),
            (svc.subscriber(keys.path(rid), PathMsg), PathMsg, self._path),
            (svc.subscriber(keys.trajectory(rid), TrajectoryMsg), TrajectoryMsg, self._trajectory),
            (svc.subscriber(keys.progress(rid), ControlProgressMsg), ControlProgressMsg,
             self._progress),
            (svc.subscriber(keys.events_all(rid), ErrorEventMsg), ErrorEventMsg, self._event),
        ]
        self.goal_out = svc.publisher(keys.goal(rid), MissionGoalMsg)
        self.status_out = svc.publisher(keys.status(rid), MissionStatusMsg)
        self.alive = _Alive(svc.session, rid)
        self.pose: np.ndarray | None = None
        self.started_s = time.monotonic()
        self.changed = True

    # -- inputs ------------------------------------------------------------------------
    def _structure(self, msg: StructureMsg, now: float) -> bool:
        bars = [c.id for c in msg.clusters if c.kind == "bar"]
        return self.ex.on_structure(now, msg.header.stamp_ns, msg.to_graph(), bars)

    def _route(self, msg: RouteMsg, now: float) -> bool:
        return self.ex.on_route(now, msg.plan_id, msg.length_m)

    def _path(self, msg: PathMsg, now: float) -> bool:
        return self.ex.on_path(now, msg.plan_id, msg.length_m)

    def _trajectory(self, msg: TrajectoryMsg, now: float) -> bool:
        return self.ex.on_trajectory(now, msg.plan_id, msg.duration_s)

    def _progress(self, msg: ControlProgressMsg, now: float) -> bool:
        return self.ex.on_progress(now, msg.plan_id, msg.state, msg.message)

    def _event(self, msg: ErrorEventMsg, now: float) -> bool:
        if msg.service == self.svc.name:
            return False
        return self.ex.on_error(now, msg.service, msg.error_type, msg.message)

    # -- the loop ----------------------------------------------------------------------
    def tick(self, now: float) -> None:
        for pose in drain(self.svc, self.poses, RobotPoseMsg):
            self.pose = pose.pose.as_array()
            self.ex.on_pose(self.pose)
        for back, name in self.alive.changes():
            if name == self.svc.name:
                continue
            if back:
                self.changed |= self.ex.on_service_back(now, name)
            else:
                self.svc.log.warning("%s lost its liveliness token", name)
                self.changed |= self.ex.on_service_lost(now, name)
        for sub, kind, handle in self.inputs:
            key = str(sub.key_expr)
            for msg in drain(self.svc, sub, kind):
                with self.svc.guard(key, msg):
                    self.changed |= handle(msg, now)
        if self.ex.phase is Phase.IDLE:
            self._maybe_start(now)
        if self.ex.can_resume and self.pose is not None:
            self._resume(now)
        self.changed |= self.ex.tick(now)

    def _publish_goal(self, goal: GoalRequest, header: Header) -> None:
        x, y, yaw = (float(v) for v in goal.start_pose)
        self.goal_out.put(MissionGoalMsg(
            header=header, goal_id=goal.goal_id, start=Pose2DMsg(x_m=x, y_m=y, yaw_rad=yaw),
            end=goal.end, inspected_bars=goal.inspected_bars,
            request_frame=goal.request_frame, frame_index=goal.frame_index,
        ))
        self.svc.log.info("goal %d: frame %d %s from (%.3f, %.3f, %.3f), bars %s inspected",
                          goal.goal_id, goal.frame_index,
                          "requested" if goal.request_frame else "re-planned", x, y, yaw,
                          list(goal.inspected_bars))

    def _resume(self, now: float) -> None:
        assert self.pose is not None
        header = self.goal_out.header("map")
        goal = self.ex.resume(now, self.pose, goal_stamp_ns=header.stamp_ns)
        if not self.ex.finished:
            self._publish_goal(goal, header)
        self.changed = True

    def _maybe_start(self, now: float) -> None:
        missing = self.alive.missing(self.settings.required_services)
        waiting = (f"waiting for services: {', '.join(missing)}" if missing
                   else "waiting for a robot pose" if self.pose is None else "")
        if waiting and now - self.started_s > self.settings.services_timeout_s:
            self.changed |= self.ex.fail(
                f"{waiting} (none after {self.settings.services_timeout_s:g} s)")
            return
        if waiting:
            if waiting != self.ex.message:
                self.ex.message = waiting
                self.changed = True
            return
        if not self.settings.autostart or self.pose is None:
            return
        header = self.goal_out.header("map")
        goal = self.ex.start(now, self.pose, goal_stamp_ns=header.stamp_ns)
        self._publish_goal(goal, header)
        self.changed = True

    def publish(self) -> None:
        msg = _status(self.status_out, self.ex)
        self.status_out.put(msg)
        if self.changed:
            self.svc.log.info("%s %.0f%%: %s", msg.state.value, 100 * msg.progress, msg.message)
        self.changed = False


def run(settings: MissionSettings) -> None:
    """Serve until SIGTERM/SIGINT."""
    with runner.service(settings) as svc:
        mission = _Mission(svc, settings)
        svc.ready()
        period = 1.0 / settings.status_rate_hz
        last = -period
        last_phase = None
        for _ in svc.every(_TICK_S):
            now = time.monotonic()
            mission.tick(now)
            if mission.changed or now - last >= period or mission.ex.phase != last_phase:
                mission.publish()
                last, last_phase = now, mission.ex.phase
        mission.ex.stop("the mission service is stopping")
        with contextlib.suppress(zenoh.ZError):
            mission.publish()
