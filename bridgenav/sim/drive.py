"""Scripted drives over a simulated structure: the poses of a walk along bar centrelines.

A walk is a sequence of structure-graph vertices; the robot drives straight from one vertex
to the next along the centreline and turns in place at each vertex towards the next one (a
mobile-mode rotate-translate path, as :mod:`bridgenav.rrt` plans them). The benchmarks and
the integration tests drive the simulated robot along these poses to score localisation
over a long drive; they are not footprint-checked (use the planners for that).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bridgenav.errors import InvalidInputError
from bridgenav.structure_graph import StructureGraph

__all__ = ["walk_poses"]


def walk_poses(graph: StructureGraph, walk: ArrayLike, *, step_m: float = 0.01,
               turn_step_rad: float = math.radians(2.0),
               start_yaw_rad: float | None = None) -> NDArray[np.float64]:
    """The poses of a rotate-translate drive through the vertices of ``walk``.

    Parameters
    ----------
    graph : StructureGraph
        Vertex positions (``map``).
    walk : sequence of vertex ids, at least two.
    step_m, turn_step_rad : spacing of the poses along straights and turns.
    start_yaw_rad : the heading at the first vertex (default: towards the second, no
        initial turn).

    Returns
    -------
    (M, 3) float64 ``[x_m, y_m, yaw_rad]`` in ``map``, yaw continuous (unwrapped); each turn
    takes the shorter way round.

    Raises
    ------
    InvalidInputError
        Fewer than two vertices, an unknown vertex id, or two consecutive equal positions.

    Examples
    --------
    >>> g = StructureGraph.from_edges({0: (0.0, 0.0), 1: (1.0, 0.0), 2: (1.0, 1.0)},
    ...                               [(0, 1), (1, 2)], kind="end")
    >>> p = walk_poses(g, [0, 1, 2], step_m=0.5, turn_step_rad=math.pi / 4)
    >>> np.round(p, 3).tolist()[:4], np.round(p[-1], 3).tolist()
    ([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.785]], [1.0, 1.0, 1.571])
    """
    ids = [int(v) for v in np.asarray(walk).reshape(-1)]
    if len(ids) < 2:
        raise InvalidInputError(f"a walk needs at least two vertices, got {ids}")
    pos = {v.id: (v.x_m, v.y_m) for v in graph.vertices}
    missing = [v for v in ids if v not in pos]
    if missing:
        raise InvalidInputError(f"walk vertices {missing} are not in the graph")
    xy = np.array([pos[v] for v in ids], dtype=np.float64)
    seg = np.diff(xy, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    if (lengths < 1e-9).any():
        raise InvalidInputError("two consecutive walk vertices are at the same position")
    headings = np.arctan2(seg[:, 1], seg[:, 0])
    yaw = headings[0] if start_yaw_rad is None else float(start_yaw_rad)
    out = [np.array([[xy[0, 0], xy[0, 1], yaw]])]
    for i, (length, heading) in enumerate(zip(lengths, headings, strict=True)):
        turn = (heading - yaw + math.pi) % (2 * math.pi) - math.pi
        n_turn = math.ceil(abs(turn) / turn_step_rad - 1e-9)
        if n_turn:
            a = yaw + turn * np.arange(1, n_turn + 1) / n_turn
            out.append(np.column_stack([np.full(n_turn, xy[i, 0]), np.full(n_turn, xy[i, 1]), a]))
        yaw += turn
        n = max(1, math.ceil(length / step_m - 1e-9))
        f = np.arange(1, n + 1) / n
        out.append(np.column_stack([xy[i, 0] + f * seg[i, 0], xy[i, 1] + f * seg[i, 1],
                                    np.full(n, yaw)]))
    return np.concatenate(out)
