"""The motion controller process: a checked path -> a trajectory, tracked at a fixed rate.

Inputs: ``plan/path``, ``state/pose`` (the newest), the mission's ``mission/goal`` and
``mission/status`` and its liveliness token ``health/mission``, and the robot's own steel
(:class:`~bridgenav.services.known_steel.KnownSteel`).

A path is executed only when

1. it belongs to the mission's current goal (``plan_id`` is the goal id of the newest goal or
   status), the mission is alive (its token) and neither failed, stopped nor done;
2. :func:`bridgenav.safety.check_path` accepts it: bounded poses, segment lengths, total
   length, yaw, turning and implied duration (a 1e15 m segment or a 1e9 rad yaw is refused in
   microseconds), a first pose near the robot, and every pose densified to 1 cm / 2 degrees
   on the robot's steel (PIBC);
3. its jerk-limited trajectory (:func:`bridgenav.trajectory.time_parameterize`) and the
   samples published on ``control/trajectory`` are computed within ``trajectory_budget_s``
   (2 s), in a worker thread, never in the control loop. The
   bounds are ``path_bounds`` (:class:`bridgenav.safety.PathBounds`).

Otherwise it is refused with a typed event (``UnsafePathError``) and the plan in flight, if
any, goes on. An accepted path preempts the plan in flight. The trajectory is published on
``control/trajectory``; every control period (``control_rate_hz``, 50 Hz) a
:class:`bridgenav.control.TrackingController` turns the reference and the newest pose into a
body velocity on ``control/cmd_vel`` (REAL_TIME, express) with an expiry ``command_ttl_s``
ahead, so the robot stops by itself when commands stop coming.

:func:`bridgenav.control.supervise` decides each tick whether tracking is done or aborts (a
stale pose, the end not reached in time). Tracking also aborts when the mission fails,
stops, moves to another goal or its token disappears, and when the service stops: a zero
command first, then ``control/progress`` says ``aborted`` and why. ``control/progress``
reports ``tracking`` at ``progress_rate_hz`` and ``done`` at the end.
"""

from __future__ import annotations

import contextlib
import math
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Literal

import numpy as np
import zenoh

from bridgenav.config import MotionControllerSettings
from bridgenav.control import TrackingController, predict_pose, supervise
from bridgenav.msgs import (
    ControlProgressMsg,
    MissionGoalMsg,
    MissionState,
    MissionStatusMsg,
    PathMsg,
    RobotPoseMsg,
    TrajectoryMsg,
    VelocityCommandMsg,
    keys,
)
from bridgenav.robot import RobotModel
from bridgenav.safety import UnsafePathError, check_path
from bridgenav.services import runner
from bridgenav.services.common import Latest, drain
from bridgenav.services.known_steel import KnownSteel
from bridgenav.services.runner import Service, TypedPublisher
from bridgenav.trajectory import Trajectory, time_parameterize

__all__ = ["run"]

#: A trajectory starts this long after it is published, so the first reference is not
#: already behind when the first command goes out.
_LEAD_S = 0.05
#: Mission states in which a plan may not run.
_HALTED = frozenset({MissionState.FAILED, MissionState.STOPPED, MissionState.DONE})


@dataclass(slots=True)
class _Tracking:
    plan_id: int
    trajectory: Trajectory
    controller: TrackingController
    start_s: float
    final_xy: np.ndarray
    max_error_m: float = 0.0
    last_progress_s: float = -math.inf


@dataclass(slots=True)
class _Pending:
    path: PathMsg
    future: Future[tuple[Trajectory, np.ndarray]]
    since_s: float


def _compute(poses: np.ndarray, robot: RobotModel, limit_fraction: float,
             rate_hz: float) -> tuple[Trajectory, np.ndarray]:
    """The trajectory and its samples for ``control/trajectory``, in the worker: sampling a
    long trajectory costs more than computing it (a 900 s one: 25 ms, then 11 s for 45 000
    samples under load), so neither may run in the control loop."""
    trajectory = time_parameterize(poses, robot, limit_fraction=limit_fraction)
    return trajectory, np.ascontiguousarray(trajectory.sample(rate_hz=rate_hz))


class _Mission:
    """What the controller knows of the mission: alive, its current goal, its state."""

    def __init__(self, svc: Service) -> None:
        rid = svc.robot_id
        self.svc = svc
        self.goals = Latest(svc, keys.goal(rid), MissionGoalMsg)
        self.status = Latest(svc, keys.status(rid), MissionStatusMsg)
        self.health_key = keys.health(rid, "mission")
        self.tokens = svc.session.liveliness().declare_subscriber(
            self.health_key, zenoh.handlers.RingChannel(16), history=True)
        self.alive = False
        self.goal_id: int | None = None
        self.state: MissionState | None = None

    def poll(self) -> None:
        while (sample := self.tokens.try_recv()) is not None:
            self.alive = sample.kind == zenoh.SampleKind.PUT
        goal = self.goals.poll()
        status = self.status.poll()
        # the newer of the two names the current goal (a status can carry none yet)
        newer = max((m for m in (goal, status) if m is not None),
                    key=lambda m: m.header.stamp_ns, default=None)
        if newer is not None and newer.goal_id is not None:
            self.goal_id = newer.goal_id
        if status is not None:
            self.state = status.state

    def refusal(self, plan_id: int) -> str | None:
        """Why plan ``plan_id`` may not run now, or None."""
        if not self.alive:
            return f"no live mission ({self.health_key} absent)"
        if self.state in _HALTED:
            return f"the mission is {self.state.value}"
        if self.goal_id is None:
            return "the mission has no goal yet"
        if plan_id != self.goal_id:
            return f"plan {plan_id} is not the mission's current goal {self.goal_id}"
        return None


class _Controller:
    """The tracking state between control ticks (one trajectory at a time)."""

    def __init__(self, svc: Service, settings: MotionControllerSettings) -> None:
        self.svc = svc
        self.settings = settings
        self.robot: RobotModel = settings.robot.model()
        self.limits = settings.supervision()
        self.bounds = settings.path_bounds.bounds()
        rid = svc.robot_id
        self.cmd = svc.publisher(keys.cmd_vel(rid), VelocityCommandMsg)
        self.traj_out: TypedPublisher[TrajectoryMsg] = svc.publisher(
            keys.trajectory(rid), TrajectoryMsg
        )
        self.progress_out = svc.publisher(keys.progress(rid), ControlProgressMsg)
        self.current: _Tracking | None = None
        self.pending: _Pending | None = None
        self.path_key = keys.path(rid)
        # One worker: trajectories are computed off the control loop, one at a time.
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="trajectory")

    def send(self, v_mps: float, omega_radps: float, plan_id: int | None) -> None:
        now = self.svc.clock.now_ns()
        self.cmd.put(VelocityCommandMsg(
            header=self.cmd.header("base_link", stamp_ns=now), v_mps=v_mps,
            omega_radps=omega_radps, expires_ns=now + int(self.settings.command_ttl_s * 1e9),
            plan_id=plan_id,
        ))

    def progress(self, state: Literal["tracking", "done", "aborted"], now_s: float,
                 final_error_m: float = 0.0, message: str = "") -> None:
        c = self.current
        assert c is not None
        c.last_progress_s = now_s
        self.progress_out.put(ControlProgressMsg(
            header=self.progress_out.header("map"), plan_id=c.plan_id, state=state,
            elapsed_s=max(0.0, now_s - c.start_s), duration_s=c.trajectory.duration_s,
            max_error_m=c.max_error_m, final_error_m=final_error_m, message=message[:2000],
        ))

    def finish(self, state: Literal["done", "aborted"], now_s: float, final_error_m: float,
               message: str) -> None:
        c = self.current
        assert c is not None
        self.send(0.0, 0.0, c.plan_id)
        self.progress(state, now_s, final_error_m, message)
        log = self.svc.log.info if state == "done" else self.svc.log.warning
        log("plan %d %s: %s (max tracking error %.3f m)", c.plan_id, state, message,
            c.max_error_m)
        self.current = None

    # -- a new path: checks, then the trajectory off the loop ---------------------------
    def offer(self, path: PathMsg, mission: _Mission, pose: Latest[RobotPoseMsg],
              steel: KnownSteel, now_s: float) -> None:
        """Check ``path``; when it may run, start computing its trajectory.

        Raises
        ------
        UnsafePathError : the path does not belong to the current goal, is out of bounds,
            does not start at the robot, or leaves the robot's steel.
        """
        why = mission.refusal(path.plan_id)
        if why is not None:
            raise UnsafePathError(f"plan {path.plan_id} refused: {why}")
        if steel.region is None:
            raise UnsafePathError(f"plan {path.plan_id} refused: the robot knows no steel yet")
        if pose.value is None or pose.age_s() > self.settings.pose_timeout_s:
            raise UnsafePathError(f"plan {path.plan_id} refused: no fresh pose on {pose.key}")
        try:
            check_path(path.poses, robot=self.robot, steel=steel.region, bounds=self.bounds,
                       current_pose=pose.value.pose.as_array())
        except UnsafePathError as err:
            raise UnsafePathError(f"plan {path.plan_id} refused: {err}") from err
        future = self.pool.submit(_compute, path.poses, self.robot,
                                  self.settings.limit_fraction, self.settings.control_rate_hz)
        self.pending = _Pending(path, future, now_s)

    def collect(self, now_s: float) -> None:
        """Start tracking the pending trajectory once computed (or refuse it, late)."""
        p = self.pending
        if p is None:
            return
        if not p.future.done():
            if now_s - p.since_s > self.settings.trajectory_budget_s:
                self.pending = None  # the worker finishes in vain; its result is dropped
                raise UnsafePathError(
                    f"plan {p.path.plan_id} refused: its trajectory took more than "
                    f"{self.settings.trajectory_budget_s:g} s to compute")
            return
        self.pending = None
        trajectory, samples = p.future.result()  # InvalidInputError: reported by the guard
        if trajectory.duration_s > self.bounds.max_duration_s:
            raise UnsafePathError(f"plan {p.path.plan_id} refused: a {trajectory.duration_s:.0f}"
                                  f" s trajectory (at most {self.bounds.max_duration_s:g} s)")
        self.begin(p.path, trajectory, samples, now_s)

    def begin(self, path: PathMsg, trajectory: Trajectory, samples: np.ndarray,
              now_s: float) -> None:
        if self.current is not None:
            self.finish("aborted", now_s, 0.0, f"preempted by plan {path.plan_id}")
        start_ns = self.svc.clock.now_ns() + int(_LEAD_S * 1e9)
        self.traj_out.put(TrajectoryMsg(
            header=self.traj_out.header("map"), plan_id=path.plan_id, start_ns=start_ns,
            samples=samples,
        ))
        self.current = _Tracking(
            plan_id=path.plan_id, trajectory=trajectory,
            controller=TrackingController(self.robot, rate_hz=self.settings.control_rate_hz),
            start_s=now_s + _LEAD_S,
            final_xy=np.asarray(path.poses[-1, :2], dtype=np.float64),
        )
        self.svc.log.info("plan %d: tracking a %.1f s trajectory over %.2f m", path.plan_id,
                          trajectory.duration_s, path.length_m)

    # -- every tick --------------------------------------------------------------------
    def halt_if(self, mission: _Mission, now_s: float) -> None:
        """Abort the plan in flight when the mission no longer wants it."""
        c = self.current
        if c is None:
            return
        why = mission.refusal(c.plan_id)
        if why is not None:
            self.finish("aborted", now_s, 0.0, f"stopped: {why}")

    def step(self, pose: Latest[RobotPoseMsg], now_s: float) -> None:
        c = self.current
        if c is None:
            return
        t = max(0.0, now_s - c.start_s)
        duration = c.trajectory.duration_s
        reference = c.trajectory.at_time(min(t, duration))
        here = None
        if pose.value is not None:
            # the pose as it is now (the stack's stamps share one clock, as command expiry
            # and the mission's map stamps assume), at most the pose timeout on
            m = pose.value
            lag = (self.svc.clock.now_ns() - m.header.stamp_ns) / 1e9
            here = predict_pose(m.pose.as_array(), m.v_mps, m.omega_radps,
                                min(max(lag, 0.0), self.limits.pose_timeout_s))
        verdict = supervise(elapsed_s=t, duration_s=duration, pose=here,
                            pose_age_s=pose.age_s(), reference=reference,
                            final_xy=c.final_xy, limits=self.limits)
        c.max_error_m = max(c.max_error_m, verdict.error_m)
        if verdict.state != "tracking":
            reason = verdict.reason
            if here is None or verdict.reason.startswith("no pose"):
                reason = f"{reason} on {pose.key}"
            self.finish(verdict.state, now_s, verdict.to_end_m, reason)
            return
        assert here is not None
        v, omega = c.controller.command(reference, here)
        self.send(float(v), float(omega), c.plan_id)
        if now_s - c.last_progress_s >= 1.0 / self.settings.progress_rate_hz:
            self.progress("tracking", now_s)


def run(settings: MotionControllerSettings) -> None:
    """Serve until SIGTERM/SIGINT."""
    with runner.service(settings) as svc:
        rid = svc.robot_id
        paths = svc.subscriber(keys.path(rid), PathMsg)
        pose = Latest(svc, keys.pose(rid), RobotPoseMsg)
        mission = _Mission(svc)
        steel = KnownSteel(svc).start()
        ctl = _Controller(svc, settings)
        path_key = str(paths.key_expr)
        svc.ready()
        try:
            for _ in svc.every(1.0 / settings.control_rate_hz):
                pose.poll()
                mission.poll()
                now = svc.clock.monotonic()
                for path in drain(svc, paths, PathMsg):
                    with svc.guard(path_key, path):
                        ctl.offer(path, mission, pose, steel, now)
                with svc.guard(path_key):
                    ctl.collect(now)
                ctl.halt_if(mission, now)
                with svc.guard(pose.key):
                    ctl.step(pose, now)
        finally:
            ctl.pool.shutdown(wait=False, cancel_futures=True)
            # Best effort: the session may already be closing; the robot stops anyway when
            # the last command expires.
            if ctl.current is not None:
                with contextlib.suppress(zenoh.ZError):
                    ctl.finish("aborted", svc.clock.monotonic(), 0.0, "the controller is stopping")
