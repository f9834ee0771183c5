"""Single-frame planning: a perceived structure and the robot's pose -> route, path, trajectory.

This is the library half of ``bridgenav plan``: the same chain the distributed stack runs
across the route planner, the path planner and the motion controller, as one pure call.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from bridgenav.errors import InvalidInputError
from bridgenav.mission import route_endpoints
from bridgenav.pipeline import Structure
from bridgenav.postman import Route, inspection_route
from bridgenav.robot import RobotModel
from bridgenav.rrt import Path, plan_path
from bridgenav.trajectory import Trajectory, time_parameterize

__all__ = ["FramePlan", "plan_frame"]


@dataclass(frozen=True, slots=True)
class FramePlan:
    """Route, footprint-safe path and trajectory for one frame (``map`` frame, SI units).

    Attributes
    ----------
    structure : the perceived structure the plan is made on.
    start_pose : (3,) robot pose the path starts from, ``[x_m, y_m, yaw_rad]``.
    route : shortest walk over every bar from the start vertex to the end vertex.
    path : rotate-translate poses, every one safe under PIBC.
    trajectory : the jerk-limited time parameterisation of ``path``.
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
    margin_m: float = 0.01,
    seed: int = 0,
    time_budget_s: float = 5.0,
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
    margin_m : float
        Distance every foot corner keeps from the steel's edge (m).
    seed, time_budget_s
        Seed and per-leg time budget (s) of the path planner's search.

    Returns
    -------
    FramePlan

    Raises
    ------
    InvalidInputError
        A malformed pose, unknown vertex ids, a negative margin.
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
    if not np.isfinite(margin_m) or margin_m < 0:
        raise InvalidInputError(f"margin_m must be >= 0, got {margin_m!r}")
    robot = robot or RobotModel()
    s, t = route_endpoints(
        structure.graph,
        pose if start is None else int(start),
        "farthest" if end is None else int(end),
    )
    route = inspection_route(structure.graph, s, t)
    waypoints = np.array([(structure.graph.vertex(v).x_m, structure.graph.vertex(v).y_m)
                          for v in route.walk])
    path = plan_path(structure.steel, waypoints, pose, robot=robot, seed=seed,
                     time_budget_s=time_budget_s, margin_m=margin_m)
    trajectory = time_parameterize(path, robot)
    return FramePlan(structure, pose, route, path, trajectory)
