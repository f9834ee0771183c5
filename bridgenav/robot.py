"""The robot model: the two magnetic feet and the kinematic limits of mobile mode.

A pose ``(x, y, yaw)`` (metres, metres, radians, frame ``map``) is the midpoint between the two
foot centres; ``yaw`` points from the rear foot to the front foot (DESIGN.md, "The robot").
In mobile mode the robot is a differential drive: it turns in place and drives forwards or
backwards along its heading, never sideways.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from bridgenav.errors import InvalidInputError

__all__ = ["RobotModel", "as_poses"]


def as_poses(poses: ArrayLike, *, name: str = "poses") -> NDArray[np.float64]:
    """Validate and convert ``poses`` to an (M, 3) float64 array ``[x_m, y_m, yaw_rad]``.

    A single (3,) pose becomes (1, 3).

    Raises
    ------
    InvalidInputError
        When the array is not (M, 3) / (3,) or holds NaN or Inf.
    """
    try:
        p = np.asarray(poses, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InvalidInputError(f"{name} must be numeric (M, 3) poses: {err}") from err
    if p.ndim == 1 and p.shape == (3,):
        p = p.reshape(1, 3)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InvalidInputError(f"{name} must have shape (M, 3) [x, y, yaw], got {p.shape}")
    if not np.isfinite(p).all():
        raise InvalidInputError(f"{name} holds NaN or Inf")
    return p


@dataclass(frozen=True, slots=True)
class RobotModel:
    """Feet geometry and kinematic limits (defaults from DESIGN.md; all configurable).

    Attributes
    ----------
    foot_spacing_m : distance between the two foot centres (0.40 m).
    foot_length_m : foot size along the heading (0.18 m).
    foot_width_m : foot size across the heading (0.22 m).
    max_speed_mps, max_accel_mps2, max_jerk_mps3 : limits on |v|, |dv/dt|, |d2v/dt2|
        (0.2 m/s, 0.3 m/s^2, 1.5 m/s^3).
    max_yaw_rate_radps : limit on |omega| (0.6 rad/s).
    max_yaw_accel_radps2, max_yaw_jerk_radps3 : limits on |d omega/dt| and |d2 omega/dt2|
        (1.0 rad/s^2 and 5.0 rad/s^3). Chosen so that the outermost foot corner, 0.31 m from
        the pivot, sees about the linear limits during a turn in place
        (0.31 m x 1.0 rad/s^2 = 0.31 m/s^2; 0.31 m x 5.0 rad/s^3 = 1.55 m/s^3).

    Examples
    --------
    >>> robot = RobotModel()
    >>> round(robot.body_length_m, 2)
    0.58
    >>> robot.footprint_corners([[0.0, 0.0, 0.0]]).shape
    (1, 8, 2)
    """

    foot_spacing_m: float = 0.40
    foot_length_m: float = 0.18
    foot_width_m: float = 0.22
    max_speed_mps: float = 0.2
    max_yaw_rate_radps: float = 0.6
    max_accel_mps2: float = 0.3
    max_jerk_mps3: float = 1.5
    max_yaw_accel_radps2: float = 1.0
    max_yaw_jerk_radps3: float = 5.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise InvalidInputError(f"RobotModel.{f.name} = {value!r}; expected a finite > 0")
        if self.foot_spacing_m < self.foot_length_m:
            raise InvalidInputError(
                f"foot_spacing_m = {self.foot_spacing_m} is less than foot_length_m = "
                f"{self.foot_length_m}: the feet would overlap"
            )

    @property
    def body_length_m(self) -> float:
        """Length from the rear edge of the rear foot to the front edge of the front foot."""
        return self.foot_spacing_m + self.foot_length_m

    @property
    def corner_offsets(self) -> NDArray[np.float64]:
        """(8, 2) foot corners in ``base_link`` (x forward, y left): rear foot, then front
        foot, each counter-clockwise from its rear-right corner."""
        hl, hw, hs = self.foot_length_m / 2, self.foot_width_m / 2, self.foot_spacing_m / 2
        foot = np.array([[-hl, -hw], [hl, -hw], [hl, hw], [-hl, hw]])
        shift = np.array([[-hs, 0.0], [hs, 0.0]])
        return (foot[None, :, :] + shift[:, None, :]).reshape(8, 2)

    @property
    def sweep_radius_m(self) -> float:
        """Distance from the pose to the farthest foot corner (radius swept by a turn)."""
        return float(np.hypot(*self.corner_offsets.T).max())

    def footprint_corners(self, poses: ArrayLike) -> NDArray[np.float64]:
        """Foot corners of each pose in ``map``.

        Parameters
        ----------
        poses : (M, 3) array_like or (3,)
            ``[x_m, y_m, yaw_rad]`` in ``map``.

        Returns
        -------
        (M, 8, 2) float64
            Corners ordered as :attr:`corner_offsets`. O(M), one numpy expression.

        Raises
        ------
        InvalidInputError
            When ``poses`` is not (M, 3) or holds NaN/Inf.
        """
        p = as_poses(poses)
        c, s = np.cos(p[:, 2:3]), np.sin(p[:, 2:3])
        ox, oy = self.corner_offsets.T
        out = np.empty((len(p), 8, 2))
        out[:, :, 0] = p[:, 0:1] + c * ox - s * oy
        out[:, :, 1] = p[:, 1:2] + s * ox + c * oy
        return out

    def footprint(self, pose: ArrayLike) -> shapely.MultiPolygon:
        """The two feet of one pose as a shapely MultiPolygon in ``map`` (for figures)."""
        corners = self.footprint_corners(pose)[0]
        return shapely.MultiPolygon([shapely.Polygon(corners[:4]), shapely.Polygon(corners[4:])])
