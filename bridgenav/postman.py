"""The inspection route: the open Chinese postman with fixed start and end (Bui & La, Alg. 3).

The robot must travel every bar (edge) of the structure graph at least once, starting where it
stands (``start``) and ending where the next frame begins (``end``), by the shortest walk. The
walk's edge multiset is the required edges plus a set ``X`` of repeated / travel edges whose odd
vertices are ``T = odd(R) Δ {start, end}``; the shortest such ``X`` is a minimum T-join, which
is a minimum-weight perfect matching on ``T`` over shortest-path distances (Edmonds & Johnson
1973). An Euler trail from ``start`` over ``R + X`` (Hierholzer) is the route.

:func:`inspection_route` is the one public entry point. ``method="paper"`` reproduces the
paper's rule (greedy pairing of the endpoints with their nearest odd vertex, then an
exhaustive matching of the rest) as a measurable baseline.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import networkx as nx
import numpy as np
import pymatching
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components, dijkstra

from bridgenav.errors import InvalidInputError, NoRouteError
from bridgenav.structure_graph import StructureGraph

__all__ = [
    "BACKENDS",
    "METHODS",
    "PAPER_MAX_MATCHED",
    "QUANTUM_M",
    "Route",
    "inspection_route",
]

Method = Literal["exact", "paper"]
Backend = Literal["auto", "networkx", "pymatching"]

METHODS: tuple[str, ...] = ("exact", "paper")
BACKENDS: tuple[str, ...] = ("auto", "networkx", "pymatching")

#: Length quantum of the pymatching backend (0.1 mm); coarser only for edges over 1.6 km.
QUANTUM_M: float = 1e-4
#: The paper's matcher enumerates all (k-1)!! pairings: 18 vertices is ~3.4e7 of them.
PAPER_MAX_MATCHED: int = 18

# pymatching keeps integral weights exactly (normalising constant 1) up to 2**24 - 1.
_PYMATCHING_MAX_WEIGHT = 2**24 - 1
# networkx's O(|T|^3) blossom is quicker than building a pymatching graph only when tiny.
_AUTO_NX_MAX_TERMINALS = 16
_AUTO_NX_MAX_EDGES = 1_000
# Components are listed by id in error messages up to this size, by count beyond it.
_NAME_MAX_VERTICES = 12


@dataclass(frozen=True, slots=True)
class Route:
    """A walk from ``start`` to ``end`` that travels every required edge.

    Attributes
    ----------
    walk : tuple of int
        Vertex ids; ``walk[0] == start``, ``walk[-1] == end``, ``len(walk) == len(edge_walk)+1``.
    edge_walk : tuple of int
        Edge ids; edge ``edge_walk[i]`` joins ``walk[i]`` and ``walk[i + 1]`` (parallel edges
        stay distinct).
    length_m : float
        Total length travelled (sum of the true lengths of ``edge_walk``), metres.
    deadhead_m : float
        Length travelled beyond one pass over each required edge (repeats and travel edges).
    method : str
        ``"exact"`` (optimal), ``"paper"`` (Algorithm 3's rule) or ``"heuristic-mst"``
        (required edges in several pieces: not guaranteed optimal).
    backend : str
        Matcher used: ``"networkx"``, ``"pymatching"``, ``"exhaustive"`` (the paper's
        enumeration) or ``"none"`` (nothing to match).
    start, end : int
        The endpoint vertex ids.
    required_m : float
        Length of the required edges, each counted once.
    n_odd : int
        Odd-degree vertices of the required (multi)graph, before ``Δ {start, end}``.
    n_terminals : int
        Vertices the matcher paired (``|T|`` for exact; the rest set for the paper's rule).
    n_pieces : int
        Connected pieces of the required edges (1 unless ``method == "heuristic-mst"``).
    lower_bound_m : float or None
        A proven lower bound on the optimum (equal to ``length_m`` for exact, up to the
        quantum); ``None`` for the paper's rule.
    quantum_m : float or None
        Length quantum of the pymatching backend (the result is optimal for lengths rounded to
        it); ``None`` for float backends.
    """

    walk: tuple[int, ...]
    edge_walk: tuple[int, ...]
    length_m: float
    deadhead_m: float
    method: str
    backend: str
    start: int
    end: int
    required_m: float
    n_odd: int
    n_terminals: int
    n_pieces: int
    lower_bound_m: float | None
    quantum_m: float | None

    def to_dict(self) -> dict[str, Any]:
        """The JSON form: ``walk``, ``edge_walk``, ``length``, ``deadhead``, ``method`` and the
        diagnostics (metres for lengths)."""
        return {
            "walk": list(self.walk),
            "edge_walk": list(self.edge_walk),
            "length": self.length_m,
            "deadhead": self.deadhead_m,
            "method": self.method,
            "backend": self.backend,
            "start": self.start,
            "end": self.end,
            "required": self.required_m,
            "n_odd": self.n_odd,
            "n_terminals": self.n_terminals,
            "n_pieces": self.n_pieces,
            "lower_bound": self.lower_bound_m,
            "quantum": self.quantum_m,
        }


# --------------------------------------------------------------------------------------------
# Internal graph form: vertex indices 0..n-1, edge positions 0..m-1, numpy arrays.


@dataclass(frozen=True, slots=True)
class _Arrays:
    vid: NDArray[np.int64]  # (n,) vertex id of each index
    index: dict[int, int]  # vertex id -> index
    eid: NDArray[np.int64]  # (m,) edge id of each position
    eu: NDArray[np.int64]  # (m,) endpoint indices
    ev: NDArray[np.int64]
    elen: NDArray[np.float64]  # (m,) lengths, metres


@dataclass(frozen=True, slots=True)
class _Simple:
    """The simple travel graph: one edge per vertex pair (the shortest parallel), no loops."""

    n: int
    a: NDArray[np.int64]  # (k,) endpoint indices, a < b
    b: NDArray[np.int64]
    w: NDArray[np.float64]  # (k,) length
    rep: NDArray[np.int64]  # (k,) edge position realising it
    csr: sp.csr_matrix


@dataclass(frozen=True, slots=True)
class _Instance:
    """A T-join problem: nodes 0..n_nodes-1, edges (a, b, w), each mapped to an edge position."""

    n_nodes: int
    a: NDArray[np.int64]
    b: NDArray[np.int64]
    w: NDArray[np.float64]
    rep: NDArray[np.int64]
    terminals: NDArray[np.int64]


def _arrays(graph: StructureGraph) -> _Arrays:
    try:
        vertices = tuple(graph.vertices)
        edges = tuple(graph.edges)
        vid = np.array([int(v.id) for v in vertices], dtype=np.int64)
        eid = np.array([int(e.id) for e in edges], dtype=np.int64)
        eu_id = [int(e.u) for e in edges]
        ev_id = [int(e.v) for e in edges]
        elen = np.array([float(e.length_m) for e in edges], dtype=np.float64)
    except (AttributeError, TypeError, ValueError) as err:
        raise InvalidInputError(
            f"graph must be a StructureGraph (vertices with id, edges with id, u, v, length_m); "
            f"got {type(graph).__name__}: {err}"
        ) from err
    if vid.size == 0:
        raise InvalidInputError("the graph is empty: it has no vertices")
    index = {int(v): i for i, v in enumerate(vid)}
    if len(index) != vid.size:
        raise InvalidInputError("the graph has duplicate vertex ids")
    if np.unique(eid).size != eid.size:
        raise InvalidInputError("the graph has duplicate edge ids")
    bad = np.flatnonzero(~np.isfinite(elen) | (elen < 0))
    if bad.size:
        k = int(bad[0])
        raise InvalidInputError(
            f"edge {int(eid[k])} has length {elen[k]!r}; expected a finite length >= 0"
        )
    try:
        eu = np.array([index[u] for u in eu_id], dtype=np.int64)
        ev = np.array([index[v] for v in ev_id], dtype=np.int64)
    except KeyError as err:
        raise InvalidInputError(f"an edge refers to unknown vertex {err.args[0]}") from None
    return _Arrays(vid, index, eid, eu, ev, elen)


def _simple(g: _Arrays) -> _Simple:
    n = g.vid.size
    keep = np.flatnonzero(g.eu != g.ev)
    a = np.minimum(g.eu[keep], g.ev[keep])
    b = np.maximum(g.eu[keep], g.ev[keep])
    key = a * n + b
    # Shortest parallel edge first per pair; ties go to the earlier edge (stable sort).
    order = np.lexsort((g.elen[keep], key))
    first = np.ones(order.size, dtype=bool)
    first[1:] = key[order][1:] != key[order][:-1]
    pick = keep[order[first]]
    sa = np.minimum(g.eu[pick], g.ev[pick])
    sb = np.maximum(g.eu[pick], g.ev[pick])
    w = g.elen[pick]
    return _Simple(n, sa, sb, w, pick, _csr(n, sa, sb, w))


def _csr(
    n: int, a: NDArray[np.int64], b: NDArray[np.int64], w: NDArray[np.float64]
) -> sp.csr_matrix:
    # Built directly so explicit zero lengths stay edges (csgraph treats stored zeros as edges).
    return sp.csr_matrix((np.r_[w, w], (np.r_[a, b], np.r_[b, a])), shape=(n, n))


# --------------------------------------------------------------------------------------------
# Input checks.


def _check_options(method: str, backend: str) -> None:
    if method not in METHODS:
        raise InvalidInputError(f"unknown method {method!r}; expected one of {list(METHODS)}")
    if backend not in BACKENDS:
        raise InvalidInputError(f"unknown backend {backend!r}; expected one of {list(BACKENDS)}")


def _check_vertex(g: _Arrays, vertex: Any, name: str) -> int:
    if isinstance(vertex, bool) or not isinstance(vertex, int | np.integer):
        raise InvalidInputError(f"{name} must be an integer vertex id; got {vertex!r}")
    if int(vertex) not in g.index:
        raise InvalidInputError(f"{name} vertex {vertex} is not in the graph")
    return g.index[int(vertex)]


def _required_mask(g: _Arrays, required: Iterable[int] | None) -> NDArray[np.bool_]:
    if required is None:
        return np.ones(g.eid.size, dtype=bool)
    try:
        want = {int(r) for r in required}
    except (TypeError, ValueError) as err:
        raise InvalidInputError(f"required must be an iterable of edge ids: {err}") from err
    mask = np.isin(g.eid, np.fromiter(want, dtype=np.int64, count=len(want)))
    if int(mask.sum()) != len(want):
        unknown = sorted(want - {int(e) for e in g.eid[mask]})
        raise InvalidInputError(
            f"required edge ids not in the graph: {_few(unknown)}"
        )
    return mask


def _few(ids: Sequence[int]) -> str:
    shown = ", ".join(str(i) for i in ids[:_NAME_MAX_VERTICES])
    return shown + (f", … ({len(ids)} in all)" if len(ids) > _NAME_MAX_VERTICES else "")


def _name_component(vids: NDArray[np.int64]) -> str:
    ids = sorted(int(v) for v in vids)
    if len(ids) <= _NAME_MAX_VERTICES:
        return "{" + ", ".join(map(str, ids)) + "}"
    return f"{len(ids)} vertices incl. {', '.join(map(str, ids[:3]))}, …"


# --------------------------------------------------------------------------------------------
# The public function.


def inspection_route(
    graph: StructureGraph,
    start: int,
    end: int,
    *,
    method: Method = "exact",
    required: Iterable[int] | None = None,
    backend: Backend = "auto",
) -> Route:
    """Shortest walk from `start` to `end` travelling every (required) edge at least once.

    Parameters
    ----------
    graph : StructureGraph
        The structure graph (multigraph: parallel edges and self-loops allowed, lengths >= 0).
        Vertices without edges are ignored unless they are `start` or `end`.
    start, end : int
        Vertex ids where the walk begins and ends; they may be equal (closed postman).
    method : {"exact", "paper"}
        ``"exact"``: minimum T-join + Euler trail (optimal). ``"paper"``: Algorithm 3 of Bui &
        La, the greedy endpoint pairing then an exhaustive matching (a baseline; at most
        :data:`PAPER_MAX_MATCHED` vertices left to match, every edge required).
    required : iterable of int, optional
        Edge ids that must be travelled; the other edges may be used to travel. Default: all
        edges. When the required edges form several pieces the route joins them by a minimum
        spanning tree of shortest paths and is labelled ``"heuristic-mst"`` (the rural postman
        is NP-hard); with one piece it is exact even when `start` / `end` lie off it.
    backend : {"auto", "networkx", "pymatching"}
        Matcher of the exact method: networkx's blossom on the complete graph over T
        (O(|T|^3), float lengths) or pymatching's sparse blossom on the graph itself (lengths
        quantised to :data:`QUANTUM_M`). ``"auto"`` picks networkx for tiny problems.

    Returns
    -------
    Route
        The walk, its edge ids, its length, the deadhead length, the method and diagnostics.

    Raises
    ------
    InvalidInputError
        An empty graph, a malformed graph (negative / NaN length, unknown endpoint, duplicate
        id), `start` or `end` not in the graph, an unknown method or backend, required edge
        ids not in the graph, ``method="paper"`` with `required` or with more than
        :data:`PAPER_MAX_MATCHED` vertices to enumerate.
    NoRouteError
        The required edges lie in more than one connected component, or `start` / `end` is
        not connected to them (a walk cannot cross between components in mobile mode). The
        error's ``components`` attribute holds the vertex-id sets involved. No partial route is
        ever returned.

    Notes
    -----
    Exact method: ``T = odd(R) Δ {start, end}``; a minimum T-join ``X`` over the travel graph
    (shortest parallel edge per vertex pair); an Euler trail of ``R + X`` from `start` by
    Hierholzer's algorithm, O(E). When both `start` and `end` lie off the required edges, each
    gets a copy of the graph outside the required vertices so the matching must route it into
    the required piece (a T-join on a graph three times larger; still exact). Complexity:
    O(E log V) for the shortest paths, plus the matcher: O(|T|^3) for networkx, near-linear
    in practice for pymatching (sparse blossom).

    The paper's rule differs from the exact method only in how the endpoints are paired; it
    is optimal when `start` and `end` are both odd, and up to ~1.4x longer otherwise.

    References
    ----------
    Bui & La, "Navigation Framework for a Hybrid Steel Bridge Inspection Robot", Algorithm 3.
    J. Edmonds and E. L. Johnson, "Matching, Euler tours and the Chinese postman", 1973.
    O. Higgott and C. Gidney, "Sparse Blossom", Quantum 9, 1600 (2025) (pymatching).

    Examples
    --------
    The smallest graph where the paper's rule is not optimal (PAPER-NOTES.md):

    >>> from bridgenav.structure_graph import Edge, StructureGraph, Vertex
    >>> g = StructureGraph(
    ...     tuple(Vertex(i, float(i), 0.0, "centre") for i in range(5)),
    ...     (Edge(0, 0, 2, 4.0), Edge(1, 0, 3, 5.0), Edge(2, 1, 2, 2.0), Edge(3, 2, 4, 4.0)))
    >>> exact = inspection_route(g, 1, 0)
    >>> exact.walk[0], exact.walk[-1], exact.length_m, exact.deadhead_m
    (1, 0, 24.0, 9.0)
    >>> inspection_route(g, 1, 0, method="paper").deadhead_m
    17.0
    """
    _check_options(method, backend)
    g = _arrays(graph)
    s = _check_vertex(g, start, "start")
    t = _check_vertex(g, end, "end")
    req = _required_mask(g, required)
    if method == "paper" and required is not None and not bool(req.all()):
        raise InvalidInputError(
            "method='paper' (Algorithm 3) covers every edge; required= needs method='exact'"
        )
    simple = _simple(g)
    req_pos = np.flatnonzero(req)
    required_m = math.fsum(g.elen[req_pos].tolist())
    touched = np.zeros(g.vid.size, dtype=bool)
    touched[g.eu[req_pos]] = True
    touched[g.ev[req_pos]] = True
    if req_pos.size == 0:
        return _shortest_path_route(g, simple, s, t, method)

    pieces = _check_connected(g, simple, req_pos, touched, s, t)
    n_pieces = int(np.unique(pieces[touched]).size)
    multi = list(req_pos.tolist())
    label = method
    touched_req = touched
    if n_pieces > 1:
        multi += _mst_connectors(simple, touched, pieces)
        label = "heuristic-mst"
        touched = np.zeros(g.vid.size, dtype=bool)
        touched[g.eu[multi]] = True
        touched[g.ev[multi]] = True

    odd_req = _odd_of(g, req_pos)
    odd = odd_req if n_pieces == 1 else _odd_of(g, multi)

    if method == "paper":
        added, n_terminals = _paper_join(simple, odd, s, t)
        used_backend, quantum, lower = "exhaustive", None, None
    else:
        inst = _instance(simple, odd, s, t, touched)
        added, used_backend, quantum = _solve_tjoin(inst, backend)
        n_terminals = int(inst.terminals.size)
        lower = None
        if label == "heuristic-mst":
            # The same T-join for R alone ignores only the pieces' connection: a lower bound.
            base = _instance(simple, odd_req, s, t, touched_req)
            base_join, _, _ = _solve_tjoin(base, backend)
            lower = required_m + math.fsum(g.elen[base_join].tolist())

    walk_edges = multi + added
    vertex_walk, edge_walk = _euler_trail(g, walk_edges, s, t)
    length_m = math.fsum(g.elen[edge_walk].tolist())
    if method == "exact" and label == "exact":
        lower = length_m
    return Route(
        walk=tuple(int(g.vid[v]) for v in vertex_walk),
        edge_walk=tuple(int(g.eid[e]) for e in edge_walk),
        length_m=length_m,
        deadhead_m=max(0.0, length_m - required_m),
        method=label,
        backend=used_backend,
        start=int(g.vid[s]),
        end=int(g.vid[t]),
        required_m=required_m,
        n_odd=int(odd_req.size),
        n_terminals=n_terminals,
        n_pieces=n_pieces,
        lower_bound_m=lower,
        quantum_m=quantum,
    )


def _odd_of(g: _Arrays, positions: NDArray[np.int64] | list[int]) -> NDArray[np.int64]:
    degree = np.bincount(g.eu[positions], minlength=g.vid.size) + np.bincount(
        g.ev[positions], minlength=g.vid.size
    )
    return np.flatnonzero(degree % 2 == 1)


def _check_connected(
    g: _Arrays,
    simple: _Simple,
    req_pos: NDArray[np.int64],
    touched: NDArray[np.bool_],
    s: int,
    t: int,
) -> NDArray[np.int64]:
    """Raise NoRouteError unless the required edges, start and end share one component.

    Returns the piece label of each vertex (components of the required edges alone).
    """
    _, comp = connected_components(simple.csr, directed=False)
    req_comps = np.unique(comp[touched])
    if req_comps.size > 1:
        comps = tuple(frozenset(int(v) for v in g.vid[comp == c]) for c in req_comps)
        names = "; ".join(_name_component(g.vid[comp == c]) for c in req_comps)
        err = NoRouteError(
            f"the required edges lie in {req_comps.size} disconnected components of the graph "
            f"and a walk cannot cross between them in mobile mode: {names}"
        )
        err.components = comps  # type: ignore[attr-defined]
        raise err
    home = req_comps[0]
    for v, name in ((s, "start"), (t, "end")):
        if comp[v] != home:
            comps = (
                frozenset(int(x) for x in g.vid[comp == comp[v]]),
                frozenset(int(x) for x in g.vid[comp == home]),
            )
            err = NoRouteError(
                f"{name} vertex {int(g.vid[v])} (component "
                f"{_name_component(g.vid[comp == comp[v]])}) is not connected to the required "
                f"edges (component {_name_component(g.vid[comp == home])})"
            )
            err.components = comps  # type: ignore[attr-defined]
            raise err
    n = g.vid.size
    rg = sp.csr_matrix(
        (np.ones(req_pos.size), (g.eu[req_pos], g.ev[req_pos])), shape=(n, n)
    )
    _, pieces = connected_components(rg, directed=False)
    return pieces


def _shortest_path_route(g: _Arrays, simple: _Simple, s: int, t: int, method: str) -> Route:
    """Nothing to cover: the shortest start-end path (exact)."""
    if s == t:
        edges: list[int] = []
    else:
        dist, pred = dijkstra(simple.csr, directed=False, indices=s, return_predecessors=True)
        if not np.isfinite(dist[t]):
            raise NoRouteError(
                f"end vertex {int(g.vid[t])} cannot be reached from start vertex "
                f"{int(g.vid[s])}: they lie in different components of the graph"
            )
        edges = _path_edges(_pair_index(simple), pred, s, t)
    vertex_walk, edge_walk = _euler_trail(g, edges, s, t)
    length_m = math.fsum(g.elen[edge_walk].tolist())
    return Route(
        walk=tuple(int(g.vid[v]) for v in vertex_walk),
        edge_walk=tuple(int(g.eid[e]) for e in edge_walk),
        length_m=length_m,
        deadhead_m=length_m,
        method=method,
        backend="none",
        start=int(g.vid[s]),
        end=int(g.vid[t]),
        required_m=0.0,
        n_odd=0,
        n_terminals=0 if s == t else 2,
        n_pieces=0,
        lower_bound_m=length_m,
        quantum_m=None,
    )


def _path_edges(
    key_of: dict[tuple[int, int], int], pred: NDArray[np.int32], a: int, b: int
) -> list[int]:
    """Edge positions of the shortest a -> b path, from a predecessor row of source a."""
    out: list[int] = []
    v = b
    while v != a:
        u = int(pred[v])
        out.append(key_of[(min(u, v), max(u, v))])
        v = u
    out.reverse()
    return out


def _pair_index(simple: _Simple) -> dict[tuple[int, int], int]:
    return {
        (int(x), int(y)): int(r)
        for x, y, r in zip(simple.a.tolist(), simple.b.tolist(), simple.rep.tolist(), strict=True)
    }


# --------------------------------------------------------------------------------------------
# The T-join.


def _instance(
    simple: _Simple,
    odd: NDArray[np.int64],
    s: int,
    t: int,
    touched: NDArray[np.bool_] | None,
) -> _Instance:
    """The T-join problem for T = odd Δ {s, t}.

    When both s and t lie off the covered vertices (``touched``), a plain T-join could pair s
    with t along a path that never meets the required edges. Each of them then gets its own
    copy of the graph outside the covered vertices, entered only from its copy and left only
    into a covered vertex, so whatever the matching pairs it with, its path reaches the
    required piece. (Only one endpoint off the piece needs nothing: it is in T, and its
    partner in the join lies on the piece.)
    """
    n = simple.n
    terminals = np.zeros(n, dtype=bool)
    terminals[odd] = True
    layered = touched is not None and not touched[s] and not touched[t]
    if not layered:
        terminals[s] ^= True
        terminals[t] ^= True
        return _Instance(
            n, simple.a, simple.b, simple.w, simple.rep, np.flatnonzero(terminals)
        )
    assert touched is not None
    off_a, off_b = ~touched[simple.a], ~touched[simple.b]
    layer = np.flatnonzero(off_a | off_b)
    parts_a = [simple.a]
    parts_b = [simple.b]
    for offset in (n, 2 * n):
        la = np.where(off_a[layer], simple.a[layer] + offset, simple.a[layer])
        lb = np.where(off_b[layer], simple.b[layer] + offset, simple.b[layer])
        parts_a.append(la)
        parts_b.append(lb)
    a = np.concatenate(parts_a)
    b = np.concatenate(parts_b)
    w = np.concatenate([simple.w, simple.w[layer], simple.w[layer]])
    rep = np.concatenate([simple.rep, simple.rep[layer], simple.rep[layer]])
    term = np.concatenate([np.flatnonzero(terminals), [n + s, 2 * n + t]]).astype(np.int64)
    return _Instance(3 * n, np.minimum(a, b), np.maximum(a, b), w, rep, term)


def _solve_tjoin(inst: _Instance, backend: str) -> tuple[list[int], str, float | None]:
    """Minimum T-join of ``inst``: (edge positions, backend used, length quantum or None)."""
    if inst.terminals.size == 0:
        return [], "none", None
    if backend == "auto":
        small = (
            inst.terminals.size <= _AUTO_NX_MAX_TERMINALS and inst.a.size <= _AUTO_NX_MAX_EDGES
        )
        backend = "networkx" if small else "pymatching"
    if backend == "networkx":
        chosen = _tjoin_networkx(inst)
        quantum = None
    else:
        chosen, quantum = _tjoin_pymatching(inst)
    return _clean_join(inst, chosen), backend, quantum


def _tjoin_networkx(inst: _Instance) -> NDArray[np.int64]:
    """Matching on the complete graph over T (networkx blossom), paths by scipy Dijkstra."""
    term = inst.terminals
    csr = _csr(inst.n_nodes, inst.a, inst.b, inst.w)
    dist, pred = dijkstra(csr, directed=False, indices=term, return_predecessors=True)
    kg = nx.Graph()
    for i in range(term.size):
        for j in range(i + 1, term.size):
            d = dist[i, term[j]]
            if np.isfinite(d):
                kg.add_edge(i, j, weight=float(d))
    matching = nx.min_weight_matching(kg)
    if 2 * len(matching) != term.size:
        raise RuntimeError("networkx found no perfect matching on T; connectivity was checked")
    edge_of = {
        (int(x), int(y)): k
        for k, (x, y) in enumerate(zip(inst.a.tolist(), inst.b.tolist(), strict=True))
    }
    chosen: list[int] = []
    for i, j in matching:
        chosen += _path_edges(edge_of, pred[i], int(term[i]), int(term[j]))
    return np.asarray(chosen, dtype=np.int64)


def _tjoin_pymatching(inst: _Instance) -> tuple[NDArray[np.int64], float]:
    """The T-join on the sparse graph itself: nodes are detectors, T the syndrome.

    Weights are integers (lengths in quanta): pymatching keeps integral weights unscaled, so
    the join is optimal for the quantised lengths.
    """
    quantum = QUANTUM_M
    wmax = float(inst.w.max()) if inst.w.size else 0.0
    if wmax / quantum > _PYMATCHING_MAX_WEIGHT:
        quantum = wmax / _PYMATCHING_MAX_WEIGHT
    wq = np.minimum(np.rint(inst.w / quantum), _PYMATCHING_MAX_WEIGHT)
    k = inst.a.size
    cols = np.repeat(np.arange(k), 2)
    rows = np.column_stack((inst.a, inst.b)).ravel()
    check = sp.csc_matrix((np.ones(2 * k, dtype=np.uint8), (rows, cols)), shape=(inst.n_nodes, k))
    matching = pymatching.Matching.from_check_matrix(
        check, weights=wq, faults_matrix=sp.csc_matrix((0, k), dtype=np.uint8)
    )
    syndrome = np.zeros(matching.num_detectors, dtype=np.uint8)
    syndrome[inst.terminals] = 1
    pairs = matching.decode_to_edges_array(syndrome)
    if pairs.size and int(pairs[:, 1].min()) < 0:
        raise RuntimeError("pymatching matched a node to a boundary that does not exist")
    lo = np.minimum(pairs[:, 0], pairs[:, 1]).astype(np.int64)
    hi = np.maximum(pairs[:, 0], pairs[:, 1]).astype(np.int64)
    keys = inst.a * inst.n_nodes + inst.b
    order = np.argsort(keys)
    want = lo * inst.n_nodes + hi
    at = np.minimum(np.searchsorted(keys[order], want), max(k - 1, 0))
    if pairs.size and not np.array_equal(keys[order][at], want):
        raise RuntimeError("pymatching returned an edge that is not in the graph")
    return order[at], quantum


def _clean_join(inst: _Instance, chosen: NDArray[np.int64]) -> list[int]:
    """Edges used an odd number of times, minus components without a terminal.

    Both removals keep the parity and never lengthen the join, and afterwards every component
    of the join holds a terminal, which is what keeps ``R + X`` connected.
    """
    counts = np.bincount(chosen, minlength=inst.a.size) if chosen.size else np.zeros(0, int)
    kept = np.flatnonzero(counts % 2 == 1)
    if kept.size == 0:
        return []
    n = inst.n_nodes
    jg = sp.csr_matrix((np.ones(kept.size), (inst.a[kept], inst.b[kept])), shape=(n, n))
    _, comp = connected_components(jg, directed=False)
    live = np.zeros(n, dtype=bool)
    live[np.unique(comp[inst.terminals])] = True
    kept = kept[live[comp[inst.a[kept]]]]
    return inst.rep[kept].tolist()


# --------------------------------------------------------------------------------------------
# Several required pieces: connect them (heuristic).


def _mst_connectors(
    simple: _Simple, touched: NDArray[np.bool_], pieces: NDArray[np.int64]
) -> list[int]:
    """Edge positions of a minimum spanning tree of shortest paths between the pieces.

    One multi-source Dijkstra from every covered vertex splits the graph into Voronoi regions;
    each edge between two regions of different pieces is a candidate connection, and Kruskal
    over the candidates gives an MST of the pieces' distance graph (Mehlhorn 1988).
    """
    sources = np.flatnonzero(touched)
    dist, pred, src = dijkstra(
        simple.csr, directed=False, indices=sources, return_predecessors=True, min_only=True
    )
    reach = src >= 0
    piece_of = np.full(simple.n, -1, dtype=np.int64)
    piece_of[reach] = pieces[src[reach]]
    pa, pb = piece_of[simple.a], piece_of[simple.b]
    cand = np.flatnonzero((pa >= 0) & (pb >= 0) & (pa != pb))
    cost = dist[simple.a[cand]] + simple.w[cand] + dist[simple.b[cand]]
    cand = cand[np.argsort(cost, kind="stable")]
    parent = {int(p): int(p) for p in np.unique(pieces[touched])}

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    key_of = _pair_index(simple)
    out: list[int] = []
    joins = len(parent) - 1
    for k in cand.tolist():
        if joins == 0:
            break
        ra, rb = find(int(pa[k])), find(int(pb[k]))
        if ra == rb:
            continue
        parent[ra] = rb
        joins -= 1
        out.append(int(simple.rep[k]))
        for v in (int(simple.a[k]), int(simple.b[k])):
            while pred[v] >= 0:
                u = int(pred[v])
                out.append(key_of[(min(u, v), max(u, v))])
                v = u
    return out


# --------------------------------------------------------------------------------------------
# The paper's rule (Algorithm 3).


def _paper_join(simple: _Simple, odd: NDArray[np.int64], s: int, t: int) -> tuple[list[int], int]:
    """Algorithm 3's added edges: greedy endpoint pairing, then the exhaustive matching.

    Branches as in the paper (S_ov = odd vertices): S_ov empty -> add a shortest s-t path;
    s, t both odd -> match S_ov minus both; one odd -> pair the other endpoint with its nearest
    odd vertex (not the odd endpoint itself, which would leave an odd set), match the rest;
    neither odd -> the pair (v_c1, v_c2) minimising d(s, v_c1) + d(t, v_c2), match the rest.
    With s == t (the paper assumes s != t) an odd s keeps every odd vertex for the matching,
    and an even s takes the "neither" branch literally. Ties go to the smaller vertex index.
    """
    odd_list = odd.tolist()
    odd_set = set(odd_list)
    sources = sorted(odd_set | {s, t})
    row = {v: i for i, v in enumerate(sources)}
    dist, pred = dijkstra(simple.csr, directed=False, indices=sources, return_predecessors=True)

    def d(u: int, v: int) -> float:
        return float(dist[row[u], v])

    paths: list[tuple[int, int]] = []
    if not odd_list:
        rest: list[int] = []
        if s != t:
            paths.append((s, t))
    elif s in odd_set and (t in odd_set or s == t):
        rest = [v for v in odd_list if v not in (s, t)] if s != t else list(odd_list)
    elif s in odd_set or t in odd_set:
        even_end, odd_end = (t, s) if s in odd_set else (s, t)
        cands = [v for v in odd_list if v != odd_end]
        c = min(cands, key=lambda v: (d(even_end, v), v))
        paths.append((even_end, c))
        rest = [v for v in odd_list if v not in (odd_end, c)]
    else:
        best = min(
            ((d(s, c1) + d(t, c2), c1, c2) for c1 in odd_list for c2 in odd_list if c1 != c2),
        )
        paths += [(s, best[1]), (t, best[2])]
        rest = [v for v in odd_list if v not in (best[1], best[2])]
    if len(rest) > PAPER_MAX_MATCHED:
        raise InvalidInputError(
            f"method='paper' enumerates all pairings of the {len(rest)} odd vertices left "
            f"(more than {PAPER_MAX_MATCHED}: {_double_factorial(len(rest) - 1):.3g} pairings); "
            "use method='exact'"
        )
    matrix = [[d(u, v) for v in rest] for u in rest]
    _, pairs = _exhaustive_matching(matrix)
    paths += [(rest[i], rest[j]) for i, j in pairs]
    key_of = _pair_index(simple)
    added: list[int] = []
    for a, b in paths:
        added += _path_edges(key_of, pred[row[a]], a, b)
    return added, len(rest)


def _double_factorial(k: int) -> float:
    return float(math.prod(range(k, 0, -2))) if k > 0 else 1.0


def _exhaustive_matching(dist: list[list[float]]) -> tuple[float, list[tuple[int, int]]]:
    """Minimum-weight perfect matching by enumerating every pairing, as the paper does.

    (k-1)!! pairings for k vertices, no pruning: the paper's matcher, kept as a baseline.
    The last four vertices are resolved by comparing their three pairings inline.
    """
    k = len(dist)
    if k == 0:
        return 0.0, []
    if k % 2:
        raise InvalidInputError(f"cannot pair an odd number ({k}) of vertices")
    best_cost = math.inf
    best: list[tuple[int, int]] = []
    stack: list[tuple[int, int]] = []

    def rec(rem: tuple[int, ...], acc: float) -> None:
        nonlocal best_cost, best
        if len(rem) == 2:
            cost = acc + dist[rem[0]][rem[1]]
            if cost < best_cost:
                best_cost, best = cost, [*stack, (rem[0], rem[1])]
            return
        if len(rem) == 4:
            a, b, c, e = rem
            for cost, p, q in (
                (acc + dist[a][b] + dist[c][e], (a, b), (c, e)),
                (acc + dist[a][c] + dist[b][e], (a, c), (b, e)),
                (acc + dist[a][e] + dist[b][c], (a, e), (b, c)),
            ):
                if cost < best_cost:
                    best_cost, best = cost, [*stack, p, q]
            return
        first, row = rem[0], dist[rem[0]]
        for i in range(1, len(rem)):
            stack.append((first, rem[i]))
            rec(rem[1:i] + rem[i + 1 :], acc + row[rem[i]])
            stack.pop()

    rec(tuple(range(k)), 0.0)
    return best_cost, best


# --------------------------------------------------------------------------------------------
# Euler trail.


def _euler_trail(g: _Arrays, edges: list[int], s: int, t: int) -> tuple[list[int], list[int]]:
    """Hierholzer's algorithm, iterative, O(E): vertex indices and edge positions from s."""
    adj: dict[int, list[int]] = {}
    eu = g.eu[edges].tolist() if edges else []
    ev = g.ev[edges].tolist() if edges else []
    for k, (u, v) in enumerate(zip(eu, ev, strict=True)):
        adj.setdefault(u, []).append(k)
        if u != v:
            adj.setdefault(v, []).append(k)
    used = [False] * len(edges)
    ptr = dict.fromkeys(adj, 0)
    stack: list[tuple[int, int]] = [(s, -1)]
    out_v: list[int] = []
    out_e: list[int] = []
    while stack:
        v, arrived = stack[-1]
        nbrs = adj.get(v, ())
        i = ptr.get(v, 0)
        while i < len(nbrs) and used[nbrs[i]]:
            i += 1
        if v in ptr:
            ptr[v] = i
        if i < len(nbrs):
            k = nbrs[i]
            used[k] = True
            stack.append((ev[k] if eu[k] == v else eu[k], k))
        else:
            stack.pop()
            out_v.append(v)
            out_e.append(arrived)
    out_v.reverse()
    out_e.reverse()
    trail = [edges[k] for k in out_e[1:]]
    if len(trail) != len(edges) or out_v[-1] != t:
        raise RuntimeError(  # a bug, not a user error: parity and connectivity were checked
            f"Euler trail covered {len(trail)} of {len(edges)} edges and ended at "
            f"{int(g.vid[out_v[-1]])} instead of {int(g.vid[t])}"
        )
    return out_v, trail
