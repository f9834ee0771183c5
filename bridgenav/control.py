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

import numpy as np
from numpy.typing import ArrayLike

from bridgenav.errors import InvalidInputError
from bridgenav.robot import RobotModel, as_poses
from bridgenav.trajectory import TrajectoryState

__all__ = ["TrackingController", "TrackingGains", "tracking_error"]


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
