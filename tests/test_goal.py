"""Goal resolution (bridgenav.goal): endpoints, required edges, and the one call that
resolves a goal for both the route planner service and ``bridgenav plan``."""

from __future__ import annotations

import numpy as np
import pytest
from test_progress import _star  # the T used by both modules

from bridgenav.errors import InvalidInputError, NoRouteError
from bridgenav.goal import RouteGoal, required_edges, resolve_goal, route_endpoints
from bridgenav.sim.structures import make_structure
from bridgenav.structure_graph import StructureGraph, Vertex


class TestRouteEndpoints:
    def test_nearest_start_and_farthest_end(self) -> None:
        # vertex 9 has no edge, so it is never chosen although the pose is next to it
        assert route_endpoints(_star(), (1.9, 0.1)) == (1, 3)
        assert route_endpoints(_star(), (8.0, 8.0, 1.0)) == (1, 3)

    def test_farthest_from_a_vertex_is_along_the_structure(self) -> None:
        # from end 3: end 1 is 5 m away, end 2 only 4 m
        assert route_endpoints(_star(), 3) == (3, 1)

    def test_explicit_end_and_start_policy(self) -> None:
        assert route_endpoints(_star(), 2, 1) == (2, 1)
        assert route_endpoints(_star(), 2, (-2.5, 0.2)) == (2, 3)
        assert route_endpoints(_star(), (0.1, 0.9), "start") == (2, 2)

    def test_on_a_simulated_structure_the_ends_are_the_two_far_arms(self) -> None:
        s = make_structure("L")
        start, end = route_endpoints(s.graph, s.view_pose)
        kinds = {v.id: v.kind for v in s.graph.vertices}
        assert kinds[start] in ("end", "junction") and kinds[end] == "end" and start != end

    def test_errors(self) -> None:
        with pytest.raises(InvalidInputError, match="vertex 42 is not in the graph"):
            route_endpoints(_star(), 42)
        with pytest.raises(InvalidInputError, match="end policy 'middle'"):
            route_endpoints(_star(), 0, "middle")  # type: ignore[arg-type]
        with pytest.raises(InvalidInputError, match="finite"):
            route_endpoints(_star(), (np.nan, 0.0))
        empty = StructureGraph((Vertex(0, 0.0, 0.0, "end"),), ())
        with pytest.raises(InvalidInputError, match="no edges"):
            route_endpoints(empty, 0)


class TestRequiredEdges:
    def test_inspected_bars_are_dropped(self) -> None:
        assert required_edges(_star()) == (0, 1, 2)
        assert required_edges(_star(), inspected_bars=[11]) == (0, 2)
        assert required_edges(_star(), inspected_bars=[10], required=[0, 1]) == (1,)

    def test_errors(self) -> None:
        with pytest.raises(InvalidInputError, match=r"required edges \[7\]"):
            required_edges(_star(), required=[0, 7])
        with pytest.raises(NoRouteError, match="already inspected"):
            required_edges(_star(), inspected_bars=[10, 11, 12])


class TestResolveGoal:
    def test_every_edge_is_none_and_a_subset_is_listed(self) -> None:
        assert resolve_goal(_star(), (1.9, 0.1)) == RouteGoal(1, 3, None)
        assert resolve_goal(_star(), 2, "start", inspected_bars=[11]) == RouteGoal(2, 2, (0, 2))

    def test_errors_are_those_of_the_parts(self) -> None:
        with pytest.raises(InvalidInputError, match="vertex 42"):
            resolve_goal(_star(), 42)
        with pytest.raises(NoRouteError, match="already inspected"):
            resolve_goal(_star(), 0, inspected_bars=[10, 11, 12])
