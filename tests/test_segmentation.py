"""Algorithm 1 (bridgenav.segmentation) on constructed point sets with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from perception_cases import SHAPES, sample, steel

from bridgenav.errors import InvalidInputError, SegmentationError
from bridgenav.segmentation import SegmentationConfig, neighbour_ratio, segment

SHAPE_NAMES = list(SHAPES)


class TestGeometricRule:
    @pytest.mark.parametrize("angle_deg", [0.0, 37.0])
    @pytest.mark.parametrize("name", SHAPE_NAMES)
    def test_count_and_kinds(self, name: str, angle_deg: float) -> None:
        _, n_bars, n_junctions = SHAPES[name]
        seg = segment(sample(name, angle_deg=angle_deg))
        assert seg.kinds.count("bar") == n_bars
        assert seg.kinds.count("junction") == n_junctions
        assert seg.chosen_count == n_bars + n_junctions
        assert set(seg.scores) == {seg.chosen_count}

    @pytest.mark.parametrize("name", ["cross", "I"])
    def test_every_bar_piece_touches_a_junction(self, name: str) -> None:
        seg = segment(sample(name))
        junctions = {k for k, kind in enumerate(seg.kinds) if kind == "junction"}
        for k, kind in enumerate(seg.kinds):
            if kind == "bar":
                assert any(k in pair and (set(pair) - {k}) <= junctions for pair in seg.neighbours)

    def test_cross_neighbours_form_a_star(self) -> None:
        seg = segment(sample("cross"))
        (j,) = [k for k, kind in enumerate(seg.kinds) if kind == "junction"]
        assert sorted(seg.neighbours) == sorted((min(k, j), max(k, j)) for k in range(5) if k != j)
        assert seg.scores[5] == pytest.approx(neighbour_ratio([4, 1, 1, 1, 1]))

    def test_t_junction_is_the_flange_between_the_stem_cuts(self) -> None:
        """The stem meets the flange's axis: the cross area spans the flange's full width
        between cuts square across it at the stem's edges (0.275 m either side)."""
        pts = sample("T", sigma_m=0.0)
        seg = segment(pts)
        (j,) = [k for k, kind in enumerate(seg.kinds) if kind == "junction"]
        expected = shapely.box(-0.275, -0.3, 0.275, 0.3)
        inside = shapely.contains_xy(expected.buffer(-0.04), pts[:, 0], pts[:, 1])
        outside = ~shapely.contains_xy(expected.buffer(0.04), pts[:, 0], pts[:, 1])
        assert (seg.labels[inside] == j).all()
        assert (seg.labels[outside] != j).all()

    def test_vertical_bar_axis(self) -> None:
        seg = segment(sample("vertical"))
        (axis,) = seg.axes
        assert axis is not None
        assert abs(axis.direction_xy[1]) == pytest.approx(1.0, abs=1e-3)
        assert axis.width_m == pytest.approx(0.55, abs=0.03)
        assert axis.point_xy[0] == pytest.approx(0.5, abs=0.02)

    def test_bar_widths_match_the_flanges(self) -> None:
        seg = segment(sample("cross", sigma_m=0.0))
        widths = sorted(a.width_m for a in seg.axes if a is not None)
        assert widths[:2] == pytest.approx([0.6, 0.6], abs=0.03)
        assert widths[2:] == pytest.approx([0.65, 0.65], abs=0.03)


class TestPaperRule:
    def test_scores_every_count_and_returns_the_best(self) -> None:
        seg = segment(sample("cross"), SegmentationConfig(selection="paper"))
        assert seg.selection == "paper"
        lo, hi = min(seg.scores), max(seg.scores)
        assert lo == 2 and hi >= 5
        assert list(seg.scores) == list(range(lo, hi + 1))
        best = max(seg.scores.values())
        assert seg.scores[seg.chosen_count] == best
        assert seg.chosen_count == min(n for n, r in seg.scores.items() if r == best)
        assert seg.n_clusters == seg.chosen_count

    def test_count_range_reaches_the_i_shape(self) -> None:
        """The range comes from the data (area / flange width^2), so 7 regions fit."""
        seg = segment(sample("I"), SegmentationConfig(selection="paper"))
        assert max(seg.scores) >= 7

    def test_explicit_count_range(self) -> None:
        cfg = SegmentationConfig(selection="paper-sqrt", count_range=(3, 4))
        seg = segment(sample("T"), cfg)
        assert sorted(seg.scores) == [3, 4]
        assert seg.chosen_count in (3, 4)

    def test_seeded_and_deterministic(self) -> None:
        pts = sample("K")
        cfg = SegmentationConfig(selection="paper", seed=3)
        a, b = segment(pts, cfg), segment(pts, cfg)
        np.testing.assert_array_equal(a.labels, b.labels)
        assert a.scores == b.scores


class TestNeighbourRatio:
    def test_paper_formula(self) -> None:
        # T: junction with 3 neighbours, 3 arms with 1 each.
        assert neighbour_ratio([3, 1, 1, 1]) == pytest.approx(3 / 4 + 3 / 4)
        assert neighbour_ratio([3, 1, 1, 1], variant="paper-sqrt") == pytest.approx(
            3 / 4 + 3 / 2
        )

    def test_no_neighbours_is_zero_not_nan(self) -> None:
        assert neighbour_ratio([0, 0, 0]) == 0.0
        assert neighbour_ratio([]) == 0.0


class TestDeterminism:
    @pytest.mark.parametrize("name", ["L", "I"])
    def test_same_input_same_labels(self, name: str) -> None:
        pts = sample(name, angle_deg=21.0, seed=5)
        a, b = segment(pts), segment(pts)
        np.testing.assert_array_equal(a.labels, b.labels)
        np.testing.assert_array_equal(a.cell_labels, b.cell_labels)
        assert a.kinds == b.kinds

    def test_result_arrays_are_read_only(self) -> None:
        seg = segment(sample("bar"))
        with pytest.raises(ValueError):
            seg.labels[0] = 3


class TestBadInput:
    def test_empty(self) -> None:
        with pytest.raises(InvalidInputError, match="empty"):
            segment(np.zeros((0, 2)))

    def test_wrong_shape(self) -> None:
        with pytest.raises(InvalidInputError, match=r"shape \(N, 2\)"):
            segment(np.zeros((10, 3)))

    def test_nan(self) -> None:
        pts = sample("bar")
        pts[3, 1] = np.nan
        with pytest.raises(InvalidInputError, match="NaN"):
            segment(pts)

    def test_points_on_one_line(self) -> None:
        t = np.linspace(0.0, 3.0, 5000)
        with pytest.raises(SegmentationError, match="one line"):
            segment(np.column_stack([t, 0.5 * t]))

    def test_too_sparse(self) -> None:
        rng = np.random.default_rng(0)
        with pytest.raises(SegmentationError, match="too little steel"):
            segment(rng.uniform(0.0, 0.25, size=(400, 2)))

    def test_unknown_selection(self) -> None:
        with pytest.raises(InvalidInputError, match="selection"):
            SegmentationConfig(selection="best")  # type: ignore[arg-type]

    def test_seed_must_be_an_int(self) -> None:
        with pytest.raises(InvalidInputError, match="seed"):
            SegmentationConfig(seed=np.random.default_rng(0))  # type: ignore[arg-type]

    def test_constructed_shapes_are_valid(self) -> None:
        for name in SHAPE_NAMES:
            assert steel(name).is_valid
