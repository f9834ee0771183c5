"""Geometric inspection progress (bridgenav.progress)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from bridgenav.coverage import inspected_segments, segments_from_graph
from bridgenav.errors import InvalidInputError
from bridgenav.progress import executed_runs, inspected_spans
from bridgenav.sim.structures import make_structure
from bridgenav.structure_graph import StructureGraph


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
    @pytest.mark.parametrize("seed", range(8))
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
