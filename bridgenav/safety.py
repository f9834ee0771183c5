"""The safety rules at the two ends of motion: the driver's gate and the controller's plan check.

The driver's gate is the last line of defence, in the robot's driver (``sim_robot`` here);
it trusts nothing a sender wrote. Its contract, which a real driver must keep too:

1. **Limits.** A command is clamped to the robot's speed limits, ``|v| <= max_speed_mps``
   and ``|omega| <= max_yaw_rate_radps`` (:func:`admit_command`; the result says that it
   was clamped, so the driver reports it). A command with a NaN or infinite velocity is
   refused (:class:`CommandRefusedError`).
2. **Expiry counted from receipt.** A command is applied at most until
   ``received + min(expires - stamp, lifetime_s)`` on the driver's own clock, and never after
   its own ``expires_ns``: a sender's far-future expiry buys it ``lifetime_s`` (0.25 s by
   default, a little more than the controller's 0.2 s), not 2**62 ns. A command already
   expired on receipt is refused.
3. **The next step stays on the steel.** Before each kinematics step the driver asks
   :func:`step_keeps_feet_on` whether the step, from the robot's pose with the admitted
   velocities over the step's duration, keeps every foot corner that is on its own map's
   steel on that steel; if not it does not take the step (it stands still) and reports it.
   The rule is corner by corner, so a robot already partly off its map (an incomplete map)
   may still move corners back onto it but never moves one off. Without a map the step is
   not checked.

The controller's check (:func:`check_path`) decides whether a path may be executed at all:
cheap bounds first (the number of poses, finite values, each segment's length, the total
length, each yaw and the total turning, and the duration the limits imply), so a 1e15 m
segment or a 1e9 rad yaw is refused in microseconds, before any trajectory is computed;
then PIBC along the path densified to 1 cm and 2 degrees on the robot's own steel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from bridgenav.errors import InvalidInputError
from bridgenav.pibc import SteelRegion, densify_poses, prepare_steel
from bridgenav.robot import RobotModel, as_poses

__all__ = [
    "DEFAULT_LIFETIME_S",
    "DEFAULT_TRAJECTORY_BUDGET_S",
    "AdmittedCommand",
    "CommandRefusedError",
    "PathBounds",
    "PathCheck",
    "UnsafePathError",
    "admit_command",
    "check_path",
    "step_keeps_feet_on",
]

#: Default command lifetime at the driver, counted from receipt [s].
DEFAULT_LIFETIME_S = 0.25
#: Default time budget of a trajectory computation in the controller [s].
DEFAULT_TRAJECTORY_BUDGET_S = 2.0


class CommandRefusedError(InvalidInputError):
    """The driver's gate refused a velocity command (non-finite, expired on receipt)."""


class UnsafePathError(InvalidInputError):
    """A path the controller must not execute: out of bounds or off the robot's steel."""


@dataclass(frozen=True, slots=True)
class AdmittedCommand:
    """A velocity command as the driver may apply it.

    Attributes
    ----------
    v_mps, omega_radps : the velocities, within the robot's limits.
    deadline_ns : the driver-clock time after which it must not be applied.
    clamped : True when the sender's velocities exceeded a limit.
    reason : what was changed (empty when nothing was).
    """

    v_mps: float
    omega_radps: float
    deadline_ns: int
    clamped: bool
    reason: str

    def is_fresh(self, now_ns: int) -> bool:
        """True while the command may still be applied."""
        return now_ns <= self.deadline_ns


def admit_command(
    v_mps: float,
    omega_radps: float,
    *,
    stamp_ns: int,
    expires_ns: int,
    received_ns: int,
    robot: RobotModel,
    lifetime_s: float = DEFAULT_LIFETIME_S,
) -> AdmittedCommand:
    """Apply the gate's limits and expiry rule to one velocity command (rules 1 and 2).

    Parameters
    ----------
    v_mps, omega_radps : the commanded body velocities (``base_link``).
    stamp_ns, expires_ns : the sender's header stamp and expiry (sender's clock).
    received_ns : when the driver received it (driver's clock: the wall clock, or the
        stack's simulated one).
    robot : the limits.
    lifetime_s : the longest a command may be applied, counted from receipt.

    Returns
    -------
    AdmittedCommand

    Raises
    ------
    CommandRefusedError
        A non-finite velocity, an expiry before the stamp, or a command expired on receipt.
    InvalidInputError
        A non-positive ``lifetime_s``.

    Notes
    -----
    O(1). The deadline is ``min(received + min(expires - stamp, lifetime), expires)``: the
    sender's time-to-live counted from receipt (immune to a sender clock ahead of the
    driver's), capped at ``lifetime_s``, and never past the absolute expiry.

    Examples
    --------
    >>> cmd = admit_command(1.5, 0.0, stamp_ns=0, expires_ns=2**62, received_ns=10,
    ...                     robot=RobotModel())
    >>> cmd.v_mps, cmd.deadline_ns, cmd.clamped
    (0.2, 250000010, True)
    """
    if not (math.isfinite(lifetime_s) and lifetime_s > 0):
        raise InvalidInputError(f"lifetime_s = {lifetime_s!r}; expected a finite value > 0")
    if not (math.isfinite(v_mps) and math.isfinite(omega_radps)):
        raise CommandRefusedError(f"non-finite command v={v_mps!r}, omega={omega_radps!r}")
    if expires_ns < stamp_ns:
        raise CommandRefusedError(f"expires_ns {expires_ns} is before the stamp {stamp_ns}")
    if expires_ns < received_ns:
        raise CommandRefusedError(
            f"expired on receipt: expires_ns {expires_ns} < received {received_ns} "
            f"({(received_ns - expires_ns) / 1e6:.1f} ms late)"
        )
    ttl_ns = min(expires_ns - stamp_ns, int(lifetime_s * 1e9))
    deadline = min(received_ns + ttl_ns, expires_ns)
    v = min(max(v_mps, -robot.max_speed_mps), robot.max_speed_mps)
    w = min(max(omega_radps, -robot.max_yaw_rate_radps), robot.max_yaw_rate_radps)
    changes = []
    if v != v_mps:
        changes.append(f"|v| {abs(v_mps):.3g} > {robot.max_speed_mps:g} m/s")
    if w != omega_radps:
        changes.append(f"|omega| {abs(omega_radps):.3g} > {robot.max_yaw_rate_radps:g} rad/s")
    if expires_ns - stamp_ns > int(lifetime_s * 1e9):
        changes.append(f"expiry {(expires_ns - stamp_ns) / 1e9:.3g} s after the stamp "
                       f"capped at {lifetime_s:g} s from receipt")
    return AdmittedCommand(float(v), float(w), int(deadline),
                           clamped=v != v_mps or w != omega_radps, reason="; ".join(changes))


def step_keeps_feet_on(
    steel: SteelRegion | None,
    pose: ArrayLike,
    v_mps: float,
    omega_radps: float,
    dt_s: float,
    robot: RobotModel,
) -> bool:
    """True when the unicycle step from ``pose`` keeps every on-steel foot corner on steel
    (rule 3).

    Parameters
    ----------
    steel : the robot's own map's steel, prepared (:func:`bridgenav.pibc.prepare_steel`), in
        the frame of ``pose``; None when the robot has no map (nothing is checked).
    pose : (3,) ``[x_m, y_m, yaw_rad]``.
    v_mps, omega_radps : the velocities of the step.
    dt_s : its duration (>= 0).
    robot : the feet.

    Returns
    -------
    bool : False when some corner on steel now, or at any 1 cm / 2 degree sample of the
        step, would be off it.

    Raises
    ------
    InvalidInputError
        A bad pose, non-finite velocities or a negative ``dt_s``.

    Notes
    -----
    The step is integrated exactly (an arc), densified, and all 8 corners of every sample
    are looked up at once; a 200 Hz step at full speed is 2 samples, O(1).

    Examples
    --------
    >>> bar = prepare_steel(shapely.box(0.0, -0.25, 2.0, 0.25))
    >>> step_keeps_feet_on(bar, [1.0, 0.0, 0.0], 0.2, 0.0, 0.05, RobotModel())
    True
    >>> step_keeps_feet_on(bar, [1.705, 0.0, 0.0], 0.2, 0.0, 0.05, RobotModel())
    False
    """
    p = as_poses(pose, name="pose")
    if not (math.isfinite(v_mps) and math.isfinite(omega_radps) and math.isfinite(dt_s)
            and dt_s >= 0):
        raise InvalidInputError(f"bad step v={v_mps!r}, omega={omega_radps!r}, dt={dt_s!r}")
    if steel is None or (v_mps == 0.0 and omega_radps == 0.0) or dt_s == 0.0:
        return True
    nxt = _arc(p[0], v_mps, omega_radps, dt_s)
    samples = densify_poses(np.vstack([p, nxt[None]]))
    corners = robot.footprint_corners(samples)  # (K, 8, 2)
    on = steel.points_on_steel(corners.reshape(-1, 2)).reshape(len(samples), 8)
    return bool(np.all(on[1:] | ~on[0]))


def _arc(p: NDArray[np.float64], v: float, w: float, dt: float) -> NDArray[np.float64]:
    x, y, h = p
    if abs(w) < 1e-9:
        return np.array([x + v * dt * math.cos(h), y + v * dt * math.sin(h), h])
    r = v / w
    h1 = h + w * dt
    return np.array([x + r * (math.sin(h1) - math.sin(h)), y - r * (math.cos(h1) - math.cos(h)),
                     h1])


@dataclass(frozen=True, slots=True)
class PathBounds:
    """What a path the controller executes may be, at most.

    Attributes
    ----------
    max_poses : poses in the path (the codec already caps a path at 200 000).
    max_segment_m : the longest single move between two poses.
    max_length_m : the total length.
    max_abs_yaw_rad : every yaw (unwrapped; 100 turns).
    max_turning_rad : the total absolute turning.
    max_duration_s : the duration the robot's limits imply (a lower bound: each move at full
        speed, each turn at full yaw rate), and the computed trajectory's.
    start_tolerance_m : how far the first pose may be from the robot (checked by the caller
        that has a pose, see :func:`check_path`).
    """

    max_poses: int = 20_000
    max_segment_m: float = 50.0
    max_length_m: float = 300.0
    max_abs_yaw_rad: float = 200.0 * math.pi
    max_turning_rad: float = 400.0
    max_duration_s: float = 1800.0
    start_tolerance_m: float = 0.25


@dataclass(frozen=True, slots=True)
class PathCheck:
    """What :func:`check_path` found for a path it accepts.

    Attributes
    ----------
    length_m, turning_rad : the path's total length and absolute turning.
    min_duration_s : the duration implied by the limits (a lower bound).
    n_checked : densified poses checked by PIBC (0 without a map).
    """

    length_m: float
    turning_rad: float
    min_duration_s: float
    n_checked: int


def check_path(
    poses: ArrayLike,
    *,
    robot: RobotModel,
    steel: SteelRegion | shapely.Geometry | None,
    bounds: PathBounds | None = None,
    current_pose: ArrayLike | None = None,
) -> PathCheck:
    """Decide whether the controller may execute a path: bounds, start, then PIBC.

    Parameters
    ----------
    poses : (M, 3) ``[x_m, y_m, yaw_rad]`` in ``map``, yaw unwrapped.
    robot : feet and limits.
    steel : the robot's own steel in ``map`` (prepared or raw); None skips PIBC.
    bounds : the limits of :class:`PathBounds` (defaults).
    current_pose : (3,) the robot's pose; when given the first pose must be within
        ``bounds.start_tolerance_m`` of it.

    Returns
    -------
    PathCheck

    Raises
    ------
    UnsafePathError
        A bound exceeded (named with its value), a start away from the robot, or a
        densified pose with a foot corner off the steel (its index and pose).

    Notes
    -----
    The bounds cost O(M) numpy; they bound the densified count by
    ``max_length_m / 1 cm + max_turning_rad / 2 deg`` (about 41 500), so PIBC is O(that).

    Examples
    --------
    >>> bar = shapely.box(0.0, -0.25, 2.0, 0.25)
    >>> check_path([[0.5, 0.0, 0.0], [1.5, 0.0, 0.0]], robot=RobotModel(), steel=bar).length_m
    1.0
    >>> check_path([[0.5, 0.0, 0.0], [1e15, 0.0, 0.0]], robot=RobotModel(), steel=bar)
    Traceback (most recent call last):
    ...
    bridgenav.safety.UnsafePathError: segment 0 is 1e+15 m long (at most 50 m)
    """
    b = PathBounds() if bounds is None else bounds
    try:
        p = as_poses(poses)
    except InvalidInputError as err:
        raise UnsafePathError(str(err)) from err
    if not 1 <= len(p) <= b.max_poses:
        raise UnsafePathError(f"{len(p)} poses (1 to {b.max_poses})")
    worst_yaw = float(np.abs(p[:, 2]).max())
    if worst_yaw > b.max_abs_yaw_rad:
        raise UnsafePathError(f"a yaw of {worst_yaw:.3g} rad (|yaw| at most "
                              f"{b.max_abs_yaw_rad:.4g} rad)")
    d = np.diff(p, axis=0)
    seg = np.hypot(d[:, 0], d[:, 1])
    if len(seg) and float(seg.max()) > b.max_segment_m:
        i = int(seg.argmax())
        raise UnsafePathError(f"segment {i} is {seg[i]:.3g} m long (at most "
                              f"{b.max_segment_m:g} m)")
    length = float(seg.sum())
    turning = float(np.abs(d[:, 2]).sum())
    if length > b.max_length_m:
        raise UnsafePathError(f"{length:.4g} m long (at most {b.max_length_m:g} m)")
    if turning > b.max_turning_rad:
        raise UnsafePathError(f"{turning:.4g} rad of turning (at most {b.max_turning_rad:g})")
    min_duration = length / robot.max_speed_mps + turning / robot.max_yaw_rate_radps
    if min_duration > b.max_duration_s:
        raise UnsafePathError(f"needs at least {min_duration:.4g} s (at most "
                              f"{b.max_duration_s:g} s)")
    if current_pose is not None:
        here = as_poses(current_pose, name="current_pose")[0]
        off = float(np.hypot(*(p[0, :2] - here[:2])))
        if off > b.start_tolerance_m:
            raise UnsafePathError(
                f"starts {off:.3f} m from the robot at ({here[0]:.3f}, {here[1]:.3f}) "
                f"(at most {b.start_tolerance_m:g} m)"
            )
    n = 0
    if steel is not None:
        region = steel if isinstance(steel, SteelRegion) else prepare_steel(steel)
        dense = densify_poses(p)
        corners = robot.footprint_corners(dense)
        on = region.points_on_steel(corners.reshape(-1, 2)).reshape(len(dense), 8).all(axis=1)
        if not on.all():
            i = int(np.argmin(on))
            x, y, h = dense[i]
            raise UnsafePathError(
                f"{int((~on).sum())} of {len(dense)} densified poses put a foot off the "
                f"robot's steel, the first at ({x:.3f}, {y:.3f}, {h:.3f})"
            )
        n = len(dense)
    return PathCheck(length_m=length, turning_rad=turning, min_duration_s=min_duration,
                     n_checked=n)
