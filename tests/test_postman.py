"""Tests of bridgenav.postman: the inspection route (open Chinese postman, Alg. 3)."""

from __future__ import annotations

import heapq
import itertools
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
import typer
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from bridgenav import cli, postman
from bridgenav.cli import app
from bridgenav.errors import InvalidInputError, NoRouteError
from bridgenav.postman import PAPER_MAX_MATCHED, Route, inspection_route
from bridgenav.structure_graph import Edge, StructureGraph, Vertex

# --------------------------------------------------------------------------------------------
# Helpers: graph builders and an independent exhaustive verifier.


def make_graph(n: int, edges: list[tuple[int, int, float]]) -> StructureGraph:
    """Vertices 0..n-1 on a line; edge k = (u, v, length)."""
    return StructureGraph(
        tuple(Vertex(i, float(i), 0.0, "centre") for i in range(n)),
        tuple(Edge(k, u, v, float(w)) for k, (u, v, w) in enumerate(edges)),
    )


def random_graph(
    rng: np.random.Generator, *, max_vertices: int = 7, max_edges: int = 8
) -> StructureGraph:
    """A connected random multigraph with parallel edges, self-loops, zero lengths and
    sometimes an isolated vertex; integer lengths so optima compare exactly."""
    n = int(rng.integers(2, max_vertices + 1))
    order = rng.permutation(n)
    edges: list[tuple[int, int, float]] = []
    for i in range(1, n):  # a random spanning tree keeps it connected
        edges.append((int(order[i]), int(order[rng.integers(0, i)]), 0.0))
    n_extra = int(rng.integers(0, max_edges - len(edges) + 1))
    for _ in range(n_extra):
        kind = rng.random()
        if kind < 0.1:
            u = int(rng.integers(0, n))
            edges.append((u, u, 0.0))  # self-loop
        elif kind < 0.3 and edges:
            u, v, _ = edges[int(rng.integers(0, len(edges)))]
            edges.append((u, v, 0.0))  # parallel edge
        else:
            edges.append((int(rng.integers(0, n)), int(rng.integers(0, n)), 0.0))
    lengths = rng.integers(0, 10, size=len(edges)).astype(float)
    lengths[rng.random(len(edges)) < 0.1] = 0.0
    weighted = [(u, v, float(w)) for (u, v, _), w in zip(edges, lengths, strict=True)]
    n_total = n + int(rng.random() < 0.2)  # an isolated vertex, to be ignored
    return make_graph(n_total, weighted)


def random_eulerian_graph(rng: np.random.Generator) -> StructureGraph:
    """Up to 8 edges forming closed walks through vertex 0: connected, every degree even."""
    n = int(rng.integers(2, 6))
    edges: list[tuple[int, int, float]] = []
    while len(edges) < 3 or (len(edges) < 6 and rng.random() < 0.5):
        stops = [0, *(int(v) for v in rng.integers(0, n, size=int(rng.integers(1, 3)))), 0]
        edges += [(a, b, float(rng.integers(0, 10))) for a, b in itertools.pairwise(stops)]
    return make_graph(n, edges)


def brute_force(
    graph: StructureGraph, start: int, end: int, required: set[int] | None = None
) -> float:
    """Shortest walk start -> end covering the required edges, by Dijkstra over
    (vertex, set of required edges already covered) states. Independent of T-joins."""
    req = [e.id for e in graph.edges] if required is None else sorted(required)
    bit = {eid: 1 << i for i, eid in enumerate(req)}
    full = (1 << len(req)) - 1
    adj: dict[int, list[tuple[int, float, int]]] = {}
    for e in graph.edges:
        b = bit.get(e.id, 0)
        adj.setdefault(e.u, []).append((e.v, e.length_m, b))
        if e.u != e.v:
            adj.setdefault(e.v, []).append((e.u, e.length_m, b))
    best: dict[tuple[int, int], float] = {(start, 0): 0.0}
    heap = [(0.0, start, 0)]
    while heap:
        d, v, mask = heapq.heappop(heap)
        if v == end and mask == full:
            return d
        if d > best[(v, mask)]:
            continue
        for w, length, b in adj.get(v, ()):
            state = (w, mask | b)
            nd = d + length
            if nd < best.get(state, math.inf):
                best[state] = nd
                heapq.heappush(heap, (nd, w, mask | b))
    return math.inf


def assert_valid_walk(
    route: Route, graph: StructureGraph, start: int, end: int, required: set[int] | None = None
) -> None:
    """The route starts at start, ends at end, follows the named edges, covers the required
    edges, and its length is the sum of the walked edges."""
    by_id = {e.id: e for e in graph.edges}
    assert route.walk[0] == start
    assert route.walk[-1] == end
    assert len(route.walk) == len(route.edge_walk) + 1
    for a, b, eid in zip(route.walk, route.walk[1:], route.edge_walk, strict=False):
        e = by_id[eid]
        assert {a, b} == {e.u, e.v}
    need = set(by_id) if required is None else set(required)
    assert need <= set(route.edge_walk)
    assert route.length_m == pytest.approx(sum(by_id[e].length_m for e in route.edge_walk))
    req_len = sum(by_id[e].length_m for e in need)
    assert route.deadhead_m == pytest.approx(route.length_m - req_len, abs=1e-9)


def degrees(graph: StructureGraph) -> dict[int, int]:
    deg = {v.id: 0 for v in graph.vertices}
    for e in graph.edges:
        deg[e.u] += 1
        deg[e.v] += 1
    return deg


def endpoint_cases(graph: StructureGraph, rng: np.random.Generator) -> list[tuple[str, int, int]]:
    """One (case, start, end) per endpoint case the graph admits."""
    deg = degrees(graph)
    live = [v for v, d in deg.items() if d > 0]
    odd = [v for v in live if deg[v] % 2]
    even = [v for v in live if deg[v] % 2 == 0]
    out: list[tuple[str, int, int]] = []

    def pick(pool: list[int]) -> int:
        return int(pool[int(rng.integers(0, len(pool)))])

    out.append(("closed", (v := pick(live)), v))
    if not odd:
        if len(live) >= 2:
            s, t = rng.choice(live, size=2, replace=False)
            out.append(("eulerian", int(s), int(t)))
        return out
    s, t = rng.choice(odd, size=2, replace=False)
    out.append(("both-odd", int(s), int(t)))
    if even:
        out.append(("one-odd", pick(odd), pick(even)))
        out.append(("one-odd", pick(even), pick(odd)))
    if len(even) >= 2:
        s, t = rng.choice(even, size=2, replace=False)
        out.append(("neither-odd", int(s), int(t)))
    return out


COUNTER = make_graph(5, [(0, 2, 4), (0, 3, 5), (1, 2, 2), (2, 4, 4)])


# --------------------------------------------------------------------------------------------


class TestExactAgainstBruteForce:
    def test_optimal_on_random_small_graphs(self) -> None:
        rng = np.random.default_rng(20240611)
        seen: dict[str, int] = {}
        for _ in range(520):  # graphs; each checked for every endpoint case it admits
            g = random_eulerian_graph(rng) if rng.random() < 0.3 else random_graph(rng)
            for case, s, t in endpoint_cases(g, rng):
                route = inspection_route(g, s, t)
                assert_valid_walk(route, g, s, t)
                assert route.method == "exact"
                assert route.length_m == brute_force(g, s, t), (g.to_dict(), s, t)
                seen[case] = seen.get(case, 0) + 1
        assert set(seen) == {"closed", "eulerian", "both-odd", "one-odd", "neither-odd"}
        assert min(seen.values()) >= 100, seen

    @pytest.mark.parametrize("seed", range(4))
    def test_required_one_piece_is_exact(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        checked = 0
        while checked < 60:
            g = random_graph(rng, max_edges=8)
            ids = [e.id for e in g.edges]
            required = {e for e in ids if rng.random() < 0.5} or {ids[0]}
            live = [v for v, d in degrees(g).items() if d > 0]
            s, t = (int(x) for x in rng.choice(live, size=2))
            route = inspection_route(g, s, t, required=required)
            if route.method != "exact":
                continue
            assert route.n_pieces == 1
            assert_valid_walk(route, g, s, t, required)
            assert route.length_m == brute_force(g, s, t, required), (g.to_dict(), s, t)
            checked += 1

    @pytest.mark.parametrize("seed", range(3))
    def test_required_pieces_heuristic_is_bounded(self, seed: int) -> None:
        rng = np.random.default_rng(100 + seed)
        checked = 0
        while checked < 40:
            g = random_graph(rng, max_edges=8)
            ids = [e.id for e in g.edges]
            required = {e for e in ids if rng.random() < 0.4}
            if not required:
                continue
            live = [v for v, d in degrees(g).items() if d > 0]
            s, t = (int(x) for x in rng.choice(live, size=2))
            route = inspection_route(g, s, t, required=required)
            if route.method != "heuristic-mst":
                continue
            assert route.n_pieces >= 2
            assert_valid_walk(route, g, s, t, required)
            optimum = brute_force(g, s, t, required)
            assert route.lower_bound_m is not None
            assert route.lower_bound_m <= optimum + 1e-9 <= route.length_m + 2e-9
            checked += 1

    def test_endpoints_off_the_required_piece(self) -> None:
        # A square 1-2-3-4 to inspect; start 0 and end 5 hang off it. A plain T-join would
        # pair 0 with 5 directly (length 1) and never reach the square.
        g = make_graph(
            6,
            [(1, 2, 1), (2, 3, 1), (3, 4, 1), (4, 1, 1), (0, 5, 1), (0, 1, 3), (5, 3, 3)],
        )
        required = {0, 1, 2, 3}
        route = inspection_route(g, 0, 5, required=required)
        assert_valid_walk(route, g, 0, 5, required)
        assert route.method == "exact"
        assert route.length_m == brute_force(g, 0, 5, required) == 11.0
        closed = inspection_route(g, 0, 0, required=required)
        assert_valid_walk(closed, g, 0, 0, required)
        assert closed.length_m == brute_force(g, 0, 0, required) == 10.0


class TestPaperRule:
    def test_counter_example_from_paper_notes(self) -> None:
        exact = inspection_route(COUNTER, 1, 0)
        paper = inspection_route(COUNTER, 1, 0, method="paper")
        assert exact.deadhead_m == 9.0
        assert paper.deadhead_m == 17.0
        assert paper.method == "paper" and paper.backend == "exhaustive"
        assert_valid_walk(paper, COUNTER, 1, 0)

    def test_never_shorter_than_exact_and_sometimes_longer(self) -> None:
        rng = np.random.default_rng(7)
        longer = 0
        for _ in range(200):
            g = random_graph(rng)
            for _case, s, t in endpoint_cases(g, rng):
                exact = inspection_route(g, s, t)
                paper = inspection_route(g, s, t, method="paper")
                assert_valid_walk(paper, g, s, t)
                assert exact.length_m <= paper.length_m
                longer += paper.length_m > exact.length_m
        assert longer > 0

    def test_optimal_when_both_endpoints_odd(self) -> None:
        rng = np.random.default_rng(11)
        for _ in range(100):
            g = random_graph(rng)
            for case, s, t in endpoint_cases(g, rng):
                if case == "both-odd":
                    assert inspection_route(g, s, t, method="paper").length_m == brute_force(
                        g, s, t
                    )

    def test_exhaustive_matching_equals_blossom(self) -> None:
        # A chord with six pendant bar ends: 12 odd vertices left to enumerate (10 395 pairings).
        edges = [(i, i + 1, 1 + (i % 3)) for i in range(11)]
        edges += [(i, 11 + i, 2 + (i % 2)) for i in range(1, 7)]
        g = make_graph(18, edges)
        paper = inspection_route(g, 0, 11, method="paper")  # both endpoints odd: optimal
        exact = inspection_route(g, 0, 11, backend="networkx")
        assert paper.n_terminals == 12
        assert paper.length_m == exact.length_m

    def test_too_many_odd_vertices(self) -> None:
        star = make_graph(2 * PAPER_MAX_MATCHED, [(0, i, 1) for i in range(1, 22)])  # 22 odd
        with pytest.raises(InvalidInputError, match="enumerates all pairings"):
            inspection_route(star, 1, 2, method="paper")


class TestCases:
    def test_eulerian_closed(self) -> None:
        g = make_graph(3, [(0, 1, 1), (1, 2, 2), (2, 0, 3)])
        route = inspection_route(g, 1, 1)
        assert route.length_m == 6.0 and route.deadhead_m == 0.0 and route.backend == "none"
        assert_valid_walk(route, g, 1, 1)

    def test_eulerian_open_adds_shortest_path(self) -> None:
        g = make_graph(3, [(0, 1, 1), (1, 2, 2), (2, 0, 3)])
        route = inspection_route(g, 0, 2)
        assert route.deadhead_m == 3.0  # 0-1-2 (3) ties 0-2 (3)
        assert_valid_walk(route, g, 0, 2)

    def test_parallel_edges_stay_distinct(self) -> None:
        g = make_graph(2, [(0, 1, 5), (0, 1, 2), (0, 1, 7)])
        route = inspection_route(g, 0, 1)
        assert sorted(route.edge_walk) == [0, 1, 2]
        closed = inspection_route(g, 0, 0)
        # Three parallel edges: the return uses the shortest one again.
        assert sorted(closed.edge_walk) == [0, 1, 1, 2]
        assert closed.length_m == 16.0

    def test_self_loops_and_zero_lengths(self) -> None:
        g = make_graph(3, [(0, 0, 2), (0, 1, 0), (1, 2, 4), (2, 2, 0)])
        route = inspection_route(g, 0, 2)
        assert_valid_walk(route, g, 0, 2)
        assert route.length_m == 6.0
        back = inspection_route(g, 2, 2)
        assert back.length_m == brute_force(g, 2, 2) == 10.0

    def test_isolated_vertices_are_ignored(self) -> None:
        g = make_graph(4, [(0, 1, 1), (1, 2, 1)])  # vertex 3 has no edge
        route = inspection_route(g, 0, 2)
        assert route.walk == (0, 1, 2) and route.deadhead_m == 0.0

    def test_isolated_start_equal_end_without_edges(self) -> None:
        g = make_graph(2, [])
        route = inspection_route(g, 1, 1)
        assert route.walk == (1,) and route.edge_walk == () and route.length_m == 0.0

    def test_empty_required_is_shortest_path(self) -> None:
        g = make_graph(3, [(0, 1, 1), (1, 2, 1), (0, 2, 5)])
        route = inspection_route(g, 0, 2, required=set())
        assert route.walk == (0, 1, 2) and route.deadhead_m == 2.0

    def test_to_dict_is_json(self) -> None:
        d = inspection_route(COUNTER, 1, 0).to_dict()
        assert {"walk", "edge_walk", "length", "deadhead", "method"} <= set(d)
        assert json.loads(json.dumps(d)) == d
        assert d["walk"][0] == 1 and d["length"] == 24.0

    def test_vertex_ids_need_not_be_contiguous(self) -> None:
        g = StructureGraph(
            (Vertex(10, 0, 0, "end"), Vertex(-3, 1, 0, "end"), Vertex(99, 2, 0, "end")),
            (Edge(7, 10, -3, 1.0), Edge(42, -3, 99, 1.0), Edge(5, 99, 10, 1.5)),
        )
        route = inspection_route(g, 10, 99)
        assert_valid_walk(route, g, 10, 99)


class TestBackends:
    @pytest.mark.parametrize("seed", range(12))
    def test_pymatching_equals_networkx(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        n = int(rng.integers(10, 80))
        m = int(rng.integers(n, 3 * n))
        edges = [(i, int(rng.integers(0, i)), 0.0) for i in range(1, n)]
        edges += [(int(rng.integers(0, n)), int(rng.integers(0, n)), 0.0) for _ in range(m - n)]
        lengths = np.round(rng.uniform(0, 3, size=len(edges)), 3)  # whole millimetres
        g = make_graph(n, [(u, v, w) for (u, v, _), w in zip(edges, lengths, strict=True)])
        s, t = (int(x) for x in rng.integers(0, n, size=2))
        ids = [e.id for e in g.edges]
        for required in (None, {e for e in ids if rng.random() < 0.6}):
            a = inspection_route(g, s, t, required=required, backend="networkx")
            b = inspection_route(g, s, t, required=required, backend="pymatching")
            assert a.method == b.method
            assert a.length_m == pytest.approx(b.length_m, rel=1e-12, abs=1e-9)
            assert b.backend in ("pymatching", "none") and b.quantum_m in (1e-4, None)
            assert_valid_walk(b, g, s, t, required)

    def test_auto_picks_pymatching_when_large(self) -> None:
        n = 40
        edges = [(i * n + j, i * n + j + 1, 1.0) for i in range(n) for j in range(n - 1)]
        edges += [(i * n + j, (i + 1) * n + j, 1.0) for i in range(n - 1) for j in range(n)]
        g = make_graph(n * n, edges)
        route = inspection_route(g, 0, n * n - 1)
        assert route.backend == "pymatching"
        assert route.length_m == inspection_route(g, 0, n * n - 1, backend="networkx").length_m
        assert inspection_route(COUNTER, 1, 0).backend == "networkx"

    def test_join_cleanup_drops_repeats_and_terminal_free_cycles(self) -> None:
        # Terminals 0 and 1; edge 0 chosen twice (cancels), a zero-length triangle 2-3-4
        # holds no terminal: only the 0-1 edge may stay, or R + X could come apart.
        inst = postman._Instance(
            n_nodes=5,
            a=np.array([0, 2, 3, 2, 0]),
            b=np.array([1, 3, 4, 4, 2]),
            w=np.array([1.0, 0.0, 0.0, 0.0, 1.0]),
            rep=np.array([10, 11, 12, 13, 14]),
            terminals=np.array([0, 1]),
        )
        assert postman._clean_join(inst, np.array([0, 4, 4, 1, 2, 3])) == [10]

    def test_long_edges_use_a_coarser_quantum(self) -> None:
        g = make_graph(3, [(0, 1, 5000.0), (1, 2, 3000.0), (0, 2, 2500.0)])
        route = inspection_route(g, 0, 0, backend="pymatching")
        assert route.length_m == 10500.0 and route.backend == "none"
        route = inspection_route(g, 0, 1, backend="pymatching")
        assert route.quantum_m is not None and route.quantum_m > 1e-4
        assert route.length_m == inspection_route(g, 0, 1, backend="networkx").length_m


# --------------------------------------------------------------------------------------------
# Property tests.

lengths = st.one_of(st.just(0.0), st.integers(0, 9).map(float), st.floats(0, 10, width=32))


@st.composite
def graphs_and_endpoints(draw: st.DrawFn) -> tuple[StructureGraph, int, int, set[int] | None]:
    n = draw(st.integers(1, 7))
    raw = draw(
        st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1), lengths), max_size=10)
    )
    parent = list(range(n))

    def find(x: int) -> int:
        while parent[x] != x:
            x = parent[x]
        return x

    for u, v, _ in raw:
        parent[find(u)] = find(v)
    for v in range(1, n):  # join the components so a route exists
        if find(v) != find(0):
            raw.append((v, 0, draw(lengths)))
            parent[find(v)] = find(0)
    g = make_graph(n, raw)
    if raw:
        live = sorted({x for u, v, _ in raw for x in (u, v)})
        s, t = draw(st.sampled_from(live)), draw(st.sampled_from(live))
    else:
        s = t = 0
    required = None
    if raw and draw(st.booleans()):
        required = set(draw(st.sets(st.sampled_from(range(len(raw))), min_size=1)))
    return g, s, t, required


class TestProperties:
    @settings(
        max_examples=250, deadline=None, derandomize=True,
        suppress_health_check=[HealthCheck.too_slow],
    )
    @given(graphs_and_endpoints())
    def test_route_is_a_valid_covering_walk(self, case) -> None:
        g, s, t, required = case
        route = inspection_route(g, s, t, required=required)
        assert_valid_walk(route, g, s, t, required)
        if route.lower_bound_m is not None:
            assert route.lower_bound_m <= route.length_m + 1e-9

    @settings(
        max_examples=150, deadline=None, derandomize=True,
        suppress_health_check=[HealthCheck.too_slow],
    )
    @given(graphs_and_endpoints())
    def test_exact_never_longer_than_paper(self, case) -> None:
        g, s, t, _ = case
        exact = inspection_route(g, s, t)
        paper = inspection_route(g, s, t, method="paper")
        assert_valid_walk(paper, g, s, t)
        assert exact.length_m <= paper.length_m + 1e-9

    @settings(
        max_examples=100, deadline=None, derandomize=True,
        suppress_health_check=[HealthCheck.too_slow],
    )
    @given(graphs_and_endpoints())
    def test_backends_agree(self, case) -> None:
        g, s, t, required = case
        a = inspection_route(g, s, t, required=required, backend="networkx")
        b = inspection_route(g, s, t, required=required, backend="pymatching")
        # float32 lengths are not multiples of 0.1 mm: allow the quantisation error.
        assert b.length_m == pytest.approx(a.length_m, abs=1e-4 * (len(g.edges) + 1))


# --------------------------------------------------------------------------------------------
# Bad input.


class TestBadInput:
    def test_start_not_in_graph(self) -> None:
        with pytest.raises(InvalidInputError, match="start vertex 9 is not in the graph"):
            inspection_route(COUNTER, 9, 0)

    def test_end_not_in_graph(self) -> None:
        with pytest.raises(InvalidInputError, match="end vertex -1 is not in the graph"):
            inspection_route(COUNTER, 0, -1)

    def test_start_not_an_int(self) -> None:
        with pytest.raises(InvalidInputError, match="start must be an integer"):
            inspection_route(COUNTER, "0", 0)  # type: ignore[arg-type]

    def test_empty_graph(self) -> None:
        with pytest.raises(InvalidInputError, match="empty"):
            inspection_route(StructureGraph((), ()), 0, 0)

    @pytest.mark.parametrize("length", [-1.0, float("nan"), float("inf")])
    def test_bad_lengths_in_a_graph_built_otherwise(self, length: float) -> None:
        fake = SimpleNamespace(
            vertices=(Vertex(0, 0, 0, "end"), Vertex(1, 1, 0, "end")),
            edges=(Edge(0, 0, 1, 1.0), Edge(1, 0, 1, length)),
        )
        with pytest.raises(InvalidInputError, match="edge 1 has length"):
            inspection_route(fake, 0, 1)  # type: ignore[arg-type]

    def test_not_a_graph(self) -> None:
        with pytest.raises(InvalidInputError, match="must be a StructureGraph"):
            inspection_route([1, 2], 0, 1)  # type: ignore[arg-type]

    def test_unknown_method(self) -> None:
        with pytest.raises(InvalidInputError, match="unknown method 'greedy'"):
            inspection_route(COUNTER, 1, 0, method="greedy")  # type: ignore[arg-type]

    def test_unknown_backend(self) -> None:
        with pytest.raises(InvalidInputError, match="unknown backend 'blossom5'"):
            inspection_route(COUNTER, 1, 0, backend="blossom5")  # type: ignore[arg-type]

    def test_required_ids_not_in_graph(self) -> None:
        with pytest.raises(InvalidInputError, match="required edge ids not in the graph: 17"):
            inspection_route(COUNTER, 1, 0, required={0, 17})

    def test_paper_with_required(self) -> None:
        with pytest.raises(InvalidInputError, match="required= needs method='exact'"):
            inspection_route(COUNTER, 1, 0, method="paper", required={0, 1})

    def test_disconnected_graph_names_components(self) -> None:
        g = make_graph(5, [(0, 1, 1), (1, 2, 1), (3, 4, 1)])
        with pytest.raises(NoRouteError, match=r"2 disconnected components.*\{0, 1, 2\}; \{3, 4\}"):
            inspection_route(g, 0, 2)
        with pytest.raises(NoRouteError, match="mobile mode") as info:
            inspection_route(g, 0, 2, method="paper")
        assert info.value.components == (frozenset({0, 1, 2}), frozenset({3, 4}))  # type: ignore[attr-defined]
        # Only the required edges matter: the other component may stay unvisited.
        assert inspection_route(g, 0, 2, required={0, 1}).length_m == 2.0

    def test_big_components_are_counted(self) -> None:
        edges = [(i, i + 1, 1) for i in range(20)] + [(30, 31, 1)]
        with pytest.raises(NoRouteError, match=r"21 vertices incl\. 0, 1, 2"):
            inspection_route(make_graph(32, edges), 0, 20)

    def test_isolated_start(self) -> None:
        g = make_graph(4, [(0, 1, 1), (1, 2, 1)])
        with pytest.raises(NoRouteError, match=r"start vertex 3 \(component \{3\}\) is not conn"):
            inspection_route(g, 3, 0)
        with pytest.raises(NoRouteError, match="end vertex 3"):
            inspection_route(g, 0, 3)

    def test_no_edges_distinct_endpoints(self) -> None:
        with pytest.raises(NoRouteError, match="cannot be reached"):
            inspection_route(make_graph(2, []), 0, 1)


# --------------------------------------------------------------------------------------------
# CLI.


class TestCli:
    runner = CliRunner()

    def invoke(self, args: list[str]):
        # typer runs a lone command without its name; with several it is a group.
        grouped = isinstance(typer.main.get_command(app), typer.core.TyperGroup)
        return self.runner.invoke(app, ["route", *args] if grouped else args)

    def test_perception_json_to_route_json(self, tmp_path) -> None:
        src = tmp_path / "structure.json"
        src.write_text(json.dumps({"graph": COUNTER.to_dict(), "clusters": []}))
        out = tmp_path / "route.json"
        res = self.invoke(
            [str(src), "--start", "1", "--end", "0", "--json", str(out)]
        )
        assert res.exit_code == 0, res.output
        data = json.loads(out.read_text())
        assert data["walk"][0] == 1 and data["walk"][-1] == 0
        assert data["length"] == 24.0 and data["method"] == "exact"

    def test_bare_graph_and_summary(self, tmp_path) -> None:
        src = tmp_path / "graph.json"
        src.write_text(json.dumps(COUNTER.to_dict()))
        res = self.invoke(
            [str(src), "--start", "1", "--end", "0", "--method", "paper"]
        )
        assert res.exit_code == 0, res.output
        assert "paper" in res.stdout and "32" in res.stdout  # 15 m of bars + 17 m deadhead

    def test_as_a_subcommand(self, tmp_path) -> None:
        # Beside other commands (as in the full CLI), `route` is reached by its name.
        group = typer.Typer()
        group.command()(cli.route)
        group.command("other")(lambda: None)
        src = tmp_path / "graph.json"
        src.write_text(json.dumps(COUNTER.to_dict()))
        res = self.runner.invoke(group, ["route", str(src), "--start", "1", "--end", "0"])
        assert res.exit_code == 0, res.output
        assert res.stdout.startswith("exact route 1 -> 0: 6 edges, 24.000 m")

    def test_invalid_input_exits_1(self, tmp_path) -> None:
        src = tmp_path / "graph.json"
        src.write_text(json.dumps(COUNTER.to_dict()))
        res = self.invoke([str(src), "--start", "7", "--end", "0"])
        assert res.exit_code == 1
        src.write_text("{not json")
        res = self.invoke([str(src), "--start", "1", "--end", "0"])
        assert res.exit_code == 1

    def test_infeasible_exits_3(self, tmp_path) -> None:
        src = tmp_path / "graph.json"
        src.write_text(json.dumps(make_graph(4, [(0, 1, 1), (2, 3, 1)]).to_dict()))
        res = self.invoke([str(src), "--start", "0", "--end", "1"])
        assert res.exit_code == 3
