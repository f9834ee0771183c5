"""Single-frame planning: a perceived structure and the robot's pose -> route, path, trajectory.

This is the library half of ``bridgenav plan``: the same chain the distributed stack runs
across the route planner, the path planner and the motion controller, as one pure call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bridgenav.errors import InvalidInputError
from bridgenav.goal import resolve_goal
from bridgenav.pipeline import Structure
from bridgenav.postman import Route, inspection_route
from bridgenav.robot import RobotModel
from bridgenav.rrt import Path, PlannerOptions, plan_path
from bridgenav.trajectory import TRACKING_LIMIT_FRACTION, Trajectory, time_parameterize
from bridgenav.transform import wrap_angle

__all__ = ["FramePlan", "plan_frame", "route_waypoints"]


@dataclass(frozen=True, slots=True)
class FramePlan:
    """Route, footprint-safe path and trajectory for one frame (``map`` frame, SI units).

    Attributes
    ----------
    structure : the perceived structure the plan is made on.
    start_pose : (3,) robot pose the path starts from, ``[x_m, y_m, yaw_rad]``.
    route : shortest walk over every bar from the start vertex to the end vertex.
    path : rotate-translate poses, every one safe under PIBC.
    trajectory : the jerk-limited time parameterisation of ``path``, with the share of the
        limits the motion controller uses (:data:`~bridgenav.trajectory.TRACKING_LIMIT_FRACTION`).
    """

    structure: Structure
    start_pose: np.ndarray
    route: Route
    path: Path
    trajectory: Trajectory

    def __post_init__(self) -> None:
        pose = np.array(self.start_pose, dtype=np.float64)
        pose.flags.writeable = False
        object.__setattr__(self, "start_pose", pose)

    def to_dict(self, *, rate_hz: float = 50.0) -> dict[str, Any]:
        """The plan JSON: the perception JSON, ``route``, ``path`` ([[x, y, yaw], ...]) and
        ``trajectory`` ([[t, x, y, yaw, v, omega], ...] sampled at ``rate_hz``)."""
        out = self.structure.to_dict()
        out["start_pose"] = self.start_pose.tolist()
        out["route"] = self.route.to_dict()
        out["path"] = np.round(self.path.poses, 6).tolist()
        out["path_length"] = self.path.length_m
        out["trajectory"] = np.round(self.trajectory.sample(rate_hz), 6).tolist()
        out["duration"] = self.trajectory.duration_s
        return out


def plan_frame(
    structure: Structure,
    start_pose: ArrayLike,
    *,
    start: int | None = None,
    end: int | None = None,
    robot: RobotModel | None = None,
    options: PlannerOptions | None = None,
    seed: int = 0,
) -> FramePlan:
    """Plan the inspection of one perceived frame from the robot's pose.

    Parameters
    ----------
    structure : Structure
        Output of :func:`bridgenav.pipeline.perceive`, in ``map``.
    start_pose : (3,) array_like
        Robot pose ``[x_m, y_m, yaw_rad]`` in ``map``; it must be safe on the steel.
    start, end : int, optional
        Route vertex ids. Default start: the vertex nearest the robot; default end: the
        vertex farthest from the start along the structure (where a next frame begins).
    robot : RobotModel, optional
        Feet and limits; DESIGN.md defaults.
    options : PlannerOptions, optional
        The path planner's margin and search (default :class:`~bridgenav.rrt.PlannerOptions`,
        as the ``path_planner`` service uses).
    seed : int
        Seed of the path planner's search.

    Returns
    -------
    FramePlan

    Raises
    ------
    InvalidInputError
        A malformed pose, unknown vertex ids.
    NoRouteError, NoPathError, TurnImpossibleError
        No walk over every bar, or a leg with no footprint-safe motion (named in the error).

    Notes
    -----
    Route O(E log V + |T|^3) or sparse blossom (:func:`~bridgenav.postman.inspection_route`);
    path: straight rotate-translate moves, RRT-Connect only where they fail
    (:func:`~bridgenav.rrt.plan_path`); trajectory: one ruckig profile per segment.
    """
    pose = np.asarray(start_pose, dtype=np.float64).reshape(-1)
    if pose.shape != (3,) or not np.isfinite(pose).all():
        raise InvalidInputError(f"start_pose must be a finite (x, y, yaw), got {start_pose!r}")
    robot = robot or RobotModel()
    goal = resolve_goal(
        structure.graph,
        pose if start is None else int(start),
        "farthest" if end is None else int(end),
    )
    route = inspection_route(structure.graph, goal.start, goal.end, required=goal.required)
    waypoints = route_waypoints([(structure.graph.vertex(v).x_m, structure.graph.vertex(v).y_m)
                                 for v in route.walk])
    path = plan_path(structure.steel, waypoints, pose, robot=robot, seed=seed, options=options)
    trajectory = time_parameterize(path, robot, limit_fraction=TRACKING_LIMIT_FRACTION)
    return FramePlan(structure, pose, route, path, trajectory)


def route_waypoints(
    walk_xy: ArrayLike,
    *,
    max_turn_rad: float = math.radians(20.0),
    max_offset_m: float = 0.04,
) -> NDArray[np.float64]:
    """The planner's waypoints for a route walk: its vertex positions, without the vertices
    the walk passes nearly straight through.

    The path planner stops at every waypoint and turns in place towards the next one. A
    border midpoint or a bar centre that the walk only passes through is not a place to stop:
    at an acute junction (a K) there may be no safe turn in place on it at all, while driving
    straight over it is safe. Such a vertex is dropped when the walk turns there by less than
    ``max_turn_rad`` and it lies within ``max_offset_m`` of the straight move that replaces
    it. A corner (an L's corner vertex turns by 90 degrees), a reversal (a free bar end, or
    coming back along the same bar), the first and the last vertex are always kept.

    Parameters
    ----------
    walk_xy : (K, 2) array_like, K >= 1
        The route walk's vertex positions in order (``map``, metres).
    max_turn_rad : float
        Largest direction change, in [0, pi), at a vertex that is dropped.
    max_offset_m : float
        Largest distance from a dropped vertex to the straight move between the kept
        waypoints around it; keep it well under the inspection tolerance (0.1 m).

    Returns
    -------
    (M, 2) float64 array, read-only
        The kept positions, in walk order (a subsequence of ``walk_xy``, with consecutive
        repeats of one position collapsed), M >= 1.

    Raises
    ------
    InvalidInputError
        ``walk_xy`` is not a finite (K, 2) array with K >= 1, or a parameter is out of range.

    Notes
    -----
    One greedy pass: a vertex is dropped when its own turn is small and every vertex dropped
    since the last kept one, itself included, lies within ``max_offset_m`` of the segment
    from the last kept waypoint to the vertex after it (so small turns cannot add up to a cut
    corner). O(K^2) point-segment distances in the worst case, O(K) on bridge routes (the
    dropped runs are a few vertices long).

    Examples
    --------
    A straight pass through a border midpoint is dropped, an L corner and a free end are kept:

    >>> walk = [[0.0, 0.0], [0.5, 0.01], [1.0, 0.0], [1.0, 1.0], [1.0, 1.5], [1.0, 1.0]]
    >>> route_waypoints(walk).tolist()
    [[0.0, 0.0], [1.0, 0.0], [1.0, 1.5], [1.0, 1.0]]
    """
    try:
        pts = np.asarray(walk_xy, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InvalidInputError(f"walk_xy must be a numeric (K, 2) array: {err}") from err
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 1 or not np.isfinite(pts).all():
        raise InvalidInputError(
            f"walk_xy must be a finite (K, 2) array with K >= 1, got shape {pts.shape}"
        )
    if not (math.isfinite(max_turn_rad) and 0.0 <= max_turn_rad < math.pi):
        raise InvalidInputError(f"max_turn_rad = {max_turn_rad!r}; expected a value in [0, pi)")
    if not (math.isfinite(max_offset_m) and max_offset_m >= 0.0):
        raise InvalidInputError(f"max_offset_m = {max_offset_m!r}; expected a finite value >= 0")
    # a zero-length step has no direction: collapse repeats before judging turns
    step = np.hypot(*np.diff(pts, axis=0).T)
    pts = pts[np.concatenate([[True], step > 1e-9])]
    seg = np.diff(pts, axis=0)
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    turn = np.abs(wrap_angle(np.diff(heading)))
    keep = [0]
    for i in range(1, len(pts) - 1):
        if turn[i - 1] < max_turn_rad and _offset_m(pts[keep[-1]], pts[i + 1],
                                                     pts[keep[-1] + 1 : i + 1]) <= max_offset_m:
            continue
        keep.append(i)
    if len(pts) > 1:
        keep.append(len(pts) - 1)
    out = pts[keep]
    out.flags.writeable = False
    return out


def _offset_m(a: NDArray[np.float64], b: NDArray[np.float64], pts: NDArray[np.float64]) -> float:
    """Largest distance from ``pts`` (n, 2) to the segment ``a``-``b``."""
    ab = b - a
    t = np.clip((pts - a) @ ab / max(float(ab @ ab), 1e-18), 0.0, 1.0)
    return float(np.hypot(*(pts - a - t[:, None] * ab).T).max())
