"""Tests for bridgenav.coverage: which centreline segments an executed path inspected."""

from __future__ import annotations

import numpy as np
import pytest

from bridgenav.coverage import Segments, inspected_segments, segments_from_graph
from bridgenav.errors import InvalidInputError
from bridgenav.structure_graph import StructureGraph

BAR = [[[0.0, 0.0], [2.0, 0.0]]]


class TestInspectedSegments:
    def test_free_ends_are_trimmed_by_the_margin(self) -> None:
        both_free = [[True, True]]
        # from 0.3 - 0.1 to 1.7 + 0.1 along the bar, 5 cm off its centreline
        cov = inspected_segments(BAR, [[0.2, 0.05], [1.8, 0.05]], free_ends=both_free)
        assert cov.inspected.tolist() == [True] and cov.all_inspected
        short = inspected_segments(BAR, [[0.2, 0.05], [1.5, 0.05]], free_ends=both_free)
        assert short.inspected.tolist() == [False]
        # inspectable part (0.3, 1.7); covered up to 1.5 + sqrt(0.1^2 - 0.05^2)
        reach = 1.5 + np.sqrt(0.1**2 - 0.05**2)
        assert short.covered_fraction[0] == pytest.approx((reach - 0.3) / 1.4, abs=0.005)

    def test_only_free_ends_are_trimmed(self) -> None:
        path = [[0.3, 0.0], [1.7, 0.0]]
        assert inspected_segments(BAR, path, free_ends=[[True, True]]).inspected[0]
        assert not inspected_segments(BAR, path, free_ends=[[False, True]]).inspected[0]
        assert not inspected_segments(BAR, path).inspected[0]  # default: no free ends
        assert inspected_segments(BAR, [[0.0, 0.0], [1.7, 0.0]],
                                  free_ends=[[False, True]]).inspected[0]

    def test_tolerance(self) -> None:
        path = [[-1.0, 0.099], [3.0, 0.099]]
        assert inspected_segments(BAR, path).inspected[0]
        assert not inspected_segments(BAR, [[-1.0, 0.101], [3.0, 0.101]]).inspected[0]
        assert inspected_segments(BAR, [[-1.0, 0.101], [3.0, 0.101]], tolerance_m=0.2).inspected[0]

    def test_bar_shorter_than_both_margins_is_vacuously_inspected(self) -> None:
        cov = inspected_segments([[[0.0, 0.0], [0.5, 0.0]]], [[10.0, 10.0]],
                                 free_ends=[[True, True]])
        assert cov.inspected.tolist() == [True] and cov.covered_fraction.tolist() == [1.0]

    def test_many_bars_vectorised(self) -> None:
        rng = np.random.default_rng(0)
        starts = rng.uniform(-5, 5, (40, 2))
        bars = np.stack([starts, starts + rng.uniform(-1, 1, (40, 2))], axis=1)
        path = bars[::2].reshape(-1, 2)  # passes along every even bar (and jumps between)
        cov = inspected_segments(bars, path)
        assert cov.inspected[::2].all()
        assert cov.covered_fraction.shape == (40,)
        assert ((cov.covered_fraction == 1.0) == cov.inspected).all()

    def test_single_point_path(self) -> None:
        cov = inspected_segments([[[0.0, 0.0], [0.05, 0.0]]], [[0.02, 0.0]])
        assert cov.inspected.tolist() == [True]

    @pytest.mark.parametrize(("bars", "path", "kw", "match"), [
        ([[0.0, 0.0], [1.0, 0.0]], [[0.0, 0.0]], {}, "segments"),
        (BAR, [[0.0, 0.0, 0.0]], {}, "path_xy"),
        (BAR, np.zeros((0, 2)), {}, "path_xy"),
        (BAR, [[np.nan, 0.0]], {}, "path_xy"),
        (BAR, [[0.0, 0.0]], {"free_ends": [True]}, "free_ends"),
        (BAR, [[0.0, 0.0]], {"tolerance_m": 0.0}, "tolerance_m"),
        (BAR, [[0.0, 0.0]], {"end_margin_m": -1.0}, "end_margin_m"),
    ])
    def test_bad_input(self, bars, path, kw, match) -> None:
        with pytest.raises(InvalidInputError, match=match):
            inspected_segments(bars, path, **kw)


class TestSegmentsFromGraph:
    def test_degree_one_vertices_are_free_ends(self) -> None:
        g = StructureGraph.from_edges(
            {0: (0.0, 0.0), 1: (1.0, 0.0), 2: (0.0, 1.0), 3: (2.0, 0.0)},
            [(0, 1), (0, 2), (1, 3)],
        )
        bars = segments_from_graph(g)
        assert isinstance(bars, Segments)
        assert bars.free_ends.tolist() == [[False, False], [False, True], [False, True]]
        assert bars.segments[2].tolist() == [[1.0, 0.0], [2.0, 0.0]]
        assert bars.edge_ids.tolist() == [0, 1, 2]
        assert bars.segments.flags.writeable is False

    def test_l_inspected_by_a_path_along_both_arms(self) -> None:
        g = StructureGraph.from_edges({0: (0.0, 0.0), 1: (1.5, 0.0), 2: (0.0, 1.5)},
                                      [(0, 1), (0, 2)])
        path = [[1.2, 0.0], [0.05, 0.05], [0.0, 1.2]]
        cov = inspected_segments(segments_from_graph(g), path)
        assert cov.inspected.tolist() == [True, True]
        cov = inspected_segments(segments_from_graph(g), path[:2])
        assert cov.inspected.tolist() == [True, False]

    def test_segments_and_free_ends_together_raise(self) -> None:
        g = StructureGraph.from_edges({0: (0.0, 0.0), 1: (1.0, 0.0)}, [(0, 1)])
        with pytest.raises(InvalidInputError, match="free_ends"):
            inspected_segments(segments_from_graph(g), [[0.0, 0.0]], free_ends=[[True, True]])

    def test_not_a_graph(self) -> None:
        with pytest.raises(InvalidInputError, match="StructureGraph"):
            segments_from_graph({"vertices": []})  # type: ignore[arg-type]
