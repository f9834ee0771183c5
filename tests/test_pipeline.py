"""One frame end to end (bridgenav.pipeline), its bad inputs and the perceive command."""

from __future__ import annotations

import json
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
import shapely
from perception_cases import sample, steel
from typer.testing import CliRunner

from bridgenav.cli import app
from bridgenav.errors import InvalidInputError, NoPlaneError, SegmentationError
from bridgenav.pipeline import PerceptionConfig, Structure, perceive, perceive_xy
from bridgenav.segmentation import SegmentationConfig
from bridgenav.sim.camera import DepthCamera
from bridgenav.sim.structures import make_structure
from bridgenav.transform import Transform


def contracted_degrees(s: Structure) -> list[int]:
    h = nx.MultiGraph(s.graph.to_networkx())
    for v in [n for n in h.nodes if h.degree(n) == 2]:
        a, b = [u for _, u in h.edges(v)]
        h.remove_node(v)
        h.add_edge(a, b)
    return sorted(d for _, d in h.degree())


def lift(xy: np.ndarray, *, seed: int = 0) -> np.ndarray:
    """2-D points as a flat 3-D cloud at z = 0 with 2 mm noise (float32, like a sensor)."""
    rng = np.random.default_rng(seed)
    return np.column_stack([xy, rng.normal(0.0, 0.002, len(xy))]).astype(np.float32)


class TestPerceive:
    def test_cross_from_a_flat_cloud(self) -> None:
        s = perceive(lift(sample("cross")))
        assert sorted(c.kind for c in s.clusters) == ["bar"] * 4 + ["junction"]
        assert contracted_degrees(s) == [1, 1, 1, 1, 4]
        assert s.diagnostics.plane_level
        assert set(s.diagnostics.timings_s) == {"preprocess", "segment", "boundaries", "graph",
                                                "total"}
        truth = steel("cross")
        assert s.steel.intersection(truth).area / s.steel.union(truth).area > 0.93
        for c in s.clusters:
            assert c.polygon.is_valid and c.polygon.exterior.is_ccw
            assert s.graph.vertex(c.id).kind == "centre"
            assert c.polygon.contains(shapely.Point(c.centroid_xy))

    def test_transform_maps_into_the_target_frame(self) -> None:
        """A cloud seen from a tilted, shifted sensor comes back in the target frame."""
        t_target_sensor = Transform.from_xyz_rpy([0.4, -0.2, 1.2], [0.3, -0.2, 0.5])
        cloud = t_target_sensor.inverse().apply(lift(sample("T")).astype(np.float64))
        s = perceive(cloud, transform=t_target_sensor)
        assert s.diagnostics.plane_level
        truth = steel("T")
        assert s.steel.intersection(truth).area / s.steel.union(truth).area > 0.9

    def test_paper_rule_runs_in_the_same_pipeline(self) -> None:
        cfg = PerceptionConfig(segmentation=SegmentationConfig(selection="paper"))
        s = perceive_xy(sample("L"), cfg)
        assert s.diagnostics.selection == "paper"
        assert len(s.diagnostics.scores) >= 3
        assert s.diagnostics.chosen_count == len(s.clusters)

    def test_json_form(self) -> None:
        s = perceive_xy(sample("I"))
        data = json.loads(json.dumps(s.to_dict()))
        assert {"graph", "clusters", "diagnostics"} <= set(data)
        assert {"id", "x", "y", "kind"} <= set(data["graph"]["vertices"][0])
        assert {"u", "v", "length"} <= set(data["graph"]["edges"][0])
        kinds = sorted(c["kind"] for c in data["clusters"])
        assert kinds == ["bar"] * 5 + ["junction"] * 2
        for c in data["clusters"]:
            assert shapely.Polygon(c["polygon"]).is_valid
        assert data["diagnostics"]["chosen_count"] == 7

    def test_deterministic(self) -> None:
        pts = lift(sample("K", angle_deg=12.0))
        a, b = perceive(pts), perceive(pts)
        assert a.graph.to_dict() == b.graph.to_dict()
        np.testing.assert_array_equal(a.labels, b.labels)


class TestDegenerateAndBadInput:
    def test_single_bar_is_one_bar(self) -> None:
        s = perceive(lift(sample("bar")))
        assert [c.kind for c in s.clusters] == ["bar"]
        assert sorted(v.kind for v in s.graph.vertices) == ["centre", "end", "end"]
        assert contracted_degrees(s) == [1, 1]  # one edge between two ends
        assert s.graph.total_length_m == pytest.approx(2.0, abs=0.05)

    def test_no_steel(self) -> None:
        rng = np.random.default_rng(1)
        with pytest.raises(NoPlaneError):
            perceive(rng.uniform(-2.0, 2.0, size=(20_000, 3)).astype(np.float32))

    def test_empty_cloud(self) -> None:
        with pytest.raises(InvalidInputError, match="empty"):
            perceive(np.zeros((0, 3), dtype=np.float32))

    def test_wrong_shape(self) -> None:
        with pytest.raises(InvalidInputError):
            perceive(np.zeros((100, 2), dtype=np.float32))

    def test_too_sparse(self) -> None:
        rng = np.random.default_rng(2)
        patch = np.column_stack([rng.uniform(0.0, 0.2, (3000, 2)), np.zeros(3000)])
        with pytest.raises(SegmentationError, match="too little steel"):
            perceive(patch.astype(np.float32))

    def test_all_points_on_one_line(self) -> None:
        t = np.linspace(0.0, 3.0, 20_000)
        line = np.column_stack([t, 0.3 * t, np.zeros_like(t)]).astype(np.float32)
        with pytest.raises((SegmentationError, NoPlaneError)):
            perceive(line)

    def test_bad_config(self) -> None:
        with pytest.raises(InvalidInputError, match="PerceptionConfig"):
            perceive(lift(sample("bar")), config="fast")  # type: ignore[arg-type]
        with pytest.raises(InvalidInputError, match="d_min_m"):
            PerceptionConfig(d_min_m=-0.1)


class TestSimulatedFrame:
    def test_i_shape_frame_in_map(self) -> None:
        structure = make_structure("I", seed=2)
        frame = DepthCamera().capture(structure, structure.view_pose, seed=2)
        s = perceive(frame.points, transform=frame.map_from_camera)
        assert sorted(c.kind for c in s.clusters) == ["bar"] * 5 + ["junction"] * 2
        assert contracted_degrees(s) == [1, 1, 1, 1, 3, 3]
        iou = s.steel.intersection(structure.steel).area / s.steel.union(structure.steel).area
        assert iou > 0.9


class TestCli:
    def test_perceive_writes_json_and_figure(self, tmp_path: Path) -> None:
        runner = CliRunner()
        cloud, truth = tmp_path / "t.pcd", tmp_path / "t.json"
        out = runner.invoke(app, ["synth", "T", "--seed", "4", "--out", str(cloud),
                                  "--truth", str(truth)])
        assert out.exit_code == 0, out.output
        result, figure = tmp_path / "s.json", tmp_path / "s.png"
        out = runner.invoke(app, ["perceive", str(cloud), "--json", str(result), "--figure",
                                  str(figure), "--truth", str(truth)])
        assert out.exit_code == 0, out.output
        assert "3 bars, 1 junctions" in out.output
        data = json.loads(result.read_text())
        assert data["frame_id"] == "map"
        assert len(data["clusters"]) == 4
        assert figure.stat().st_size > 10_000

    def test_no_plane_exits_3(self, tmp_path: Path) -> None:
        from bridgenav import cloud

        rng = np.random.default_rng(3)
        path = tmp_path / "noise.npy"
        cloud.write(path, rng.uniform(-2.0, 2.0, size=(5000, 3)).astype(np.float32))
        out = CliRunner().invoke(app, ["perceive", str(path)])
        assert out.exit_code == 3
        assert "infeasible" in out.output

    def test_bad_truth_exits_1(self, tmp_path: Path) -> None:
        from bridgenav import cloud

        path, truth = tmp_path / "c.npy", tmp_path / "t.json"
        cloud.write(path, lift(sample("bar")))
        truth.write_text("{}")
        out = CliRunner().invoke(app, ["perceive", str(path), "--truth", str(truth)])
        assert out.exit_code == 1
        assert "--truth" in out.output


class TestAcuteJunctions:
    """Issue 13 item 5: a junction vertex where the bars' centrelines meet, within 3 cm of
    the truth on a simulated frame, also when the arm leaves the main bar at 30 degrees
    (the junction's centroid lies 0.46-0.50 m off there)."""

    @pytest.mark.parametrize("angle_deg", [30.0, 45.0, 60.0])
    def test_vertex_where_the_axes_meet(self, angle_deg: float) -> None:
        from bridgenav.sim.structures import StructureLayout, build_structure

        a = np.deg2rad(angle_deg)
        nodes = np.array([[-1.3, 0.0], [0.0, 0.0], [1.3, 0.0], [1.4 * np.cos(a), 1.4 * np.sin(a)]])
        layout = StructureLayout(nodes, ((0, 1, 0.55, 0), (1, 2, 0.55, 0), (1, 3, 0.5, 1)))
        structure = build_structure(layout, name="acute", seed=1)
        shot = DepthCamera().capture(structure, structure.view_pose, seed=1)
        s = perceive(shot.points, transform=shot.map_from_camera)
        (junction,) = [c for c in s.clusters if c.kind == "junction"]
        assert np.hypot(*(junction.centroid_xy - structure.junctions[0].centre_xy)) < 0.03
        vertex = s.graph.vertex(junction.id)
        assert (vertex.x_m, vertex.y_m) == pytest.approx(tuple(junction.centroid_xy))
