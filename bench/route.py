"""Benchmark of the inspection route (bridgenav.postman).

Three tables:

1. solve time of the exact route on bridge-like graphs (a Warren truss with verticals, a deck
   grid of girders and cross beams) of about 100, 1 000 and 10 000 edges, with the backend the
   size picks and networkx's matching as the baseline; (1b) routes over a subset of the bars
   (the mission skips inspected ones), exact or heuristic, against a proven lower bound;
2. the paper's rule (Alg. 3) against the exact route on random small graphs: share of graphs
   where it is longer, mean and worst length ratio;
3. the paper's exhaustive matching against the exact route at 10-18 odd vertices to match.

Usage: ``python bench/route.py [--quick] [--seed 7]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import networkx as nx
import numpy as np
import pymatching
import scipy

from bridgenav.postman import inspection_route
from bridgenav.structure_graph import Edge, StructureGraph, Vertex

JITTER_M = 0.005  # surveyed node positions: a few millimetres off the drawing


def _graph(xy: dict[int, tuple[float, float]], pairs: list[tuple[int, int]]) -> StructureGraph:
    return StructureGraph.from_edges(xy, pairs, kind="junction")


def warren_truss(n_edges: int, rng: np.random.Generator) -> tuple[StructureGraph, int, int]:
    """A Warren truss with verticals, 4 bars per panel; every node has odd degree.

    Panels 1.5 m long, 1.8 m high (plan view of a truss lying on its side). Start at the first
    bottom node, end at the last: the robot enters a frame at one end and leaves at the other.
    """
    panels = max(1, n_edges // 4)
    xy: dict[int, tuple[float, float]] = {}
    for i in range(panels + 1):
        xy[2 * i] = (1.5 * i, 0.0)  # bottom chord
        xy[2 * i + 1] = (1.5 * i, 1.8)  # top chord
    xy = {k: (x + rng.normal(0, JITTER_M), y + rng.normal(0, JITTER_M)) for k, (x, y) in xy.items()}
    pairs = []
    for i in range(panels):
        pairs += [(2 * i, 2 * i + 2), (2 * i + 1, 2 * i + 3), (2 * i, 2 * i + 1)]
        pairs.append((2 * i + 1, 2 * i + 2) if i % 2 == 0 else (2 * i, 2 * i + 3))
    pairs.append((2 * panels, 2 * panels + 1))
    return _graph(xy, pairs), 0, 2 * panels


def deck_grid(n_edges: int, rng: np.random.Generator) -> tuple[StructureGraph, int, int]:
    """Six longitudinal girders 2.5 m apart joined by cross beams every 1.5 m.

    Start at one corner of the deck, end at the far corner of the other girder.
    """
    rows = 6
    cols = max(2, (n_edges + rows) // (2 * rows - 1))
    xy = {
        r * cols + c: (1.5 * c + rng.normal(0, JITTER_M), 2.5 * r + rng.normal(0, JITTER_M))
        for r in range(rows)
        for c in range(cols)
    }
    pairs = [(r * cols + c, r * cols + c + 1) for r in range(rows) for c in range(cols - 1)]
    pairs += [(r * cols + c, (r + 1) * cols + c) for r in range(rows - 1) for c in range(cols)]
    return _graph(xy, pairs), 0, rows * cols - 1


def comb(k: int, rng: np.random.Generator) -> tuple[StructureGraph, int, int]:
    """A chord with k/2 pendant bar ends (cantilevers): k + 2 odd vertices; the chord's two
    ends are the endpoints, so the paper's rule has exactly k vertices left to enumerate."""
    p = k // 2
    chord = p + 2
    xy = {i: (1.5 * i, 0.0) for i in range(chord)}
    xy |= {chord + j: (1.5 * (j + 1), float(rng.uniform(0.6, 1.2))) for j in range(p)}
    pairs = [(i, i + 1) for i in range(chord - 1)] + [(j + 1, chord + j) for j in range(p)]
    return _graph(xy, pairs), 0, chord - 1


def random_small(rng: np.random.Generator) -> StructureGraph:
    """A connected random multigraph: 3-9 vertices, up to 12 edges, parallel edges and
    self-loops, lengths 0.3-5 m."""
    n = int(rng.integers(3, 10))
    order = rng.permutation(n)
    pairs = [(int(order[i]), int(order[rng.integers(0, i)])) for i in range(1, n)]
    for _ in range(int(rng.integers(0, 13 - len(pairs)))):
        u, v = (int(x) for x in rng.integers(0, n, size=2))
        pairs.append((u, v))
    lengths = rng.uniform(0.3, 5.0, size=len(pairs))
    return StructureGraph(
        tuple(Vertex(i, 0.0, 0.0, "junction") for i in range(n)),
        tuple(
            Edge(k, u, v, float(w))
            for k, ((u, v), w) in enumerate(zip(pairs, lengths, strict=True))
        ),
    )


@dataclass(frozen=True)
class Timing:
    best_s: float
    median_s: float


def timed(fn: Callable[[], object], repeat: int) -> tuple[Timing, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return Timing(min(times), statistics.median(times)), out


def ms(t: Timing | None) -> str:
    return "skipped" if t is None else f"{1e3 * t.best_s:9.1f} /{1e3 * t.median_s:9.1f}"


def header(args: argparse.Namespace) -> None:
    print(f"# bench/route.py  seed={args.seed}  quick={args.quick}  cpus={os.cpu_count()}")
    print(
        f"# python {platform.python_version()}  numpy {np.__version__}  scipy {scipy.__version__}"
        f"  networkx {nx.__version__}  pymatching {pymatching.__version__}"
    )


def table_solve_time(args: argparse.Namespace) -> None:
    repeat = 3 if args.quick else 7
    print("\n## 1. Exact route: solve time (best / median of", repeat, "runs, ms)")
    print(
        f"{'pattern':8} {'edges':>6} {'verts':>6} {'|T|':>5} {'backend':>10} "
        f"{'auto (ms)':>21} {'networkx (ms)':>21} {'nx/auto':>8} {'same length':>12}"
    )
    rng = np.random.default_rng(args.seed)
    worst_10k = 0.0
    for name, make in (("truss", warren_truss), ("grid", deck_grid)):
        for size in (100, 1_000, 10_000):
            g, s, t = make(size, rng)  # built outside the timer
            auto_t, auto = timed(lambda g=g, s=s, t=t: inspection_route(g, s, t), repeat)
            n_t = auto.n_terminals
            # networkx's blossom is O(|T|^3) in pure Python: run it where it ends in seconds.
            nx_t = nx_r = None
            if n_t <= (400 if not args.quick else 200):
                nx_repeat = repeat if n_t <= 100 else 1
                nx_t, nx_r = timed(
                    lambda g=g, s=s, t=t: inspection_route(g, s, t, backend="networkx"), nx_repeat
                )
            ratio = f"{nx_t.median_s / auto_t.median_s:8.1f}" if nx_t else f"{'-':>8}"
            tol = 1e-6 * max(1.0, auto.length_m)
            same = "-" if nx_r is None else ("yes" if abs(nx_r.length_m - auto.length_m) < tol
                                             else "NO")
            if len(g.edges) >= 9_000:
                worst_10k = max(worst_10k, auto_t.median_s)
            print(
                f"{name:8} {len(g.edges):6d} {len(g.vertices):6d} {n_t:5d} {auto.backend:>10} "
                f"{ms(auto_t):>21} {ms(nx_t):>21} {ratio} {same:>12}"
            )
    verdict = "met" if worst_10k < 1.0 else "MISSED"
    print(f"target 10 000 edges < 1 s: {verdict} (slowest median {worst_10k:.3f} s)")


def table_required(args: argparse.Namespace) -> None:
    """The multi-frame mission skips inspected bars: routes over a subset at 10 000 edges."""
    repeat = 3 if args.quick else 7
    print("\n## 1b. Required subsets at ~10 000 edges (best / median, ms)")
    print(f"{'pattern':8} {'required':>20} {'method':>14} {'pieces':>7} {'time (ms)':>21} "
          f"{'length / lower bound':>21}")
    rng = np.random.default_rng(args.seed + 3)
    for name, make in (("truss", warren_truss), ("grid", deck_grid)):
        g, s, t = make(10_000, rng)
        x = {v.id: v.x_m for v in g.vertices}
        span = max(x.values())
        # The middle of the span: start and end both lie off the required piece.
        band = {e.id for e in g.edges if 0.3 * span < min(x[e.u], x[e.v]) < 0.7 * span}
        scattered = {e.id for e in g.edges if rng.random() < 0.7}
        for label, required in (("middle 40 % of span", band), ("random 70 % of bars", scattered)):
            run_t, r = timed(
                lambda g=g, s=s, t=t, req=required: inspection_route(g, s, t, required=req),
                repeat,
            )
            print(f"{name:8} {label:>20} {r.method:>14} {r.n_pieces:7d} {ms(run_t):>21} "
                  f"{r.length_m / r.lower_bound_m:21.4f}")


def table_paper_vs_exact(args: argparse.Namespace) -> None:
    n_graphs = 1_000 if args.quick else 3_000
    rng = np.random.default_rng(args.seed + 1)
    by_case: dict[str, list[float]] = {}
    for _ in range(n_graphs):
        g = random_small(rng)
        deg = np.zeros(len(g.vertices), dtype=int)
        for e in g.edges:
            deg[e.u] += 1
            deg[e.v] += 1
        s, t = (int(x) for x in rng.choice(np.flatnonzero(deg > 0), size=2))
        exact = inspection_route(g, s, t)
        paper = inspection_route(g, s, t, method="paper")
        odd = deg % 2 == 1
        if s == t:
            case = "s = t"
        elif not odd.any():
            case = "Eulerian"
        else:
            case = {2: "both odd", 1: "one odd", 0: "neither odd"}[int(odd[s]) + int(odd[t])]
        by_case.setdefault(case, []).append(paper.length_m / exact.length_m)
    print(f"\n## 2. Paper's rule vs exact on {n_graphs} random graphs (3-9 vertices, <= 12 edges)")
    print(f"{'endpoints':12} {'graphs':>7} {'longer':>8} {'mean ratio':>11} {'worst ratio':>12}")
    rows = [*sorted(by_case.items()), ("all", [r for v in by_case.values() for r in v])]
    for case, ratios in rows:
        r = np.asarray(ratios)
        longer = float(np.mean(r > 1 + 1e-12))
        print(f"{case:12} {r.size:7d} {100 * longer:7.1f}% {r.mean():11.4f} {r.max():12.4f}")
    print("(ratio = paper route length / exact route length; exact <= paper on every graph: "
          f"{'yes' if min(min(v) for v in by_case.values()) >= 1 - 1e-12 else 'NO'})")


def table_matching_time(args: argparse.Namespace) -> None:
    ks = (10, 12, 14, 16) if args.quick else (10, 12, 14, 16, 18)
    print("\n## 3. The paper's exhaustive matching vs exact (best / median, ms)")
    print(f"{'odd left':>8} {'pairings':>12} {'paper (ms)':>21} {'exact (ms)':>21} "
          f"{'paper/exact':>12} {'same length':>12}")
    rng = np.random.default_rng(args.seed + 2)
    for k in ks:
        g, s, t = comb(k, rng)
        pairings = int(np.prod(np.arange(k - 1, 0, -2)))
        repeat = 3 if pairings < 3_000_000 else 1
        paper_t, paper = timed(lambda g=g, s=s, t=t: inspection_route(g, s, t, method="paper"),
                               repeat)
        exact_t, exact = timed(lambda g=g, s=s, t=t: inspection_route(g, s, t), 5)
        assert paper.n_terminals == k
        same = "yes" if abs(paper.length_m - exact.length_m) < 1e-9 else "NO"
        print(f"{k:8d} {pairings:12d} {ms(paper_t):>21} {ms(exact_t):>21} "
              f"{paper_t.median_s / exact_t.median_s:12.1f} {same:>12}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller runs (< 60 s)")
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args(argv)
    header(args)
    table_solve_time(args)
    table_required(args)
    table_paper_vs_exact(args)
    table_matching_time(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
