"""Jerk-limited time parameterisation of rotate-translate paths with ruckig.

A path from :mod:`bridgenav.rrt` is a chain of straight moves along the heading (forwards or
in reverse) and turns in place. Each straight move becomes one 1-DoF ruckig profile along its
length, each turn one 1-DoF profile in yaw, rest to rest: the robot stops at every corner
anyway, because a differential drive cannot change its heading while keeping both feet on a
straight flange. Consecutive collinear moves in the same sense are merged into one profile
first, so the robot does not stop where it does not turn.

Each profile is time-optimal under the limits (ruckig), so |v|, |omega|, the accelerations and
the jerks hold everywhere, and the geometry is exact: the robot stays on the planned lines.
Per-axis profiles in x and y would let a diagonal move exceed v_max by up to sqrt(2); a profile
along the segment's length does not.

Never set ruckig's ``intermediate_positions``: the community build then sends the problem to a
cloud API. This module only ever sets current/target states and limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import ruckig
from numpy.typing import ArrayLike, NDArray

from bridgenav.errors import InvalidInputError
from bridgenav.robot import RobotModel, as_poses

__all__ = [
    "TRACKING_LIMIT_FRACTION",
    "Segment",
    "Trajectory",
    "TrajectoryState",
    "profile_duration_s",
    "time_parameterize",
]

#: The share of every limit the stack's trajectories use (the motion controller's default,
#: and ``bridgenav plan``'s), so the tracker keeps authority to catch up after wheel slip.
TRACKING_LIMIT_FRACTION = 0.9

SegmentKind = Literal["move", "turn"]
_XY_TOL_M = 1e-9
_LATERAL_TOL = 1e-6


@dataclass(frozen=True, slots=True)
class TrajectoryState:
    """The reference at one instant (``map`` frame).

    Attributes
    ----------
    t_s, x_m, y_m, yaw_rad : time and pose.
    v_mps, omega_radps : body velocities (v < 0 when reversing).
    accel_mps2, yaw_accel_radps2 : their derivatives.
    """

    t_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    v_mps: float
    omega_radps: float
    accel_mps2: float
    yaw_accel_radps2: float

    @property
    def pose(self) -> NDArray[np.float64]:
        """(3,) ``[x_m, y_m, yaw_rad]``."""
        return np.array([self.x_m, self.y_m, self.yaw_rad])


@dataclass(frozen=True, slots=True, eq=False)
class Segment:
    """One rest-to-rest piece: a straight ``move`` (signed ``amount`` metres along the
    heading, negative in reverse) or a ``turn`` (signed ``amount`` radians)."""

    kind: SegmentKind
    start_pose: NDArray[np.float64]
    amount: float
    start_s: float
    duration_s: float
    profile: Any  # ruckig.Trajectory, 1 DoF


@dataclass(frozen=True, slots=True, eq=False)
class Trajectory:
    """A time-parameterised rotate-translate path.

    Attributes
    ----------
    segments : the rest-to-rest pieces in order.
    duration_s : total duration.
    poses : (S + 1, 3) read-only, the pose at each segment boundary.
    """

    segments: tuple[Segment, ...]
    duration_s: float
    poses: NDArray[np.float64]

    def __post_init__(self) -> None:
        self.poses.flags.writeable = False

    def at_time(self, t_s: float) -> TrajectoryState:
        """The reference state at ``t_s`` (clamped to [0, duration_s])."""
        t = min(max(float(t_s), 0.0), self.duration_s)
        if not self.segments:
            x, y, yaw = self.poses[0]
            return TrajectoryState(t, float(x), float(y), float(yaw), 0.0, 0.0, 0.0, 0.0)
        starts = [s.start_s for s in self.segments]
        k = max(0, int(np.searchsorted(starts, t, side="right")) - 1)
        seg = self.segments[k]
        tau = min(max(t - seg.start_s, 0.0), seg.duration_s)
        p, v, a = (float(q[0]) for q in seg.profile.at_time(tau))
        x0, y0, h = (float(q) for q in seg.start_pose)
        if seg.kind == "move":
            sign = 1.0 if seg.amount >= 0 else -1.0
            c, s = math.cos(h), math.sin(h)
            return TrajectoryState(t, x0 + sign * p * c, y0 + sign * p * s, h, sign * v, 0.0,
                                   sign * a, 0.0)
        return TrajectoryState(t, x0, y0, h + p, 0.0, v, 0.0, a)

    def sample(self, rate_hz: float = 50.0) -> NDArray[np.float64]:
        """(K, 6) rows ``[t_s, x_m, y_m, yaw_rad, v_mps, omega_radps]`` every 1/rate_hz s from
        0, with the final state last.

        Raises
        ------
        InvalidInputError
            When ``rate_hz`` is not a finite positive number.
        """
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise InvalidInputError(f"rate_hz = {rate_hz!r}; expected a finite value > 0")
        times = np.arange(0.0, self.duration_s, 1.0 / rate_hz)
        times = np.append(times, self.duration_s)
        rows = [self.at_time(t) for t in times]
        return np.array(
            [[r.t_s, r.x_m, r.y_m, r.yaw_rad, r.v_mps, r.omega_radps] for r in rows]
        ).reshape(-1, 6)


def _profile(distance: float, v_max: float, a_max: float, j_max: float) -> Any:
    """Time-optimal rest-to-rest 1-DoF profile from 0 to ``distance`` (ruckig)."""
    inp = ruckig.InputParameter(1)
    inp.current_position = [0.0]
    inp.current_velocity = [0.0]
    inp.current_acceleration = [0.0]
    inp.target_position = [float(distance)]
    inp.target_velocity = [0.0]
    inp.target_acceleration = [0.0]
    inp.max_velocity = [v_max]
    inp.max_acceleration = [a_max]
    inp.max_jerk = [j_max]
    traj = ruckig.Trajectory(1)
    result = ruckig.Ruckig(1).calculate(inp, traj)
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise InvalidInputError(f"ruckig could not compute a profile over {distance}: {result}")
    return traj


def profile_duration_s(distance: float, v_max: float, a_max: float, j_max: float) -> float:
    """Duration of the time-optimal rest-to-rest 1-DoF profile over ``distance``.

    >>> round(profile_duration_s(1.0, 0.2, 0.3, 1.5), 3)
    5.867
    """
    return float(_profile(abs(distance), v_max, a_max, j_max).duration)


def _pieces(p: NDArray[np.float64]) -> list[tuple[SegmentKind, NDArray[np.float64], float]]:
    """Split a pose chain into (kind, start pose, signed amount), merging collinear moves."""
    out: list[tuple[SegmentKind, NDArray[np.float64], float]] = []
    for k in range(len(p) - 1):
        a, b = p[k], p[k + 1]
        d = b[:2] - a[:2]
        dist = math.hypot(d[0], d[1])
        dyaw = b[2] - a[2]
        if dist <= _XY_TOL_M and abs(dyaw) <= 1e-12:
            continue
        if dist <= _XY_TOL_M:
            out.append(("turn", a, float(dyaw)))
            continue
        if abs(dyaw) > 1e-9:
            raise InvalidInputError(
                f"segment {k} changes both position and yaw ({dist:.4g} m, {dyaw:.4g} rad); a "
                "differential drive moves straight along its heading or turns in place"
            )
        u = np.array([math.cos(a[2]), math.sin(a[2])])
        along = float(d @ u)
        lateral = abs(float(d[0] * u[1] - d[1] * u[0]))
        if lateral > _LATERAL_TOL + 1e-3 * dist:
            raise InvalidInputError(
                f"segment {k} moves {lateral:.4g} m sideways of its heading; a differential "
                "drive moves only along its heading"
            )
        if out and out[-1][0] == "move" and (out[-1][2] > 0) == (along > 0) and abs(
            out[-1][1][2] - a[2]
        ) <= 1e-12:
            kind, start, amount = out[-1]
            out[-1] = (kind, start, amount + along)
        else:
            out.append(("move", a, along))
    return out


def time_parameterize(
    poses: ArrayLike | Any,
    robot: RobotModel | None = None,
    *,
    limit_fraction: float = 1.0,
) -> Trajectory:
    """Time-parameterise a rotate-translate path, segment by segment, with ruckig.

    Parameters
    ----------
    poses : (M, 3) array_like or :class:`bridgenav.rrt.Path`
        ``[x_m, y_m, yaw_rad]`` in ``map``, yaw unwrapped; consecutive poses differ in yaw only
        (a turn in place) or in position only, along the heading (a move, either sense).
    robot : RobotModel, optional
        The limits (DESIGN.md defaults): linear v/a/jerk for moves, yaw rate/acceleration/jerk
        for turns.
    limit_fraction : float in (0, 1]
        Plan with this fraction of every limit, leaving the tracking controller authority to
        catch up (wheel slip).

    Returns
    -------
    Trajectory

    Raises
    ------
    InvalidInputError
        Malformed poses, a segment that is neither a move along the heading nor a turn in
        place, or a bad ``limit_fraction``.

    Notes
    -----
    One ruckig 1-DoF calculation per segment (tens of microseconds each); O(segments).
    ``intermediate_positions`` is never set.

    Examples
    --------
    >>> traj = time_parameterize([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, np.pi / 2]])
    >>> [s.kind for s in traj.segments], round(traj.duration_s, 2)
    (['move', 'turn'], 9.28)
    >>> traj.sample(rate_hz=50).shape
    (466, 6)
    """
    robot = RobotModel() if robot is None else robot
    if not (math.isfinite(limit_fraction) and 0 < limit_fraction <= 1):
        raise InvalidInputError(f"limit_fraction = {limit_fraction!r}; expected 0 < f <= 1")
    p = as_poses(getattr(poses, "poses", poses))
    f = limit_fraction
    segments: list[Segment] = []
    t = 0.0
    bounds = [p[0].copy()]
    for kind, start, amount in _pieces(p):
        if kind == "move":
            prof = _profile(abs(amount), f * robot.max_speed_mps, f * robot.max_accel_mps2,
                            f * robot.max_jerk_mps3)
        else:
            prof = _profile(amount, f * robot.max_yaw_rate_radps,
                            f * robot.max_yaw_accel_radps2, f * robot.max_yaw_jerk_radps3)
        seg = Segment(kind, np.array(start, dtype=np.float64), amount, t, float(prof.duration),
                      prof)
        seg.start_pose.flags.writeable = False
        segments.append(seg)
        t += seg.duration_s
        end = start.copy()
        if kind == "move":
            end[:2] += amount * np.array([math.cos(start[2]), math.sin(start[2])])
        else:
            end[2] += amount
        bounds.append(end)
    return Trajectory(tuple(segments), t, np.array(bounds))

