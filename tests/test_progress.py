"""Geometric inspection progress (bridgenav.progress)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from bridgenav.coverage import inspected_segments, segments_from_graph
from bridgenav.errors import InvalidInputError
from bridgenav.progress import (
    InspectionProgress,
    bar_centrelines,
    executed_runs,
    inspected_spans,
)
from bridgenav.sim.structures import make_structure
from bridgenav.structure_graph import Edge, StructureGraph, Vertex


def drive(points: list[list[float]], step_m: float = 0.01) -> np.ndarray:
    """Poses every ``step_m`` along the polyline through ``points``."""
    p = np.asarray(points, dtype=np.float64)
    out = [np.linspace(a, b, max(2, int(np.hypot(*(b - a)) / step_m) + 1))
           for a, b in itertools.pairwise(p)]
    return np.vstack(out)


class TestExecutedRuns:
    def test_gaps_split_runs(self) -> None:
        runs = executed_runs([[0, 0, 0], [0.1, 0, 0], [0.5, 0, 0], [0.6, 0, 1]], max_step_m=0.2)
        assert [r.tolist() for r in runs] == [[[0, 0], [0.1, 0]], [[0.5, 0], [0.6, 0]]]

    def test_empty(self) -> None:
        assert executed_runs(np.empty((0, 3))) == []

    @pytest.mark.parametrize("bad", [[[0, 0, 0, 0]], [[np.nan, 0]], [0, 1]])
    def test_bad_poses(self, bad: object) -> None:
        with pytest.raises(InvalidInputError, match="poses must be"):
            executed_runs(bad)  # type: ignore[arg-type]


class TestInspectedSpans:
    @pytest.mark.parametrize("seed", range(4))
    def test_one_run_agrees_with_the_coverage_rule(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        s = make_structure("grid", seed=seed)
        bars = segments_from_graph(s.graph)
        # A random walk over the grid's vertices, driven with some sideways offset.
        v = [s.graph.vertices[int(rng.integers(len(s.graph.vertices)))]]
        nx_g = s.graph.to_networkx()
        for _ in range(12):
            v.append(s.graph.vertex(int(rng.choice(list(nx_g.neighbors(v[-1].id))))))
        poses = drive([[w.x_m, w.y_m] for w in v])
        poses += rng.normal(0.0, 0.03, poses.shape)
        poses = poses[np.r_[True, np.hypot(*np.diff(poses, axis=0).T) > 0]]
        sp = inspected_spans(bars, poses)
        cov = inspected_segments(bars, poses)
        np.testing.assert_array_equal(sp.inspected, cov.inspected)
        np.testing.assert_allclose(sp.fraction, cov.covered_fraction)
        assert sp.inspected.any() and not sp.inspected.all()
        for k, spans in enumerate(sp.spans):
            lo, hi = sp.inspectable[k]
            assert (spans[:, 0] <= spans[:, 1]).all()
            assert (spans[1:, 0] > spans[:-1, 1]).all()  # sorted, disjoint
            assert ((spans >= lo - 1e-9) & (spans <= hi + 1e-9)).all()
            if sp.inspected[k]:
                assert spans.tolist() == [[pytest.approx(lo), pytest.approx(hi)]]
            covered = np.diff(spans, axis=1).sum()
            assert covered <= (hi - lo) * sp.fraction[k] + 0.01

    def test_an_unrecorded_stretch_is_not_inspected(self) -> None:
        g = StructureGraph.from_edges({0: (0, 0), 1: (4, 0)}, [(0, 1)])
        bars = segments_from_graph(g)
        poses = np.vstack([drive([[0, 0], [1.5, 0]]), drive([[2.5, 0], [4, 0]])])
        sp = inspected_spans(bars, poses)
        # Within one 5 mm sample of the truth: 0.1 m either side of each run, the end margin.
        np.testing.assert_allclose(sp.spans[0], [[0.3, 1.6], [2.4, 3.7]], atol=0.0051)
        assert not sp.inspected[0]
        # As one run (no gap rule), the jump would count: the rule is what makes it not.
        assert inspected_spans(bars, poses, max_step_m=2.0).inspected[0]

    def test_progress_of_two_lives_adds_up(self) -> None:
        # Half a bar before a restart, the other half after: inspected, as one drive is.
        g = StructureGraph.from_edges({0: (0, 0), 1: (4, 0), 2: (4, 3)}, [(0, 1), (1, 2)])
        bars = segments_from_graph(g)
        first, second = drive([[0, 0], [2.05, 0]]), drive([[2.0, 0.02], [4, 0], [4, 3]])
        sp = inspected_spans(bars, np.vstack([first, second]))
        assert sp.inspected.tolist() == [True, True]
        assert sp.by_edge()[0].round(3).tolist() == [[0.3, 4.0]]

    def test_no_poses(self) -> None:
        g = StructureGraph.from_edges({0: (0, 0), 1: (2, 0)}, [(0, 1)])
        sp = inspected_spans(segments_from_graph(g), np.empty((0, 3)))
        assert sp.spans[0].shape == (0, 2) and sp.fraction.tolist() == [0.0]
        assert not sp.inspected[0]

    def test_results_are_read_only(self) -> None:
        g = StructureGraph.from_edges({0: (0, 0), 1: (2, 0)}, [(0, 1)])
        sp = inspected_spans(segments_from_graph(g), drive([[0, 0], [2, 0]]))
        with pytest.raises(ValueError, match="read-only"):
            sp.spans[0][0, 0] = 5.0

    @pytest.mark.parametrize("kw", [{"tolerance_m": 0.0}, {"spacing_m": -1.0},
                                    {"end_margin_m": -0.1}, {"max_step_m": 0.0}])
    def test_bad_parameters(self, kw: dict) -> None:
        g = StructureGraph.from_edges({0: (0, 0), 1: (2, 0)}, [(0, 1)])
        with pytest.raises(InvalidInputError, match="expected"):
            inspected_spans(segments_from_graph(g), [[0, 0]], **kw)


def _star() -> StructureGraph:
    """A T: centre 0 at the origin, ends 1 (2 m east), 2 (1 m north), 3 (3 m west)."""
    return StructureGraph(
        (Vertex(0, 0.0, 0.0, "centre"), Vertex(1, 2.0, 0.0, "end"),
         Vertex(2, 0.0, 1.0, "end"), Vertex(3, -3.0, 0.0, "end"), Vertex(9, 9.0, 9.0, "end")),
        (Edge(0, 0, 1, 2.0, 10), Edge(1, 0, 2, 1.0, 11), Edge(2, 0, 3, 3.0, 12)),
    )


class TestBarCentrelines:
    def test_a_perceived_bar_runs_from_its_free_end_inwards(self) -> None:
        g = StructureGraph(
            (Vertex(0, 0.0, 0.0, "border"), Vertex(1, 1.0, 0.0, "centre"),
             Vertex(2, 2.0, 0.1, "end"), Vertex(3, 0.0, -1.0, "centre")),
            (Edge(0, 0, 1, 1.0, 5), Edge(1, 1, 2, 1.0, 5), Edge(2, 3, 0, 1.0, 6)),
        )
        lines = bar_centrelines(g, [5])
        assert lines[5].tolist() == [[2.0, 0.1], [1.0, 0.0], [0.0, 0.0]]
        assert not lines[5].flags.writeable

    def test_errors(self) -> None:
        with pytest.raises(InvalidInputError, match="bar 99 has no edge"):
            bar_centrelines(_star(), [99])
        branched = StructureGraph(_star().vertices, tuple(
            Edge(e.id, e.u, e.v, e.length_m, 1) for e in _star().edges))
        with pytest.raises(InvalidInputError, match="one simple path"):
            bar_centrelines(branched, [1])


class TestInspectionProgress:
    def test_a_next_frame_finds_the_bars_already_done(self) -> None:
        p = InspectionProgress().with_frame([[[0.0, 0.0], [3.0, 0.0]]])
        assert p.frames == 1
        bars = {
            1: [[0.2, 0.08], [2.8, 0.08]],    # the same bar, seen 8 cm off
            2: [[2.0, 0.0], [5.0, 0.0]],      # overlaps by a third only
            3: [[0.0, 2.0], [3.0, 2.0]],      # elsewhere
        }
        assert p.inspected_in(bars) == (1,)
        assert p.inspected_in(bars, min_fraction=0.3) == (1, 2)
        assert InspectionProgress().inspected_in(bars) == ()

    def test_errors(self) -> None:
        p = InspectionProgress().with_frame([[[0.0, 0.0], [3.0, 0.0]]])
        with pytest.raises(InvalidInputError, match="finite"):
            p.inspected_in({1: [[0.0, 0.0]]})
        with pytest.raises(InvalidInputError, match="tolerance_m"):
            p.inspected_in({1: [[0.0, 0.0], [1.0, 0.0]]}, tolerance_m=0.0)
