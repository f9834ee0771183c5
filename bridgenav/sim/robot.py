"""Simulated kinematics of the robot in mobile mode: a unicycle with slip and velocity noise.

:meth:`SimRobot.step` applies a ``(v, omega)`` command for ``dt_s`` seconds, integrating the
unicycle exactly (constant-twist arcs) on sub-steps of at most ``1 / rate_hz`` (200 Hz by
default). Wheel slip scales the achieved velocities (0.95 = the robot makes 95 % of what it was
told); velocity noise adds zero-mean Gaussian noise to each sub-step's velocities, from a
seeded generator, so a run repeats exactly for a seed.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bridgenav.errors import InvalidInputError
from bridgenav.robot import as_poses

__all__ = ["SimRobot"]


class SimRobot:
    """A simulated differential-drive robot reporting its pose in ``map``.

    Parameters
    ----------
    pose : (3,) array_like
        Initial ``[x_m, y_m, yaw_rad]``.
    rate_hz : float, >= 100
        Integration rate.
    slip_v, slip_omega : float, > 0
        Scale factors on the achieved linear and angular velocity.
    noise_v_mps, noise_omega_radps : float, >= 0
        Standard deviations of the velocity noise per sub-step.
    seed : int or numpy Generator
        The noise's randomness.

    Examples
    --------
    >>> bot = SimRobot([0.0, 0.0, 0.0])
    >>> np.round(bot.step(0.1, 0.0, 1.0), 6).tolist()
    [0.1, 0.0, 0.0]
    """

    def __init__(
        self,
        pose: ArrayLike,
        *,
        rate_hz: float = 200.0,
        slip_v: float = 1.0,
        slip_omega: float = 1.0,
        noise_v_mps: float = 0.0,
        noise_omega_radps: float = 0.0,
        seed: int | np.random.Generator = 0,
    ) -> None:
        p = as_poses(pose, name="pose")
        if len(p) != 1:
            raise InvalidInputError(f"pose must be one (3,) pose, got {len(p)}")
        if not (math.isfinite(rate_hz) and rate_hz >= 100):
            raise InvalidInputError(f"rate_hz = {rate_hz!r}; expected >= 100 Hz")
        for name, value in (("slip_v", slip_v), ("slip_omega", slip_omega)):
            if not (math.isfinite(value) and value > 0):
                raise InvalidInputError(f"{name} = {value!r}; expected a finite value > 0")
        for name, value in (("noise_v_mps", noise_v_mps),
                            ("noise_omega_radps", noise_omega_radps)):
            if not (math.isfinite(value) and value >= 0):
                raise InvalidInputError(f"{name} = {value!r}; expected a finite value >= 0")
        self._pose = p[0].copy()
        self.rate_hz = float(rate_hz)
        self.slip_v = float(slip_v)
        self.slip_omega = float(slip_omega)
        self.noise_v_mps = float(noise_v_mps)
        self.noise_omega_radps = float(noise_omega_radps)
        self._rng = np.random.default_rng(seed)
        self.time_s = 0.0

    @property
    def pose(self) -> NDArray[np.float64]:
        """(3,) current ``[x_m, y_m, yaw_rad]`` (a copy; yaw unwrapped)."""
        return self._pose.copy()

    def step(self, v_mps: float, omega_radps: float, dt_s: float) -> NDArray[np.float64]:
        """Apply the command for ``dt_s`` seconds; returns the new pose.

        Raises
        ------
        InvalidInputError
            Non-finite command or ``dt_s`` not finite and >= 0.
        """
        if not (math.isfinite(v_mps) and math.isfinite(omega_radps)):
            raise InvalidInputError(f"command ({v_mps!r}, {omega_radps!r}) is not finite")
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise InvalidInputError(f"dt_s = {dt_s!r}; expected a finite value >= 0")
        n = max(1, math.ceil(dt_s * self.rate_hz - 1e-9))
        h = dt_s / n
        v = np.full(n, v_mps * self.slip_v)
        w = np.full(n, omega_radps * self.slip_omega)
        if self.noise_v_mps > 0:
            v += self._rng.normal(0.0, self.noise_v_mps, n)
        if self.noise_omega_radps > 0:
            w += self._rng.normal(0.0, self.noise_omega_radps, n)
        x, y, yaw = self._pose
        for vi, wi in zip(v, w, strict=True):
            dth = wi * h
            # exact arc of constant (v, omega); the chord form stays finite as omega -> 0
            sinc = 1.0 - dth * dth / 6.0 if abs(dth) < 1e-6 else math.sin(dth / 2) / (dth / 2)
            mid = yaw + dth / 2
            x += vi * h * sinc * math.cos(mid)
            y += vi * h * sinc * math.sin(mid)
            yaw += dth
        self._pose = np.array([x, y, yaw])
        self.time_s += dt_s
        return self._pose.copy()
