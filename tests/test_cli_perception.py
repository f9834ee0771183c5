"""The perceive, plan and show options for real clouds (issue 13 items 1-4), and each error
they name, through the command line (typer's CliRunner).

The clouds are sparse scans of simulated structures (:func:`bridgenav.sim.scan.surface_scan`)
written to .npy files, moved, scaled or stacked as a real scan would come.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bridgenav import cloud
from bridgenav.cli import app
from bridgenav.sim.scan import surface_scan
from bridgenav.sim.structures import make_structure
from bridgenav.transform import Transform

RUN = CliRunner()


def scan(shape: str = "T", *, spacing_m: float = 0.03, seed: int = 1, **kw: float) -> np.ndarray:
    return surface_scan(make_structure(shape, seed=seed), spacing_m=spacing_m, seed=seed, **kw)


def write(tmp_path: Path, name: str, points: np.ndarray) -> Path:
    path = tmp_path / name
    cloud.write(path, np.asarray(points, dtype=np.float32))
    return path


def perceive(*args: object) -> tuple[int, str, str]:
    res = RUN.invoke(app, ["perceive", *map(str, args)])
    return res.exit_code, res.stdout, res.stderr


def counts(record: dict) -> tuple[int, int]:
    kinds = [c["kind"] for c in record["clusters"]]
    return kinds.count("bar"), kinds.count("junction")


#: A sensor mounted 1.2 m up, pitched 57 degrees down and turned 40 degrees: map <- sensor.
SENSOR = Transform.from_pose2d(0.4, -0.3, 0.7, z_m=1.2) @ Transform(
    np.array([[1.0, 0.0, 0.0], [0.0, np.cos(1.0), -np.sin(1.0)], [0.0, np.sin(1.0), np.cos(1.0)]]),
    np.zeros(3),
)


def matrix(t: Transform) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = t.rotation, t.translation
    return m


class TestTransform:
    @pytest.mark.parametrize("form", ["text", "json"])
    def test_a_cloud_in_the_sensor_frame(self, tmp_path: Path, form: str) -> None:
        pts = SENSOR.inverse().apply(scan().astype(np.float64))
        cloud_path = write(tmp_path, "sensor.npy", pts)
        tf = tmp_path / f"T.{form}"
        if form == "text":
            np.savetxt(tf, matrix(SENSOR))
        else:
            tf.write_text(json.dumps({"matrix": matrix(SENSOR).tolist()}))
        code, _, err = perceive(cloud_path, "--transform", tf, "--json", tmp_path / "s.json")
        assert code == 0, err
        record = json.loads((tmp_path / "s.json").read_text())
        assert counts(record) == (3, 1)
        assert record["frame_id"] == "map" and record["diagnostics"]["plane_level"]
        # Without it, the same cloud is a tilted plane in its own frame: a warning says so.
        code, _, err = perceive(cloud_path, "--json", tmp_path / "own.json")
        assert code == 0 and "deg from the cloud's z axis" in err

    @pytest.mark.parametrize(("content", "message"), [
        ("1 2 3\n4 5 6\n", "4 x 4"),
        ("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "not a rigid transform"),
        ('{"matrix": [[1, 0], [0, 1]]}', "4 x 4"),
    ])
    def test_bad_matrix_files(self, tmp_path: Path, content: str, message: str) -> None:
        tf = tmp_path / "T.txt"
        tf.write_text(content)
        code, _, err = perceive(write(tmp_path, "c.npy", scan()), "--transform", tf)
        assert code == 1 and message in err, err

    def test_transform_and_truth_together(self, tmp_path: Path) -> None:
        tf = tmp_path / "T.txt"
        np.savetxt(tf, np.eye(4))
        code, _, err = perceive(write(tmp_path, "c.npy", scan()), "--transform", tf,
                                "--truth", tmp_path / "t.json")
        assert code == 1 and "not both" in err


class TestPlaneNotLevel:
    """A vertical plate (a web) is refused when the map's up axis is known."""

    def web(self, tmp_path: Path) -> tuple[Path, Path]:
        flat = scan().astype(np.float64)
        upright = Transform(np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]), np.zeros(3))
        tf = tmp_path / "identity.txt"
        np.savetxt(tf, np.eye(4))
        return write(tmp_path, "web.npy", upright.apply(flat)), tf

    def test_refused_with_a_transform(self, tmp_path: Path) -> None:
        web, tf = self.web(tmp_path)
        code, _, err = perceive(web, "--transform", tf)
        assert code == 3
        assert "90.0 deg from the up axis" in err and "--any-plane" in err

    def test_any_plane_segments_it(self, tmp_path: Path) -> None:
        web, tf = self.web(tmp_path)
        code, _, err = perceive(web, "--transform", tf, "--any-plane", "--json",
                                tmp_path / "s.json")
        assert code == 0, err
        assert counts(json.loads((tmp_path / "s.json").read_text())) == (3, 1)


class TestLevelsAndCrop:
    def storeys(self, n: int) -> np.ndarray:
        one = scan("cross")
        return np.vstack([one + np.array([0.0, 0.0, 4.0 * k], dtype=np.float32)
                          for k in range(n)])

    def test_several_levels_name_their_heights(self, tmp_path: Path) -> None:
        code, _, err = perceive(write(tmp_path, "storeys.npy", self.storeys(6)))
        assert code == 3
        assert "several levels" in err and "--z-range" in err
        assert "0.00, 4.00, 8.00, 12.00, 16.00, 20.00" in err

    def test_z_range_keeps_one_level(self, tmp_path: Path) -> None:
        code, _, err = perceive(write(tmp_path, "storeys.npy", self.storeys(6)),
                                "--z-range", "7.5", "8.5", "--json", tmp_path / "s.json")
        assert code == 0, err
        record = json.loads((tmp_path / "s.json").read_text())
        assert counts(record) == (4, 1)
        assert record["diagnostics"]["plane_offset_m"] == pytest.approx(8.0, abs=0.01)

    def test_two_levels_succeed_with_a_warning(self, tmp_path: Path) -> None:
        code, _, err = perceive(write(tmp_path, "two.npy", self.storeys(2)),
                                "--json", tmp_path / "s.json")
        assert code == 0 and "warning: the cloud has several levels" in err
        assert any("several levels" in w for w in
                   json.loads((tmp_path / "s.json").read_text())["diagnostics"]["warnings"])

    def test_crop_keeps_one_structure(self, tmp_path: Path) -> None:
        pts = np.vstack([scan("T"), scan("T") + np.array([20.0, 0.0, 0.0], dtype=np.float32)])
        path = write(tmp_path, "two.npy", pts)
        code, _, err = perceive(path, "--json", tmp_path / "both.json")
        assert code == 0 and "warning: the graph falls into 2 pieces" in err
        code, _, err = perceive(path, "--crop", "-5", "-5", "5", "5", "--json",
                                tmp_path / "one.json")
        assert code == 0 and "warning" not in err
        assert counts(json.loads((tmp_path / "one.json").read_text())) == (3, 1)


class TestUnits:
    def test_millimetres_are_named(self, tmp_path: Path) -> None:
        path = write(tmp_path, "mm.npy", 1000.0 * scan().astype(np.float64))
        code, _, err = perceive(path)
        assert code in (1, 3) and "likely millimetres" in err and "--units mm" in err
        code, _, err = perceive(path, "--units", "mm", "--json", tmp_path / "s.json")
        assert code == 0, err
        assert counts(json.loads((tmp_path / "s.json").read_text())) == (3, 1)

    def test_centimetres(self, tmp_path: Path) -> None:
        path = write(tmp_path, "cm.npy", 100.0 * scan().astype(np.float64))
        code, _, err = perceive(path, "--units", "cm", "--json", tmp_path / "s.json")
        assert code == 0, err

    def test_unknown_unit(self, tmp_path: Path) -> None:
        code, _, err = perceive(write(tmp_path, "c.npy", scan()), "--units", "ft")
        assert code == 1 and "--units 'ft'" in err


class TestDensity:
    def test_cell_chosen_from_the_spacing_and_reported(self, tmp_path: Path) -> None:
        path = write(tmp_path, "sparse.npy", scan(spacing_m=0.05, hole_fraction=0.1))
        code, _, err = perceive(path, "--json", tmp_path / "s.json")
        assert code == 0, err
        d = json.loads((tmp_path / "s.json").read_text())["diagnostics"]
        assert 0.035 < d["spacing_m"] < 0.05
        assert d["cell_m"] in (0.05, 0.06) and d["close_radius_cells"] == 2
        assert d["voxel_m"] == 0.02 and d["empty_fraction"] <= 0.2
        assert counts(json.loads((tmp_path / "s.json").read_text())) == (3, 1)

    def test_cell_option(self, tmp_path: Path) -> None:
        path = write(tmp_path, "sparse.npy", scan(spacing_m=0.05))
        code, _, err = perceive(path, "--cell", "0.08", "--json", tmp_path / "s.json")
        assert code == 0, err
        assert json.loads((tmp_path / "s.json").read_text())["diagnostics"]["cell_m"] == 0.08

    def test_too_sparse_names_spacing_and_cell(self, tmp_path: Path) -> None:
        """The issue's first failure: a 2 cm grid on a scan with 10 cm between points drops
        every cell as an isolated island."""
        code, _, err = perceive(write(tmp_path, "sparse.npy", scan(spacing_m=0.1)),
                                "--cell", "0.02")
        assert code == 3
        assert "too sparse for the grid" in err and "between neighbours" in err
        assert "0.020 m grid cell" in err and "--cell" in err

    def test_sparse_even_for_the_coarsest_cell_warns(self, tmp_path: Path) -> None:
        code, _, err = perceive(write(tmp_path, "sparse.npy", scan(spacing_m=0.12)),
                                "--json", tmp_path / "s.json")
        assert code == 0 and "warning: the points are sparse for the grid" in err
        assert json.loads((tmp_path / "s.json").read_text())["diagnostics"]["cell_m"] == 0.08


class TestWidths:
    def test_min_width_names_the_estimate(self, tmp_path: Path) -> None:
        code, _, err = perceive(write(tmp_path, "c.npy", scan()), "--min-width", "0.8",
                                "--max-width", "1.2")
        assert code == 3
        assert "width test failed: the flange width estimate" in err and "0.8 m" in err

    def test_max_width_names_the_pairs_found(self, tmp_path: Path) -> None:
        code, _, err = perceive(write(tmp_path, "c.npy", scan()), "--max-width", "0.3")
        assert code == 3
        assert "width test failed: no bar-shaped strip" in err and "0.2-0.3 m apart" in err
        assert "the facing pairs found are" in err

    def test_bad_widths(self, tmp_path: Path) -> None:
        code, _, err = perceive(write(tmp_path, "c.npy", scan()), "--min-width", "0.5",
                                "--max-width", "0.4")
        assert code == 1 and "below max_width_m" in err


class TestPlanAndShow:
    def test_plan_from_a_given_pose(self, tmp_path: Path) -> None:
        structure = make_structure("L", seed=1)
        path = write(tmp_path, "L.npy", surface_scan(structure, spacing_m=0.02, seed=1))
        x, y, yaw = structure.view_pose
        res = RUN.invoke(app, ["plan", str(path), "--pose", str(x), str(y), str(yaw),
                               "--json", str(tmp_path / "plan.json")])
        assert res.exit_code == 0, res.stderr
        plan = json.loads((tmp_path / "plan.json").read_text())
        assert np.asarray(plan["path"])[0] == pytest.approx([x, y, yaw], abs=1e-6)

    def test_plan_takes_the_cloud_options(self, tmp_path: Path) -> None:
        path = write(tmp_path, "mm.npy", 1000.0 * scan("L", spacing_m=0.02).astype(np.float64))
        x, y, yaw = make_structure("L", seed=1).view_pose
        res = RUN.invoke(app, ["plan", str(path), "--units", "mm", "--pose", str(x), str(y),
                               str(yaw), "--z-range", "-1", "1", "--crop", "-5", "-5", "5", "5"])
        assert res.exit_code == 0, res.stderr

    def test_show_crops_as_perceive_does(self, tmp_path: Path) -> None:
        pts = np.vstack([scan("cross") + np.array([0, 0, 4.0 * k], dtype=np.float32)
                         for k in range(3)])
        path = write(tmp_path, "storeys.npy", pts)
        res = RUN.invoke(app, ["show", str(path), "--out", str(tmp_path / "top.png"),
                               "--z-range", "3.5", "4.5", "--crop", "-5", "-5", "5", "5"])
        assert res.exit_code == 0, res.stderr
        assert f"{len(pts) // 3} of {len(pts) // 3} finite points" in res.stdout
        res = RUN.invoke(app, ["show", str(path), "--out", str(tmp_path / "none.png"),
                               "--z-range", "100", "101"])
        assert res.exit_code == 1 and "inside the crop" in res.stderr
