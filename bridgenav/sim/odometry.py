"""Simulated wheel odometry: the robot's own estimate of its motion, with errors that drift.

The true motion of each kinematics step, a forward distance ``ds`` and a turn ``dtheta``
(``base_link``), is what a differential drive's two wheels roll::

    d_left = ds - dtheta * track_m / 2        d_right = ds + dtheta * track_m / 2

Odometry measures each wheel with a fixed scale error, ``d' = d (1 + e) + noise``, and
integrates ``ds' = (d_left' + d_right') / 2``, ``dtheta' = (d_right' - d_left') / track_m``
into a pose in ``odom`` (exact constant-twist arcs). The two wheel errors are set from the
two figures that describe drift::

    e_left  = sigma_s * scale_error - sigma_h * heading_drift_rad_per_m * track_m / 2
    e_right = sigma_s * scale_error + sigma_h * heading_drift_rad_per_m * track_m / 2

with seeded signs ``sigma_s, sigma_h`` in {-1, +1}: on a straight line the measured distance
is off by ``scale_error`` (2 %) and the heading turns by ``heading_drift`` (0.5 deg) per
metre; a turn in place is off by ``scale_error`` of its angle. Noise is zero-mean Gaussian
per wheel and step, with variance ``noise_m2_per_m * |d|`` (a random walk in distance).
Magnetic wheels slipping on steel is what the scale error stands for; the simulator's own
``slip_v`` is a separate, true shortfall of the motion itself.

``odom`` starts at the true start pose, so ``map`` and ``odom`` coincide until the
errors accumulate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bridgenav.errors import InvalidInputError
from bridgenav.robot import as_poses

__all__ = ["OdometryErrors", "WheelOdometry"]


@dataclass(frozen=True, slots=True)
class OdometryErrors:
    """The odometry error model (see the module docstring).

    Attributes
    ----------
    scale_error : relative distance error (0.02 = 2 %).
    heading_drift_deg_per_m : heading error per metre driven straight (0.5).
    noise_m2_per_m : per-wheel variance of the distance noise per metre rolled (1e-7:
        0.3 mm standard deviation after 1 m, 0.09 deg of heading with a 0.3 m track).
    track_m : distance between the two wheels (0.30).
    """

    scale_error: float = 0.02
    heading_drift_deg_per_m: float = 0.5
    noise_m2_per_m: float = 1e-7
    track_m: float = 0.30

    def __post_init__(self) -> None:
        checks = {
            "scale_error": 0.0 <= self.scale_error < 0.5,
            "heading_drift_deg_per_m": 0.0 <= self.heading_drift_deg_per_m <= 30.0,
            "noise_m2_per_m": 0.0 <= self.noise_m2_per_m <= 0.01,
            "track_m": 0.01 <= self.track_m <= 5.0,
        }
        for name, ok in checks.items():
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and ok):
                raise InvalidInputError(f"OdometryErrors.{name} = {v!r} is out of range")

    @classmethod
    def none(cls) -> OdometryErrors:
        """No drift and no noise: odometry equals the true motion."""
        return cls(scale_error=0.0, heading_drift_deg_per_m=0.0, noise_m2_per_m=0.0)


class WheelOdometry:
    """Integrates true motion into a drifting odometry pose in ``odom``.

    Parameters
    ----------
    pose : (3,) array_like
        The true start pose ``[x_m, y_m, yaw_rad]``; ``odom`` starts there.
    errors : OdometryErrors, default ``OdometryErrors()`` (2 %, 0.5 deg/m)
    seed : int or numpy Generator
        The signs of the two errors and the noise.

    Examples
    --------
    >>> odo = WheelOdometry([0.0, 0.0, 0.0], seed=1)
    >>> x, y, yaw = odo.update([0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    >>> round(abs(float(x) - 1.0), 2), round(abs(math.degrees(yaw)), 1)
    (0.02, 0.5)
    >>> exact = WheelOdometry([0.0, 0.0, 0.0], errors=OdometryErrors.none())
    >>> exact.update([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]).tolist()
    [1.0, 0.0, 0.0]
    """

    def __init__(self, pose: ArrayLike, *, errors: OdometryErrors | None = None,
                 seed: int | np.random.Generator = 0) -> None:
        p = as_poses(pose, name="pose")
        if len(p) != 1:
            raise InvalidInputError(f"pose must be one (3,) pose, got {len(p)}")
        self.errors = OdometryErrors() if errors is None else errors
        self._rng = np.random.default_rng(seed)
        e = self.errors
        sign_s, sign_h = self._rng.choice([-1.0, 1.0], size=2)
        half = sign_h * math.radians(e.heading_drift_deg_per_m) * e.track_m / 2.0
        #: The wheels' fixed relative errors (left, right).
        self.wheel_errors = (sign_s * e.scale_error - half, sign_s * e.scale_error + half)
        self._pose = p[0].copy()
        self.distance_m = 0.0

    @property
    def pose(self) -> NDArray[np.float64]:
        """(3,) the odometry pose ``[x_m, y_m, yaw_rad]`` in ``odom`` (a copy)."""
        return self._pose.copy()

    def update(self, true_before: ArrayLike, true_after: ArrayLike) -> NDArray[np.float64]:
        """Integrate one step of true motion (two true poses in ``map``); the new odometry
        pose.

        Raises
        ------
        InvalidInputError
            A pose is not three finite numbers.
        """
        a = as_poses(true_before, name="true_before")[0]
        b = as_poses(true_after, name="true_after")[0]
        dx, dy = b[0] - a[0], b[1] - a[1]
        dth = float(b[2] - a[2])      # the simulator's yaw is unwrapped
        # The step is an arc of constant twist: its length is the chord over sinc(dth / 2),
        # signed by the direction of travel along the heading at the arc's middle.
        mid_true = a[2] + dth / 2
        ds = (math.cos(mid_true) * dx + math.sin(mid_true) * dy) / _sinc_half(dth)
        e = self.errors
        half_track = e.track_m / 2.0
        wheels = np.array([ds - dth * half_track, ds + dth * half_track])
        measured = wheels * (1.0 + np.asarray(self.wheel_errors))
        if e.noise_m2_per_m > 0:
            measured += self._rng.normal(0.0, 1.0, 2) * np.sqrt(e.noise_m2_per_m
                                                                 * np.abs(wheels))
        ds_m = float(measured.mean())
        dth_m = float((measured[1] - measured[0]) / e.track_m)
        x, y, yaw = self._pose
        sinc = _sinc_half(dth_m)
        mid = yaw + dth_m / 2
        self._pose = np.array([x + ds_m * sinc * math.cos(mid),
                               y + ds_m * sinc * math.sin(mid), yaw + dth_m])
        self.distance_m += abs(ds_m)
        return self._pose.copy()


def _sinc_half(dth: float) -> float:
    """``sin(dth / 2) / (dth / 2)``, the chord of a unit arc of angle ``dth``; finite at 0."""
    return 1.0 - dth * dth / 24.0 if abs(dth) < 1e-4 else math.sin(dth / 2) / (dth / 2)
