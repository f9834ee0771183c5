"""The motion controller process: a path -> a trajectory, tracked at a fixed rate.

Inputs: ``plan/path`` (the newest path preempts the one being tracked) and ``state/pose``
(the newest). On a path, :func:`bridgenav.trajectory.time_parameterize` gives the
jerk-limited trajectory, published on ``control/trajectory``; then every control period
(``control_rate_hz``, 50 Hz) a :class:`bridgenav.control.TrackingController` turns the
reference at the current time and the newest pose into a body velocity, published on
``control/cmd_vel`` (REAL_TIME, express) with an expiry ``command_ttl_s`` ahead, so the robot
stops by itself when commands stop coming.

Tracking ends when the trajectory's time is over and the robot is within
``goal_tolerance_m`` of its last pose (or ``settle_s`` later): one zero command, then no more
commands, and ``control/progress`` says ``done``. It is ``aborted`` (zero command first)
when the pose is older than ``pose_timeout_s``, when a new path preempts it, when the end is
not reached in time, or when the service stops. ``control/progress`` also reports
``tracking`` at ``progress_rate_hz``.
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import zenoh

from bridgenav.config import MotionControllerSettings
from bridgenav.control import TrackingController
from bridgenav.msgs import (
    ControlProgressMsg,
    PathMsg,
    RobotPoseMsg,
    TrajectoryMsg,
    VelocityCommandMsg,
    keys,
)
from bridgenav.services import runner
from bridgenav.services.common import Latest, drain, robot_model
from bridgenav.services.runner import Service, TypedPublisher
from bridgenav.trajectory import time_parameterize

__all__ = ["run"]

#: A trajectory starts this long after it is published, so the first reference is not
#: already behind when the first command goes out.
_LEAD_S = 0.05


@dataclass(slots=True)
class _Tracking:
    plan_id: int
    trajectory: Any
    controller: TrackingController
    start_s: float
    final_xy: np.ndarray
    max_error_m: float = 0.0
    last_progress_s: float = -math.inf


class _Controller:
    """The tracking state between control ticks (one trajectory at a time)."""

    def __init__(self, svc: Service, settings: MotionControllerSettings) -> None:
        self.svc = svc
        self.settings = settings
        self.robot = robot_model(settings.feet, settings.limits)
        rid = svc.robot_id
        self.cmd = svc.publisher(keys.cmd_vel(rid), VelocityCommandMsg)
        self.traj_out: TypedPublisher[TrajectoryMsg] = svc.publisher(
            keys.trajectory(rid), TrajectoryMsg
        )
        self.progress_out = svc.publisher(keys.progress(rid), ControlProgressMsg)
        self.current: _Tracking | None = None

    def send(self, v_mps: float, omega_radps: float, plan_id: int | None) -> None:
        now = time.time_ns()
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

    def begin(self, path: PathMsg, now_s: float) -> None:
        if self.current is not None:
            self.finish("aborted", now_s, 0.0, f"preempted by plan {path.plan_id}")
        trajectory = time_parameterize(path.poses, self.robot,
                                       limit_fraction=self.settings.limit_fraction)
        start_ns = time.time_ns() + int(_LEAD_S * 1e9)
        self.traj_out.put(TrajectoryMsg(
            header=self.traj_out.header("map"), plan_id=path.plan_id, start_ns=start_ns,
            samples=np.ascontiguousarray(trajectory.sample(rate_hz=self.settings.control_rate_hz)),
        ))
        self.current = _Tracking(
            plan_id=path.plan_id, trajectory=trajectory,
            controller=TrackingController(self.robot, rate_hz=self.settings.control_rate_hz),
            start_s=now_s + _LEAD_S,
            final_xy=np.asarray(path.poses[-1, :2], dtype=np.float64),
        )
        self.svc.log.info("plan %d: tracking a %.1f s trajectory over %.2f m", path.plan_id,
                          trajectory.duration_s, path.length_m)

    def step(self, pose: Latest[RobotPoseMsg], now_s: float) -> None:
        c = self.current
        if c is None:
            return
        s = self.settings
        if pose.value is None or pose.age_s() > s.pose_timeout_s:
            self.finish("aborted", now_s, 0.0,
                        f"no pose on {pose.key} for {pose.age_s():.2f} s "
                        f"(> {s.pose_timeout_s:g} s)")
            return
        here = pose.value.pose.as_array()
        t = max(0.0, now_s - c.start_s)
        duration = c.trajectory.duration_s
        reference = c.trajectory.at_time(min(t, duration))
        c.max_error_m = max(c.max_error_m,
                            math.hypot(reference.x_m - here[0], reference.y_m - here[1]))
        to_end = float(np.hypot(*(c.final_xy - here[:2])))
        if t >= duration and to_end <= s.goal_tolerance_m:
            self.finish("done", now_s, to_end, f"end reached {t - duration:.2f} s after the "
                        f"trajectory's end, {to_end:.3f} m from the last pose")
            return
        if t >= duration + s.settle_s:
            self.finish("aborted", now_s, to_end,
                        f"the last pose not reached within {s.settle_s:g} s of the end: "
                        f"{to_end:.3f} m away (tolerance {s.goal_tolerance_m:g} m)")
            return
        v, omega = c.controller.command(reference, here)
        self.send(float(v), float(omega), c.plan_id)
        if now_s - c.last_progress_s >= 1.0 / s.progress_rate_hz:
            self.progress("tracking", now_s)


def run(settings: MotionControllerSettings) -> None:
    """Serve until SIGTERM/SIGINT."""
    with runner.service(settings) as svc:
        rid = svc.robot_id
        paths = svc.subscriber(keys.path(rid), PathMsg)
        pose = Latest(svc, keys.pose(rid), RobotPoseMsg)
        ctl = _Controller(svc, settings)
        path_key = str(paths.key_expr)
        svc.ready()
        try:
            for _ in svc.every(1.0 / settings.control_rate_hz):
                pose.poll()
                newest = None
                for path in drain(svc, paths, PathMsg):
                    newest = path
                now = time.monotonic()
                if newest is not None:
                    with svc.guard(path_key, newest):
                        ctl.begin(newest, now)
                with svc.guard(pose.key):
                    ctl.step(pose, now)
        finally:
            # Best effort: the session may already be closing; the robot stops anyway when
            # the last command expires.
            if ctl.current is not None:
                with contextlib.suppress(zenoh.ZError):
                    ctl.finish("aborted", time.monotonic(), 0.0, "the controller is stopping")
