"""Rigid transforms in 3-D and planar poses, the frames glue of the stack.

Frames (DESIGN.md): ``camera`` (sensor), ``base_link`` (robot: x forward, y left, z up, origin at
the midpoint between the foot centres on the steel surface) and ``map``. A :class:`Transform`
``T_a_b`` maps points expressed in frame ``b`` into frame ``a``: ``p_a = T_a_b.apply(p_b)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bridgenav.errors import InvalidInputError

__all__ = ["Transform", "rotation_from_rpy", "wrap_angle"]


def wrap_angle(angle_rad: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles to [-pi, pi). Vectorised; O(N).

    >>> float(wrap_angle(3 * np.pi / 2))
    -1.5707963267948966
    """
    a = np.asarray(angle_rad, dtype=np.float64)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def rotation_from_rpy(roll_rad: float, pitch_rad: float, yaw_rad: float) -> NDArray[np.float64]:
    """Rotation matrix R = Rz(yaw) @ Ry(pitch) @ Rx(roll) (fixed-axis x-y-z, as in ROS/URDF)."""
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    return rz @ ry @ rx


@dataclass(frozen=True, slots=True)
class Transform:
    """A rigid transform: ``p_out = rotation @ p_in + translation`` (metres).

    Attributes
    ----------
    rotation : (3, 3) float64, orthonormal with determinant +1.
    translation : (3,) float64, metres.
    """

    rotation: NDArray[np.float64]
    translation: NDArray[np.float64]

    def __post_init__(self) -> None:
        r = np.array(self.rotation, dtype=np.float64)
        t = np.array(self.translation, dtype=np.float64).reshape(-1)
        if r.shape != (3, 3) or t.shape != (3,):
            raise InvalidInputError(
                f"Transform needs a (3, 3) rotation and a (3,) translation, got {r.shape} "
                f"and {t.shape}"
            )
        if not (np.isfinite(r).all() and np.isfinite(t).all()):
            raise InvalidInputError("Transform holds NaN or Inf")
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise InvalidInputError("Transform rotation is not a proper rotation matrix")
        r.flags.writeable = False
        t.flags.writeable = False
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation", t)

    @classmethod
    def identity(cls) -> Transform:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_xyz_rpy(
        cls, xyz_m: ArrayLike, rpy_rad: ArrayLike = (0.0, 0.0, 0.0)
    ) -> Transform:
        """Build from a translation (m) and roll, pitch, yaw (rad), URDF convention."""
        roll, pitch, yaw = (float(v) for v in np.asarray(rpy_rad, dtype=np.float64).reshape(3))
        return cls(rotation_from_rpy(roll, pitch, yaw), np.asarray(xyz_m, dtype=np.float64))

    @classmethod
    def from_pose2d(cls, x_m: float, y_m: float, yaw_rad: float, z_m: float = 0.0) -> Transform:
        """The transform ``map <- base_link`` of a planar robot pose (x, y, yaw)."""
        return cls(rotation_from_rpy(0.0, 0.0, yaw_rad), np.array([x_m, y_m, z_m]))

    def apply(self, points: ArrayLike) -> NDArray[np.floating]:
        """Transform (N, 3) points (or one (3,) point); float32 in gives float32 out. O(N).

        >>> t = Transform.from_xyz_rpy([1.0, 0.0, 0.0])
        >>> t.apply([[0.0, 0.0, 0.0]]).tolist()
        [[1.0, 0.0, 0.0]]
        """
        p = np.asarray(points)
        if p.shape[-1:] != (3,):
            raise InvalidInputError(f"points must have shape (N, 3), got {p.shape}")
        out = p @ self.rotation.T.astype(p.dtype if p.dtype == np.float32 else np.float64)
        return out + self.translation.astype(out.dtype)

    def inverse(self) -> Transform:
        return Transform(self.rotation.T, -self.rotation.T @ self.translation)

    def __matmul__(self, other: Transform) -> Transform:
        """Compose: ``(T_a_b @ T_b_c)`` maps frame c into frame a."""
        return Transform(
            self.rotation @ other.rotation, self.rotation @ other.translation + self.translation
        )
