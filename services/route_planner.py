"""The route planner process: a mission goal + its structure -> the inspection route.

Inputs: ``mission/goal`` (every goal counts) and ``perception/structure`` and
``mission/bridge`` (the last few are kept). A goal that names a structure by its stamp
(``structure_stamp_ns``: a whole-bridge mission's bridge graph) is answered on that one; a
goal that asks for a fresh frame (``request_frame``) with the first structure stamped at or
after the goal; otherwise with the newest structure. The route
starts at the vertex nearest the goal's start and ends per the goal's ``end`` (a vertex,
a position, ``"farthest"`` or ``"start"``); edges of bars already inspected are not required:
:func:`bridgenav.goal.resolve_goal`, as in ``bridgenav plan``. The route is
:func:`bridgenav.postman.inspection_route`, published on ``plan/route`` with the goal id as
``plan_id`` and the structure's stamp.

A goal whose structure does not come within ``structure_wait_s``, or that has no route, is
a typed error on ``events/route_planner``.
"""

from __future__ import annotations

import time
from collections import deque

from bridgenav.config import RoutePlannerSettings
from bridgenav.goal import resolve_goal
from bridgenav.msgs import MissionGoalMsg, Pose2DMsg, RouteMsg, StructureMsg, keys
from bridgenav.postman import inspection_route
from bridgenav.services import runner
from bridgenav.services.common import Waiting, drain

__all__ = ["plan_route", "run"]

_POLL_S = 0.02
_KEEP_STRUCTURES = 8


def plan_route(goal: MissionGoalMsg, structure: StructureMsg, *, method: str = "exact"
               ) -> tuple[RouteMsg, float]:
    """The route answering ``goal`` on ``structure`` (header to be set) and the planning
    time in seconds. Raises what :func:`inspection_route` raises."""
    graph = structure.to_graph()
    if goal.structure_stamp_ns is not None and isinstance(goal.start, int) \
            and isinstance(goal.end, int):
        # a whole-bridge goal: vertex ids and exactly the edges to travel (none: only travel);
        # a frame's re-plan also names its structure, but by pose and end policy
        t0 = time.perf_counter()
        route = inspection_route(graph, int(goal.start), int(goal.end),  # type: ignore[arg-type]
                                 method=method, required=goal.required_edges)  # type: ignore[arg-type]
        return route, time.perf_counter() - t0

    def where(x: int | Pose2DMsg | str) -> object:
        return x.as_array() if isinstance(x, Pose2DMsg) else x

    resolved = resolve_goal(graph, where(goal.start), where(goal.end),  # type: ignore[arg-type]
                            inspected_bars=goal.inspected_bars, required=goal.required_edges)
    t0 = time.perf_counter()
    route = inspection_route(graph, resolved.start, resolved.end, method=method,  # type: ignore[arg-type]
                             required=resolved.required)
    return route, time.perf_counter() - t0


def run(settings: RoutePlannerSettings) -> None:
    """Serve until SIGTERM/SIGINT."""
    with runner.service(settings) as svc:
        rid = svc.robot_id
        goals = svc.subscriber(keys.goal(rid), MissionGoalMsg)
        structures = svc.subscriber(keys.structure(rid), StructureMsg)
        bridges = svc.subscriber(keys.bridge(rid), StructureMsg)
        out = svc.publisher(keys.route(rid), RouteMsg)
        structure_key = str(structures.key_expr)
        recent: deque[StructureMsg] = deque(maxlen=_KEEP_STRUCTURES)
        waiting = Waiting[MissionGoalMsg](svc, str(goals.key_expr), settings.structure_wait_s)

        def answer(goal: MissionGoalMsg) -> str | None:
            structure = _structure_for(goal, recent)
            if structure is None:
                return (f"goal {goal.goal_id}: no structure on {structure_key}"
                        + (" stamped at or after the goal (frame requested)"
                           if goal.request_frame else ""))
            route, took_s = plan_route(goal, structure, method=settings.method)
            out.put(RouteMsg(
                header=out.header("map"), plan_id=goal.goal_id, walk=route.walk,
                edge_walk=route.edge_walk, length_m=route.length_m,
                deadhead_m=route.deadhead_m, method=route.method,
                structure_stamp_ns=structure.header.stamp_ns, face_xy=goal.face_xy,
            ))
            svc.log.info("goal %d: route %d -> %d over %d edges, %.2f m (%.2f m deadhead), "
                         "%.1f ms", goal.goal_id, route.start, route.end, len(route.edge_walk),
                         route.length_m, route.deadhead_m, 1e3 * took_s)
            return None

        # a restarted planner takes up the current structure (perception's is latched)
        recent.extend(s for s in [svc.fetch(structure_key, StructureMsg)] if s is not None)
        svc.ready()
        for _ in svc.every(_POLL_S):
            recent.extend(drain(svc, structures, StructureMsg))
            recent.extend(drain(svc, bridges, StructureMsg))
            waiting.add(drain(svc, goals, MissionGoalMsg))
            waiting.serve(answer)


def _structure_for(goal: MissionGoalMsg, recent: deque[StructureMsg]) -> StructureMsg | None:
    if goal.structure_stamp_ns is not None:  # a bridge graph, named by its stamp
        return next((s for s in recent if s.header.stamp_ns == goal.structure_stamp_ns), None)
    if goal.request_frame:
        fresh = [s for s in recent if s.header.stamp_ns >= goal.header.stamp_ns]
        return fresh[0] if fresh else None
    return recent[-1] if recent else None
