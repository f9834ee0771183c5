"""The demo's report: figures measured from what the observer saw, the ground truth, a figure.

All times are arrival times at the demo's observer (one client of the door, one clock), so
a stage's latency is the time between its input and its output reaching the observer (a few
ms below zero when a small output overtakes a large input on its way there):

- ``goal_to_cloud_s``: the goal (which asks for a frame) to the cloud (ray-casting);
- ``perception_s``: the cloud to the structure (transfer + :func:`perceive`);
- ``route_s``, ``path_s``, ``trajectory_s``: structure to route, route to path, path to
  trajectory;
- ``first_cmd_vel_s``: the trajectory to the first velocity command;
- ``cloud_to_first_cmd_vel_s``: the whole chain from the cloud to the first command.

Off-steel poses are counted here, independently of the simulator: every received
``sim/truth_pose`` (50 Hz, the simulator's true pose) is checked against the true steel with
PIBC (margin 0), with the feet the simulated robot was configured with (its settings' ``robot``
group; the report lists them under ``robot``). Coverage is reported twice: the mission's
(over the perceived bars, from ``mission/status``) and the ground truth's (over the true
members, from the true poses). ``localisation`` compares each ``state/pose`` (the
localizer's, in ``map``) with the true pose of the same instant (the same stamp).

The mission's times (``mission.time_s``, ``execution_s``) are differences of message stamps,
so on a simulated clock (``bridgenav demo --clock-scale``) they are simulated seconds; the
latencies stay wall time at the observer. ``mission.lower_bound_s`` is the time to drive
every true bar once at the speed limit (:func:`bridgenav.sim.mission.lower_bound_s`) and
``mission.ratio`` the mission time over it (for a finished mission only).
``coverage.unreachable`` lists the perceived bars the mission could not reach, with the
reason.

In bridge mode there is no perception: ``perception_s`` and ``perception_compute_s`` are
None, the route latency and the route drawn are the first goal's, over the mission's first
bridge graph (``mission/bridge``), and the structure drawn is its last. ``mission.frames``
counts the frames the goals were planned in, ``mission.goals`` the goals (re-plans too).
"""

from __future__ import annotations

import os
import platform
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import shapely

from bridgenav.coverage import inspected_segments, segments_from_graph
from bridgenav.msgs import MissionState
from bridgenav.pibc import poses_safe
from bridgenav.robot import RobotModel
from bridgenav.rrt import path_length_m
from bridgenav.sim.mission import lower_bound_s
from bridgenav.sim.structures import SteelStructure, make_structure
from bridgenav.steel_map import StateGrid, SteelMap

if TYPE_CHECKING:
    from bridgenav.services.observer import Observer

__all__ = ["build_report", "summary", "write_figure"]

_KEEP_EVERY_M = 0.02
_FEET = ("foot_spacing_m", "foot_length_m", "foot_width_m")


def _first_after(items: list[Any], t: float, pred: Any = None) -> Any:
    return next((r for r in items if r.t_s >= t and (pred is None or pred(r.msg))), None)


def _decimate(poses: np.ndarray, step_m: float, step_rad: float = 0.2) -> np.ndarray:
    """The poses where the travelled length crosses a multiple of ``step_m`` or the turned
    angle one of ``step_rad``, plus the first and last (for the JSON and the figure)."""
    if len(poses) < 3:
        return poses
    d = np.diff(poses, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(d[:, 0], d[:, 1]))]) // step_m
    r = np.concatenate([[0.0], np.cumsum(np.abs(d[:, 2]))]) // step_rad
    keep = np.flatnonzero((np.diff(s, prepend=-1) != 0) | (np.diff(r, prepend=-1) != 0))
    return poses[np.union1d(keep, [len(poses) - 1])]


def build_report(obs: Observer, *, shape: str, seed: int, door: str, t0_s: float,
                 timed_out: bool, dead: list[str], robot: RobotModel,
                 truth: SteelStructure | None = None) -> dict[str, Any]:
    """The demo report (a JSON-ready dict) from what ``obs`` recorded; ``robot`` is the
    simulated robot's model (its feet judge the off-steel poses); ``truth`` the simulated
    structure (default ``make_structure(shape, seed=seed)``; a layout's for ``--layout``)."""
    statuses = obs.received("mission/status")
    final = next((r for r in statuses if r.msg.state in (MissionState.DONE,
                                                          MissionState.FAILED)), None)
    last = final or (statuses[-1] if statuses else None)
    goals = obs.received("mission/goal")
    goal = goals[0] if goals else None
    t_goal = goal.t_s if goal is not None else t0_s
    gid = goal.msg.goal_id if goal is not None else None
    cloud_t = next((t for t in obs.arrival_times("sensor/cloud") if t >= t_goal), None)
    goal_ns = goal.msg.header.stamp_ns if goal is not None else 0
    perceived = _first_after(obs.received("perception/structure"), t_goal,
                             lambda m: m.header.stamp_ns >= goal_ns)
    # bridge mode has no perception: its first frame's structure is the mission's bridge graph
    bridges = obs.received("mission/bridge")
    structure = perceived or (bridges[0] if bridges else None)
    drawn = bridges[-1] if bridges else structure
    route = _first_after(obs.received("plan/route"), t_goal, lambda m: m.plan_id == gid)
    path = _first_after(obs.received("plan/path"), t_goal, lambda m: m.plan_id == gid)
    traj = _first_after(obs.received("control/trajectory"), t_goal, lambda m: m.plan_id == gid)
    cmd_t = next((t for t in obs.arrival_times("control/cmd_vel")
                  if traj is not None and t >= traj.t_s), None)
    done = _first_after(obs.received("control/progress"), t_goal,
                        lambda m: m.plan_id == gid and m.state != "tracking")

    def gap(a: float | None, b: float | None) -> float | None:
        return None if a is None or b is None else round(b - a, 4)

    def t_of(r: Any) -> float | None:
        return None if r is None else r.t_s

    def stamped(a: Any, b: Any) -> float | None:
        """Seconds between two messages' stamps (the stack's clock)."""
        if a is None or b is None:
            return None
        return round((b.msg.header.stamp_ns - a.msg.header.stamp_ns) / 1e9, 4)

    poses_rx = obs.received("sim/truth_pose")
    t_end = final.t_s if final is not None else np.inf
    executed = np.array([[r.msg.x_m, r.msg.y_m, r.msg.yaw_rad] for r in poses_rx
                         if t_goal <= r.t_s <= t_end]).reshape(-1, 3)
    truth = make_structure(shape, seed=seed) if truth is None else truth
    off = int((~poses_safe(truth.steel, executed, robot)).sum()) if len(executed) else 0
    truth_bars = _truth_coverage(truth, executed)
    mission_bars = ([{"bar_id": b.bar_id, "inspected": b.inspected,
                      "fraction": round(b.fraction, 4)} for b in last.msg.coverage]
                    if last is not None else [])
    state = last.msg.state.value if last is not None else "no status"
    all_mission = bool(mission_bars) and all(b["inspected"] for b in mission_bars)
    all_truth = bool(truth_bars) and all(b["inspected"] for b in truth_bars)
    success = (state == "done" and all_mission and all_truth and off == 0 and not timed_out
               and not dead)
    events = obs.error_events()
    mission_s = stamped(goal, final)
    bound_s = round(lower_bound_s(truth, robot), 3)
    unreachable = ([{"bar_id": b.bar_id, "reason": b.unreachable} for b in last.msg.coverage
                    if b.unreachable] if last is not None else [])
    report: dict[str, Any] = {
        "success": success,
        "shape": shape,
        "seed": seed,
        "door": door,
        "mission": {
            "state": state,
            "message": last.msg.message if last is not None else "",
            "goal_id": gid,
            "time_s": mission_s,
            "lower_bound_s": bound_s,
            "ratio": (round(mission_s / bound_s, 3) if state == "done" and mission_s is not None
                      and bound_s > 0 else None),
            "frames": len({g.msg.frame_index for g in goals}),
            "goals": len(goals),
            "timed_out": timed_out,
            "processes_died": dead,
        },
        "coverage": {
            "perceived_bars_inspected": sum(b["inspected"] for b in mission_bars),
            "perceived_bars_total": len(mission_bars),
            "perceived": mission_bars,
            "truth_bars_inspected": sum(b["inspected"] for b in truth_bars),
            "truth_bars_total": len(truth_bars),
            "truth": truth_bars,
            "unreachable": unreachable,
        },
        "off_steel_poses": off,
        "poses_checked": len(executed),
        "robot": {f: getattr(robot, f) for f in _FEET},
        "localisation": _localisation_error(obs.received("state/pose"), poses_rx),
        "route": None if route is None else {
            "length_m": round(route.msg.length_m, 4), "deadhead_m": round(route.msg.deadhead_m, 4),
            "edges": len(route.msg.edge_walk), "method": route.msg.method,
        },
        "path": None if path is None else {
            "length_m": round(path.msg.length_m, 4), "poses": len(path.msg.poses),
        },
        "trajectory_duration_s": None if traj is None else round(traj.msg.duration_s, 3),
        "executed_length_m": round(path_length_m(executed), 4) if len(executed) > 1 else 0.0,
        "execution_s": stamped(traj, done),
        "tracking": None if done is None else {
            "state": done.msg.state, "max_error_m": round(done.msg.max_error_m, 4),
            "final_error_m": round(done.msg.final_error_m, 4),
        },
        "latency_s": {
            "goal_to_cloud_s": gap(t_goal, cloud_t),
            "perception_s": gap(cloud_t, t_of(perceived)),
            "perception_compute_s": None if perceived is None
            else round(perceived.msg.diagnostics.duration_s, 4),
            "route_s": gap(t_of(structure), t_of(route)),
            "path_s": gap(t_of(route), t_of(path)),
            "trajectory_s": gap(t_of(path), t_of(traj)),
            "first_cmd_vel_s": gap(t_of(traj), cmd_t),
            "cloud_to_first_cmd_vel_s": gap(cloud_t, cmd_t),
        },
        "error_events": [{"service": e.service, "error_type": e.error_type,
                          "message": e.message[:300]} for e in events[:20]],
        "environment": _environment(),
        "geometry": {
            "truth_steel": [np.asarray(m.polygon.exterior.coords).round(4).tolist()
                            for m in (*truth.members, *truth.junctions)],
            "perceived": [] if drawn is None else [
                {"id": c.id, "kind": c.kind, "polygon": np.asarray(c.polygon).round(4).tolist()}
                for c in drawn.msg.clusters],
            "route_xy": [] if route is None or structure is None else _route_xy(
                structure.msg, route.msg.walk),
            "path": [] if path is None else _decimate(np.asarray(path.msg.poses),
                                                      _KEEP_EVERY_M).round(4).tolist(),
            "executed": _decimate(executed, _KEEP_EVERY_M).round(4).tolist(),
            "map_steel": _map_rings(obs.received("map/steel")),
        },
    }
    return report


def _map_rings(maps: list[Any]) -> list[list[list[float]]]:
    """The final steel map's outline (every ring, holes too, simplified to 5 mm), for the
    figure; empty when no map was seen."""
    if not maps:
        return []
    m = maps[-1].msg
    grid = StateGrid(m.states(), (m.origin_x_m, m.origin_y_m), m.resolution_m)
    steel = shapely.simplify(SteelMap.from_states(grid).steel_geometry(), 0.005)
    return [np.asarray(ring.coords).round(4).tolist()
            for poly in shapely.get_parts(steel) if isinstance(poly, shapely.Polygon)
            for ring in (poly.exterior, *poly.interiors)]


def _route_xy(structure: Any, walk: tuple[int, ...]) -> list[list[float]]:
    xy = {v.id: [round(v.x_m, 4), round(v.y_m, 4)] for v in structure.vertices}
    return [xy[v] for v in walk if v in xy]


def _localisation_error(estimated: list[Any], true: list[Any]) -> dict[str, Any]:
    """Position and yaw error of the localised poses against the true pose of each stamp."""
    truth = {r.msg.header.stamp_ns: r.msg for r in true}
    pairs = [(r.msg, truth[r.msg.header.stamp_ns]) for r in estimated
             if r.msg.header.stamp_ns in truth]
    if not pairs:
        return {"poses_compared": 0}
    e = np.array([[a.x_m - b.x_m, a.y_m - b.y_m, a.yaw_rad - b.yaw_rad] for a, b in pairs])
    pos = np.hypot(e[:, 0], e[:, 1])
    yaw = np.abs((e[:, 2] + np.pi) % (2 * np.pi) - np.pi)
    return {"poses_compared": len(pairs), "max_position_error_m": round(float(pos.max()), 4),
            "median_position_error_m": round(float(np.median(pos)), 4),
            "max_yaw_error_deg": round(float(np.degrees(yaw.max())), 3)}


def _truth_coverage(truth: Any, poses: np.ndarray) -> list[dict[str, Any]]:
    """Per true member (one graph edge each): inspected by the executed poses?"""
    if len(poses) == 0:
        return [{"bar_id": e.id, "inspected": False, "fraction": 0.0} for e in truth.graph.edges]
    cov = inspected_segments(segments_from_graph(truth.graph), poses[:, :2])
    return [{"bar_id": int(i), "inspected": bool(ok), "fraction": round(float(f), 4)}
            for i, ok, f in zip(cov.edge_ids, cov.inspected, cov.covered_fraction,
                                strict=True)]


def _environment() -> dict[str, Any]:
    versions = {}
    for dist in ("eclipse-zenoh", "numpy", "shapely", "ruckig", "scikit-learn", "networkx"):
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[dist] = None
    return {"cpu_count": os.cpu_count(), "python": platform.python_version(),
            "versions": versions}


def summary(report: dict[str, Any]) -> str:
    """A few lines for the terminal."""
    c = report["coverage"]
    lat = report["latency_s"]
    r, p = report["route"] or {}, report["path"] or {}

    def f(v: Any, unit: str = "s") -> str:
        return "-" if v is None else f"{v:.3f} {unit}"

    m = report["mission"]
    ratio = "" if m["ratio"] is None else f", {m['ratio']:.2f}x"
    lines = [
        f"mission {m['state']} in {f(m['time_s'])} ({m['frames']} frames; lower bound "
        f"{f(m['lower_bound_s'])}{ratio}): {m['message']}",
        f"coverage: perceived bars {c['perceived_bars_inspected']}/{c['perceived_bars_total']}, "
        f"true bars {c['truth_bars_inspected']}/{c['truth_bars_total']}; off-steel poses "
        f"{report['off_steel_poses']} of {report['poses_checked']}",
        f"route {f(r.get('length_m'), 'm')}, path {f(p.get('length_m'), 'm')}, executed "
        f"{f(report['executed_length_m'], 'm')}, trajectory {f(report['trajectory_duration_s'])}",
        "latency: " + ", ".join(f"{k.removesuffix('_s')} {f(v)}" for k, v in lat.items()),
    ]
    lines += [f"unreachable: bar {u['bar_id']}: {u['reason']}" for u in c["unreachable"]]
    return "\n".join([*lines, "result: " + ("SUCCESS" if report["success"] else "FAILURE")])


def write_figure(report: dict[str, Any], path: Path) -> None:
    """Draw the executed path over the structure (matplotlib, Agg) to ``path``: the true
    steel, the final map's steel outline, the last structure (bridge graph) perceived, the
    first goal's route and path, the executed poses."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon as Patch

    g = report["geometry"]
    fig = Figure(figsize=(8.0, 7.5), layout="constrained")
    ax = fig.subplots()
    for ring in g["truth_steel"]:
        ax.add_patch(Patch(ring, closed=True, facecolor="0.85", edgecolor="0.6", lw=0.8))
    for i, ring in enumerate(g["map_steel"]):
        ax.add_patch(Patch(ring, closed=True, fill=False, edgecolor="tab:cyan", lw=0.8,
                           label="final map's steel" if i == 0 else None))
    for i, c in enumerate(g["perceived"]):
        ax.add_patch(Patch(c["polygon"], closed=True, fill=False,
                           edgecolor="tab:blue" if c["kind"] == "bar" else "tab:purple",
                           lw=1.0, ls="--", label="perceived clusters" if i == 0 else None))
    if g["route_xy"]:
        rx = np.asarray(g["route_xy"])
        ax.plot(rx[:, 0], rx[:, 1], ":", color="tab:orange", lw=1.5, marker=".",
                label="route (graph walk)")
    if g["path"]:
        pp = np.asarray(g["path"])
        ax.plot(pp[:, 0], pp[:, 1], "-", color="tab:green", lw=5.0, alpha=0.35,
                solid_capstyle="round", label="planned path")
    if g["executed"]:
        ex = np.asarray(g["executed"])
        ax.plot(ex[:, 0], ex[:, 1], "-", color="k", lw=1.2, label="executed")
        robot = RobotModel(**report["robot"])
        for pose, colour in ((ex[0], "tab:green"), (ex[-1], "tab:red")):  # start, end feet
            for foot in robot.footprint(pose).geoms:
                ax.add_patch(Patch(np.asarray(foot.exterior.coords), closed=True,
                                   facecolor=colour, alpha=0.5, edgecolor=colour))
    c = report["coverage"]
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set(xlabel="x [m] (map)", ylabel="y [m] (map)",
           title=f"{report['shape']} (seed {report['seed']}): {report['mission']['state']}, "
                 f"bars {c['truth_bars_inspected']}/{c['truth_bars_total']} inspected, "
                 f"off-steel poses {report['off_steel_poses']}")
    ax.legend(loc="best", fontsize=8)
    fig.savefig(path, dpi=130)
