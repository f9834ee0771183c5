"""The structure graph: vertices on the steel, edges along bars (the type of Bui & La's graph).

This module holds the graph type every stage shares (perception builds it with
:func:`bridgenav.graph_construction.build_structure_graph`, Algorithm 2; the route planner
walks it; the simulator gives the ground truth in it) and its JSON form::

    {"vertices": [{"id": 0, "x": 0.0, "y": 0.0, "kind": "centre"}, ...],
     "edges": [{"id": 0, "u": 0, "v": 1, "length": 1.25, "cluster": 3}, ...]}

Coordinates are metres in the frame named by the producer (``map`` for the bridge graph).
Edge ids are explicit, so parallel edges stay distinct.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import networkx as nx
import numpy as np
from numpy.typing import NDArray

from bridgenav.errors import InvalidInputError

__all__ = ["Edge", "StructureGraph", "Vertex", "VertexKind"]

VertexKind = Literal["centre", "border", "end", "junction", "frontier"]
_KINDS: frozenset[str] = frozenset(("centre", "border", "end", "junction", "frontier"))


@dataclass(frozen=True, slots=True)
class Vertex:
    """A graph vertex: ``id``, position ``x_m``, ``y_m`` (metres) and its ``kind``.

    Kinds: ``centre`` (a cluster centre), ``border`` (midpoint of the border between two
    neighbouring clusters), ``end`` (a bar's free end), ``junction`` (a ground-truth junction),
    ``frontier`` (where a bar leaves the view or the known map: the steel goes on beyond it,
    unseen, so it is not an end).
    """

    id: int
    x_m: float
    y_m: float
    kind: VertexKind


@dataclass(frozen=True, slots=True)
class Edge:
    """An undirected edge ``u``–``v`` of length ``length_m`` along cluster ``cluster``."""

    id: int
    u: int
    v: int
    length_m: float
    cluster: int | None = None


@dataclass(frozen=True, slots=True)
class StructureGraph:
    """An undirected multigraph with explicit vertex and edge ids.

    Validated on construction: unique ids, edges between known vertices, finite
    non-negative lengths, finite coordinates, known kinds.
    """

    vertices: tuple[Vertex, ...]
    edges: tuple[Edge, ...]
    _index: dict[int, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "vertices", tuple(self.vertices))
        object.__setattr__(self, "edges", tuple(self.edges))
        index: dict[int, int] = {}
        for i, v in enumerate(self.vertices):
            if v.id in index:
                raise InvalidInputError(f"duplicate vertex id {v.id}")
            if v.kind not in _KINDS:
                raise InvalidInputError(
                    f"vertex {v.id} has kind {v.kind!r}; expected one of {sorted(_KINDS)}"
                )
            if not (np.isfinite(v.x_m) and np.isfinite(v.y_m)):
                raise InvalidInputError(f"vertex {v.id} has a non-finite coordinate")
            index[v.id] = i
        seen: set[int] = set()
        for e in self.edges:
            if e.id in seen:
                raise InvalidInputError(f"duplicate edge id {e.id}")
            seen.add(e.id)
            for end in (e.u, e.v):
                if end not in index:
                    raise InvalidInputError(f"edge {e.id} refers to unknown vertex {end}")
            if not np.isfinite(e.length_m) or e.length_m < 0:
                raise InvalidInputError(
                    f"edge {e.id} has length {e.length_m!r}; expected a finite length >= 0"
                )
        object.__setattr__(self, "_index", index)

    def vertex(self, vertex_id: int) -> Vertex:
        """The vertex with this id; :class:`InvalidInputError` when there is none."""
        try:
            return self.vertices[self._index[vertex_id]]
        except KeyError:
            raise InvalidInputError(f"vertex {vertex_id} is not in the graph") from None

    def __contains__(self, vertex_id: object) -> bool:
        return vertex_id in self._index

    @property
    def xy(self) -> NDArray[np.float64]:
        """(V, 2) vertex coordinates in the order of :attr:`vertices`."""
        return np.array([(v.x_m, v.y_m) for v in self.vertices], dtype=np.float64).reshape(-1, 2)

    @property
    def total_length_m(self) -> float:
        return float(sum(e.length_m for e in self.edges))

    def to_networkx(self) -> nx.MultiGraph:
        """A :class:`networkx.MultiGraph`; edge keys are edge ids, attributes ``length``
        and ``cluster``; node attributes ``x``, ``y``, ``kind``."""
        g = nx.MultiGraph()
        for v in self.vertices:
            g.add_node(v.id, x=v.x_m, y=v.y_m, kind=v.kind)
        for e in self.edges:
            g.add_edge(e.u, e.v, key=e.id, length=e.length_m, cluster=e.cluster)
        return g

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (see the module docstring)."""
        return {
            "vertices": [
                {"id": v.id, "x": v.x_m, "y": v.y_m, "kind": v.kind} for v in self.vertices
            ],
            "edges": [
                {"id": e.id, "u": e.u, "v": e.v, "length": e.length_m, "cluster": e.cluster}
                for e in self.edges
            ],
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> StructureGraph:
        """Parse the JSON form. Edge ``id`` defaults to the edge's position, ``kind`` to
        ``centre``, ``cluster`` to None; a missing ``length`` is the Euclidean distance."""
        try:
            vertices = tuple(
                Vertex(int(v["id"]), float(v["x"]), float(v["y"]), v.get("kind", "centre"))
                for v in data["vertices"]
            )
            xy = {v.id: (v.x_m, v.y_m) for v in vertices}
            edges = []
            for i, e in enumerate(data["edges"]):
                u, v = int(e["u"]), int(e["v"])
                if "length" in e:
                    length = float(e["length"])
                elif u in xy and v in xy:
                    length = float(np.hypot(xy[u][0] - xy[v][0], xy[u][1] - xy[v][1]))
                else:
                    length = float("nan")
                cluster = e.get("cluster")
                edges.append(
                    Edge(
                        int(e.get("id", i)), u, v, length, None if cluster is None else int(cluster)
                    )
                )
        except (KeyError, TypeError, ValueError) as err:
            raise InvalidInputError(f"malformed graph JSON: {err!r}") from err
        return cls(vertices, tuple(edges))

    @classmethod
    def from_edges(
        cls, xy: Mapping[int, tuple[float, float]], edges: Iterable[tuple[int, int]],
        *, kind: VertexKind = "centre",
    ) -> StructureGraph:
        """Convenience: vertices from ``{id: (x, y)}``, straight edges of Euclidean length."""
        vertices = tuple(Vertex(i, float(x), float(y), kind) for i, (x, y) in xy.items())
        es = tuple(
            Edge(k, u, v, float(np.hypot(xy[u][0] - xy[v][0], xy[u][1] - xy[v][1])))
            for k, (u, v) in enumerate(edges)
        )
        return cls(vertices, es)
