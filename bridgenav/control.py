"""Trajectory tracking for the differential drive: feedforward plus Kanayama feedback.

The error of the robot pose against the reference, in the robot's frame::

    e_x =  cos(yaw) dx + sin(yaw) dy        (along the heading)
    e_y = -sin(yaw) dx + cos(yaw) dy        (to the left)
    e_yaw = wrap(yaw_ref - yaw)

gives the command (Kanayama et al., 1990, extended to reverse and to turns in place)::

    v     = v_ref cos(e_yaw) + k_x e_x
    omega = omega_ref + v_ref k_y e_y + (k_yaw0 + k_yaw |v_ref|) sin(e_yaw)

With V = (e_x^2 + e_y^2) / 2 + (1 - cos e_yaw) / k_y the Lyapunov derivative is
-k_x e_x^2 - (k_yaw0 + k_yaw |v_ref|) sin^2(e_yaw) / k_y for either sign of v_ref, so the same
law tracks forwards and in reverse; the constant ``k_yaw0`` keeps correcting the heading while
the reference turns in place (v_ref = 0). The command is then saturated at |v| and |omega|
limits and rate limited at the acceleration limits, so what the wheels get is always
admissible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bridgenav.errors import InvalidInputError
from bridgenav.robot import RobotModel, as_poses
from bridgenav.trajectory import TrajectoryState

__all__ = [
    "Supervision",
    "SupervisionLimits",
    "TrackingController",
    "TrackingGains",
    "predict_pose",
    "supervise",
    "tracking_error",
]


@dataclass(frozen=True, slots=True)
class TrackingGains:
    """Feedback gains: ``k_x`` [1/s], ``k_y`` [1/m^2], ``k_yaw`` [1/m], ``k_yaw0`` [1/s]."""

    k_x: float = 3.0
    k_y: float = 40.0
    k_yaw: float = 10.0
    k_yaw0: float = 4.0

    def __post_init__(self) -> None:
        for name in ("k_x", "k_y", "k_yaw", "k_yaw0"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidInputError(f"TrackingGains.{name} = {value!r}; expected > 0")


def tracking_error(reference_pose: ArrayLike, pose: ArrayLike) -> tuple[float, float, float]:
    """``(e_x_m, e_y_m, e_yaw_rad)``: the reference pose seen from the robot's pose.

    >>> tracking_error([1.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    (1.0, 0.0, 0.0)
    """
    r = as_poses(reference_pose, name="reference_pose")[0]
    p = as_poses(pose, name="pose")[0]
    dx, dy = r[0] - p[0], r[1] - p[1]
    c, s = math.cos(p[2]), math.sin(p[2])
    e_yaw = (r[2] - p[2] + math.pi) % (2.0 * math.pi) - math.pi
    return float(c * dx + s * dy), float(-s * dx + c * dy), float(e_yaw)


def predict_pose(pose: ArrayLike, v_mps: float, omega_radps: float,
                 dt_s: float) -> NDArray[np.float64]:
    """The pose ``dt_s`` seconds on at constant body velocities (the exact unicycle arc).

    The controller compares the reference with the robot *now*; a measured pose is some tens
    of milliseconds old by then, and on a simulated clock 4x faster a 0.1 s hiccup of wall
    time makes it 0.4 s old: 8 cm behind at the speed limit, which aborted tracking on the
    grid. O(1).

    >>> predict_pose([0.0, 0.0, 0.0], 0.2, 0.0, 0.5).round(3).tolist()
    [0.1, 0.0, 0.0]
    """
    p = as_poses(pose, name="pose")[0]
    turn = omega_radps * dt_s
    # the chord of the arc: its length v dt sinc(turn / 2), along the mean heading
    chord = v_mps * dt_s * (math.sin(turn / 2) / (turn / 2) if abs(turn) > 1e-9 else 1.0)
    heading = p[2] + turn / 2
    return np.array([p[0] + chord * math.cos(heading), p[1] + chord * math.sin(heading),
                     p[2] + turn])


@dataclass(slots=True)
class TrackingController:
    """Unicycle trajectory tracker issuing ``(v, omega)`` at ``rate_hz``.

    Stateful only in the last command, for the rate limit; :meth:`reset` clears it.

    Parameters
    ----------
    robot : RobotModel
        Limits used for saturation and rate limiting.
    gains : TrackingGains
    rate_hz : float
        Command rate (50 Hz): the rate limit allows ``a_max / rate_hz`` per command.

    Examples
    --------
    >>> from bridgenav.trajectory import TrajectoryState
    >>> ctl = TrackingController(RobotModel())
    >>> ref = TrajectoryState(0.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0)
    >>> ctl.command(ref, [0.0, 0.0, 0.0])
    (0.006, 0.0)
    """

    robot: RobotModel
    gains: TrackingGains = field(default_factory=TrackingGains)
    rate_hz: float = 50.0
    _last: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise InvalidInputError(f"rate_hz = {self.rate_hz!r}; expected a finite value > 0")

    def reset(self, v_mps: float = 0.0, omega_radps: float = 0.0) -> None:
        """Forget the last command (start from rest, or from the given velocities)."""
        self._last = (float(v_mps), float(omega_radps))

    def command(
        self, reference: TrajectoryState | ArrayLike, pose: ArrayLike
    ) -> tuple[float, float]:
        """The next ``(v_mps, omega_radps)`` command.

        Parameters
        ----------
        reference : TrajectoryState or array_like (5,)
            The reference now: a state from :meth:`Trajectory.at_time`, or
            ``[x_m, y_m, yaw_rad, v_mps, omega_radps]``.
        pose : (3,) array_like
            The robot's measured pose in ``map``.

        Returns
        -------
        (float, float)
            Saturated at the speed limits and rate limited at the acceleration limits.

        Raises
        ------
        InvalidInputError
            Malformed reference or pose.
        """
        if isinstance(reference, TrajectoryState):
            ref = (reference.x_m, reference.y_m, reference.yaw_rad, reference.v_mps,
                   reference.omega_radps)
        else:
            arr = np.asarray(reference, dtype=np.float64).reshape(-1)
            if arr.shape != (5,) or not np.isfinite(arr).all():
                raise InvalidInputError(
                    f"reference must be a TrajectoryState or 5 finite numbers, got {arr.shape}"
                )
            ref = tuple(float(v) for v in arr)
        e_x, e_y, e_yaw = tracking_error(ref[:3], pose)
        v_ref, w_ref = ref[3], ref[4]
        g = self.gains
        v = v_ref * math.cos(e_yaw) + g.k_x * e_x
        w = w_ref + v_ref * g.k_y * e_y + (g.k_yaw0 + g.k_yaw * abs(v_ref)) * math.sin(e_yaw)
        r = self.robot
        v = min(max(v, -r.max_speed_mps), r.max_speed_mps)
        w = min(max(w, -r.max_yaw_rate_radps), r.max_yaw_rate_radps)
        dv = r.max_accel_mps2 / self.rate_hz
        dw = r.max_yaw_accel_radps2 / self.rate_hz
        v = min(max(v, self._last[0] - dv), self._last[0] + dv)
        w = min(max(w, self._last[1] - dw), self._last[1] + dw)
        self._last = (float(v), float(w))
        return self._last


@dataclass(frozen=True, slots=True)
class SupervisionLimits:
    """When tracking ends.

    Attributes
    ----------
    pose_timeout_s : abort when the newest pose is older than this.
    goal_tolerance_m : done once the trajectory's time is over and the robot is this close
        to its last pose.
    settle_s : abort when the last pose is not reached this long after the trajectory's end.
    max_error_m : abort when the robot is farther than this from the trajectory's reference:
        the path was checked for the feet, not the way a tracker catching up cuts across
        (a robot held back for seconds, then chasing a reference 2 m ahead at full speed,
        took a foot off the steel at a junction).
    """

    pose_timeout_s: float = 0.5
    goal_tolerance_m: float = 0.03
    settle_s: float = 3.0
    max_error_m: float = 0.08

    def __post_init__(self) -> None:
        for name in ("pose_timeout_s", "goal_tolerance_m", "settle_s", "max_error_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise InvalidInputError(f"SupervisionLimits.{name} = {value!r}; expected >= 0")


@dataclass(frozen=True, slots=True)
class Supervision:
    """The verdict of :func:`supervise` for one control tick.

    Attributes
    ----------
    state : ``tracking`` (send the next command), ``done`` or ``aborted`` (send a zero
        command and stop).
    reason : why it ended (empty while tracking).
    error_m : the robot's distance from the reference now (0 without a pose).
    to_end_m : its distance from the trajectory's last pose (0 without a pose).
    """

    state: Literal["tracking", "done", "aborted"]
    reason: str
    error_m: float
    to_end_m: float


def supervise(
    *,
    elapsed_s: float,
    duration_s: float,
    pose: ArrayLike | None,
    pose_age_s: float,
    reference: TrajectoryState,
    final_xy: ArrayLike,
    limits: SupervisionLimits,
) -> Supervision:
    """Decide whether tracking goes on, is done, or must abort, at one control tick.

    Parameters
    ----------
    elapsed_s : time since the trajectory's start.
    duration_s : the trajectory's duration.
    pose : (3,) the newest measured pose in ``map``, or None before any.
    pose_age_s : how old it is (inf before any).
    reference : the trajectory's state at ``min(elapsed_s, duration_s)``.
    final_xy : (2,) the trajectory's last position.
    limits : the timeouts and the tolerance.

    Returns
    -------
    Supervision

    Notes
    -----
    In order: a stale or missing pose aborts; after the end, within tolerance is done;
    farther than ``max_error_m`` from the reference aborts; after the end plus ``settle_s``
    aborts; otherwise tracking. O(1).

    Examples
    --------
    >>> ref = TrajectoryState(5.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    >>> supervise(elapsed_s=5.2, duration_s=5.0, pose=[0.99, 0.0, 0.0], pose_age_s=0.01,
    ...           reference=ref, final_xy=[1.0, 0.0], limits=SupervisionLimits()).state
    'done'
    """
    if pose is None or not pose_age_s <= limits.pose_timeout_s:
        return Supervision("aborted", f"no pose for {pose_age_s:.2f} s "
                           f"(> {limits.pose_timeout_s:g} s)", 0.0, 0.0)
    here = as_poses(pose, name="pose")[0]
    end = np.asarray(final_xy, dtype=np.float64).reshape(2)
    error = math.hypot(reference.x_m - here[0], reference.y_m - here[1])
    to_end = math.hypot(end[0] - here[0], end[1] - here[1])
    if elapsed_s >= duration_s and to_end <= limits.goal_tolerance_m:
        return Supervision("done", f"end reached {elapsed_s - duration_s:.2f} s after the "
                           f"trajectory's end, {to_end:.3f} m from the last pose", error, to_end)
    if error > limits.max_error_m:
        return Supervision("aborted", f"{error:.3f} m from the trajectory's reference (more "
                           f"than {limits.max_error_m:g} m): off the checked path", error, to_end)
    if elapsed_s >= duration_s + limits.settle_s:
        return Supervision("aborted", f"the last pose not reached within {limits.settle_s:g} s "
                           f"of the end: {to_end:.3f} m away (tolerance "
                           f"{limits.goal_tolerance_m:g} m)", error, to_end)
    return Supervision("tracking", "", error, to_end)
