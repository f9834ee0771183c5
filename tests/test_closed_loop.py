"""Closed loop in simulation along a full inspection route on each of the paper's shapes.

Ground-truth structure (``make_structure``) -> exact route (``inspection_route``, start = the
vertex nearest the view pose, end = the vertex farthest from it) -> path (margin 1 cm) ->
trajectory (90 % of the limits) -> Kanayama tracker at 50 Hz -> simulated unicycle at 200 Hz
with 3 % wheel slip and velocity noise. Checked against the *true* steel (no margin): both
feet on steel at every 50 Hz sample, tracking error under 3 cm, the goal reached, every bar
inspected.
"""

from __future__ import annotations

import numpy as np
import pytest

from bridgenav.control import TrackingController
from bridgenav.coverage import inspected_segments, segments_from_graph
from bridgenav.pibc import motion_safe, poses_safe, prepare_steel
from bridgenav.postman import inspection_route
from bridgenav.robot import RobotModel
from bridgenav.rrt import PlannerOptions, plan_path
from bridgenav.sim.robot import SimRobot
from bridgenav.sim.structures import PAPER_SHAPES, make_structure
from bridgenav.trajectory import time_parameterize

ROBOT = RobotModel()
DT_S = 0.02


def route_waypoints(structure) -> np.ndarray:
    g = structure.graph
    xy = g.xy
    ids = [v.id for v in g.vertices]
    i0 = int(np.argmin(np.hypot(*(xy - structure.view_pose[:2]).T)))
    i1 = int(np.argmax(np.hypot(*(xy - xy[i0]).T)))
    walk = inspection_route(g, ids[i0], ids[i1]).walk
    return np.array([[g.vertex(v).x_m, g.vertex(v).y_m] for v in walk])


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("shape", PAPER_SHAPES)
def test_closed_loop_route(shape: str, seed: int) -> None:
    structure = make_structure(shape, seed=seed)
    path = plan_path(structure.steel, route_waypoints(structure), structure.view_pose,
                     seed=seed, options=PlannerOptions(margin_m=0.01, time_budget_s=20.0))
    truth = prepare_steel(structure.steel)
    assert motion_safe(truth, path.poses)
    traj = time_parameterize(path, ROBOT, limit_fraction=0.9)
    bot = SimRobot(structure.view_pose, slip_v=0.97, slip_omega=0.97, noise_v_mps=0.005,
                   noise_omega_radps=0.01, seed=seed)
    ctl = TrackingController(ROBOT, rate_hz=1.0 / DT_S)
    n = int(np.ceil((traj.duration_s + 1.0) / DT_S))
    poses = np.empty((n + 1, 3))
    poses[0] = bot.pose
    errors = np.empty(n)
    for k in range(n):
        v, w = ctl.command(traj.at_time(k * DT_S), poses[k])
        poses[k + 1] = bot.step(v, w, DT_S)
        ref = traj.at_time((k + 1) * DT_S)
        errors[k] = np.hypot(ref.x_m - poses[k + 1, 0], ref.y_m - poses[k + 1, 1])

    assert poses_safe(truth, poses, ROBOT).all(), "a foot left the steel"
    assert errors.max() < 0.03
    assert np.hypot(*(poses[-1, :2] - path.poses[-1, :2])) < 0.02, "goal not reached"
    coverage = inspected_segments(segments_from_graph(structure.graph), poses[:, :2])
    assert coverage.all_inspected, coverage.covered_fraction
