"""GeoJSON layouts of the user's own (bridgenav.layout) and `bridgenav synth --layout`."""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from shapely.geometry import shape
from typer.testing import CliRunner

from bridgenav.cli import app
from bridgenav.errors import InvalidInputError
from bridgenav.layout import LayoutError, load_layout, parse_layout, structure_to_layout
from bridgenav.sim.structures import SteelStructure, make_structure


def member(coords: list[list[float]], width_m: float = 0.6, **props: Any) -> dict[str, Any]:
    return {"type": "Feature", "properties": {"width_m": width_m, **props},
            "geometry": {"type": "LineString", "coordinates": coords}}


def collection(*features: dict[str, Any], **top: Any) -> dict[str, Any]:
    return {"type": "FeatureCollection", "features": list(features), **top}


def kinds(s: SteelStructure) -> Counter[str]:
    return Counter(v.kind for v in s.graph.vertices)


class TestParseLayout:
    def test_t_junction_where_an_end_lies_on_a_centreline(self) -> None:
        s = parse_layout(collection(member([[0, 0], [6, 0]]), member([[3, 0], [3, 2]], 0.55)))
        assert (len(s.members), len(s.junctions)) == (3, 1)
        assert kinds(s) == Counter({"junction": 1, "end": 3})
        assert s.junctions[0].centre_xy.tolist() == [3.0, 0.0]
        # The first feature is split at the post: two pieces of beam 0, one of beam 1.
        assert sorted(m.beam for m in s.members) == [0, 0, 1]
        assert sorted(round(m.length_m, 9) for m in s.members) == [2.0, 3.0, 3.0]
        # Junction steel as for the built-in T: the post's flange cut at the chord's edge.
        builtin_area = 6 * 0.6 + 0.55 * (2 - 0.3)
        assert s.steel.area == pytest.approx(builtin_area, rel=1e-9)
        assert s.steel.geom_type == "Polygon"

    def test_endpoints_within_a_millimetre_are_one_node(self) -> None:
        s = parse_layout(collection(member([[0, 0], [2, 0]]), member([[2.0004, 0.0003], [2, 2]])))
        assert (len(s.members), len(s.junctions)) == (2, 1)

    def test_a_bent_member_has_a_corner_junction(self) -> None:
        s = parse_layout(collection(member([[0, 0], [2, 0], [2, 2]], 0.65)))
        assert (len(s.members), len(s.junctions)) == (2, 1)
        assert s.junctions[0].polygon.area == pytest.approx(0.65**2)  # as the built-in L

    def test_straight_runs_are_not_junctions(self) -> None:
        # A vertex in the middle of a straight member, and two members laid end to end.
        s = parse_layout(collection(member([[0, 0], [1, 0], [2, 0]]), member([[2, 0], [4, 0]])))
        assert (len(s.members), len(s.junctions)) == (1, 0)
        assert s.members[0].length_m == pytest.approx(4.0)
        assert kinds(s) == Counter({"end": 2})

    def test_default_start_pose_is_the_middle_of_the_first_member(self) -> None:
        s = parse_layout(collection(member([[0, 0], [0, 1], [0, 3]]), member([[0, 3], [2, 3]])))
        assert s.view_pose == pytest.approx([0.0, 1.5, math.pi / 2])

    def test_given_start_pose_and_name(self) -> None:
        s = parse_layout(collection(member([[0, 0], [3, 0]]), start_pose=[0.8, 0.05, math.pi],
                                    name="deck"))
        assert s.view_pose.tolist() == [0.8, 0.05, math.pi]
        assert s.name == "deck"

    @pytest.mark.parametrize(("shape", "seed"), [("truss", 0), ("grid", 3), ("I", 1),
                                                 ("girders", 0)])
    def test_built_in_shapes_round_trip(self, shape: str, seed: int) -> None:
        ref = make_structure(shape, seed=seed)
        s = parse_layout(json.loads(json.dumps(structure_to_layout(ref))))
        assert s.steel.symmetric_difference(ref.steel).area < 1e-6
        assert (len(s.members), len(s.junctions)) == (len(ref.members), len(ref.junctions))
        assert kinds(s) == kinds(ref)
        assert sorted(round(e.length_m, 6) for e in s.graph.edges) == \
            sorted(round(e.length_m, 6) for e in ref.graph.edges)
        assert s.view_pose.tolist() == ref.view_pose.tolist()


class TestLayoutErrors:
    @pytest.mark.parametrize("data", [
        [], {"type": "Feature"}, {"type": "FeatureCollection", "features": []},
        {"type": "FeatureCollection"},
    ])
    def test_not_a_feature_collection(self, data: Any) -> None:
        with pytest.raises(LayoutError, match="not a GeoJSON FeatureCollection"):
            parse_layout(data)

    def test_not_a_linestring(self) -> None:
        point = {"type": "Feature", "id": "pier", "properties": {"width_m": 0.5},
                 "geometry": {"type": "Point", "coordinates": [0, 0]}}
        with pytest.raises(LayoutError, match=r"feature 1 \('pier'\): geometry must be a "
                                              "LineString, got 'Point'") as err:
            parse_layout(collection(member([[0, 0], [2, 0]]), point))
        assert err.value.features == (1,)

    @pytest.mark.parametrize("width", [0.19, 2.01, 0.0, -1.0])
    def test_width_out_of_range(self, width: float) -> None:
        with pytest.raises(LayoutError, match=r"feature 1 \('web'\): width_m = .* outside "
                                              "0.2-2 m"):
            parse_layout(collection(member([[0, 0], [2, 0]]),
                                    member([[1, 0], [1, 2]], width, name="web")))

    @pytest.mark.parametrize("width", [None, "0.6", True, float("nan")])
    def test_width_not_a_number(self, width: Any) -> None:
        with pytest.raises(LayoutError, match=r"feature 0: properties\.width_m must be a number"):
            parse_layout(collection(member([[0, 0], [2, 0]], width)))

    def test_zero_length_member(self) -> None:
        with pytest.raises(LayoutError, match="feature 1: zero-length member") as err:
            parse_layout(collection(member([[0, 0], [2, 0]]),
                                    member([[1, 1], [1.0005, 1], [1.0009, 1]])))
        assert err.value.features == (1,)

    def test_members_crossing_without_a_shared_node(self) -> None:
        with pytest.raises(LayoutError, match=r"feature 0 and feature 2 \('diagonal'\) cross "
                                              r"at \(1.000, 1.000\) without a shared node") as e:
            parse_layout(collection(member([[0, 0], [2, 2]]), member([[2, 2], [4, 2]]),
                                    member([[0, 2], [2, 0]], name="diagonal")))
        assert e.value.features == (0, 2)

    def test_members_overlapping(self) -> None:
        with pytest.raises(LayoutError, match="feature 0 and feature 1 overlap"):
            parse_layout(collection(member([[0, 0], [3, 0]]), member([[1, 0.0], [5, 0]])))

    def test_width_step_is_not_a_junction(self) -> None:
        with pytest.raises(LayoutError, match=r"feature 0 and feature 1 meet end to end at "
                                              r"\(2.000, 0.000\) with different widths"):
            parse_layout(collection(member([[0, 0], [2, 0]], 0.6), member([[2, 0], [4, 0]], 0.5)))

    def test_members_at_too_sharp_an_angle(self) -> None:
        # 2.3 degrees apart, the short member lies inside the long one's flange.
        with pytest.raises(LayoutError, match=r"feature 1: .*piece 1 .*swallowed") as err:
            parse_layout(collection(member([[0, 0], [2, 0]]), member([[0, 0], [0.5, 0.02]])))
        assert err.value.features == (1,)

    def test_member_swallowed_by_its_junction(self) -> None:
        with pytest.raises(LayoutError, match=r"feature 1 \('stub'\): .*piece 2 .*swallowed"):
            parse_layout(collection(member([[0, 0], [4, 0]]),
                                    member([[2, 0], [2, 0.25]], name="stub")))

    def test_start_pose_off_the_steel(self) -> None:
        with pytest.raises(LayoutError, match=r"start pose \(1.000, 0.000, 1.571\) has a foot "
                                              "off the steel"):
            parse_layout(collection(member([[0, 0], [3, 0]], 0.5),
                                    start_pose=[1, 0, math.pi / 2]))

    def test_default_start_pose_on_a_too_narrow_member(self) -> None:
        with pytest.raises(LayoutError, match=r"\(the default, the middle of feature 0\)"):
            parse_layout(collection(member([[0, 0], [3, 0]], 0.2)))

    @pytest.mark.parametrize("pose", [[1, 0], "a", [1, 0, float("inf")]])
    def test_malformed_start_pose(self, pose: Any) -> None:
        with pytest.raises(LayoutError, match="start_pose"):
            parse_layout(collection(member([[0, 0], [3, 0]]), start_pose=pose))

    def test_load_names_the_file(self, tmp_path: Path) -> None:
        bad = tmp_path / "bad.geojson"
        bad.write_text("{not json")
        with pytest.raises(LayoutError, match=r"bad.geojson: not GeoJSON \(not JSON"):
            load_layout(bad)
        with pytest.raises(LayoutError, match="cannot read it"):
            load_layout(tmp_path / "missing.geojson")
        assert issubclass(LayoutError, InvalidInputError)


class TestSynthLayout:
    def test_layout_file_round_trip(self, tmp_path: Path) -> None:
        layout = tmp_path / "deck.geojson"
        layout.write_text(json.dumps(collection(
            member([[0, 0], [5, 0]], 0.65), member([[2.5, 0], [2.5, 2.2]], 0.55),
            member([[0, 2.2], [5, 2.2]], 0.65), start_pose=[1.0, 0.0, 0.0])))
        cloud, truth = tmp_path / "deck.pcd", tmp_path / "deck.json"
        out = CliRunner().invoke(app, ["synth", "--layout", str(layout), "--out", str(cloud),
                                       "--truth", str(truth)])
        assert out.exit_code == 0, out.output
        assert cloud.stat().st_size > 0
        record = json.loads(truth.read_text())
        back = SteelStructure.from_truth_dict(record)
        direct = load_layout(layout)
        assert back.name == "deck"
        assert shape(record["steel"]).symmetric_difference(direct.steel).area < 1e-9
        assert len(record["members"]) == 5 and len(record["junctions"]) == 2
        assert all(shape(m["polygon"]).area > 0 for m in record["members"])
        assert len(back.graph.edges) == 5
        assert back.view_pose.tolist() == [1.0, 0.0, 0.0]
        assert np.allclose(record["frame"]["pose"], [1.0, 0.0, 0.0])

    def test_invalid_layout_exits_1_naming_the_feature(self, tmp_path: Path) -> None:
        layout = tmp_path / "x.geojson"
        layout.write_text(json.dumps(collection(member([[0, 0], [2, 2]]),
                                                member([[0, 2], [2, 0]]))))
        out = CliRunner().invoke(app, ["synth", "--layout", str(layout), "--out",
                                       str(tmp_path / "x.pcd")])
        assert out.exit_code == 1
        assert "feature 0 and feature 1 cross" in out.output

    def test_shape_or_layout(self, tmp_path: Path) -> None:
        out = CliRunner().invoke(app, ["synth", "--out", str(tmp_path / "x.pcd")])
        assert out.exit_code == 1 and "either a SHAPE or --layout" in out.output


class TestDemoLayout:
    def test_an_invalid_layout_exits_1_before_any_process(self, tmp_path: Path) -> None:
        layout = tmp_path / "bad.geojson"
        layout.write_text(json.dumps(collection(member([[0, 0], [3, 0]], 2.5))))
        out = CliRunner().invoke(app, ["demo", "--layout", str(layout), "--door",
                                       "tcp/127.0.0.1:1"])
        assert out.exit_code == 1
        assert "feature 0: width_m = 2.5 m, outside 0.2-2 m" in out.output
