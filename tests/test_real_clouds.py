"""Regression on real and realistically sparse clouds (issue 13 item 6); see tests/data/README.md.

- A real laser scan of a steel I-beam (fnoi/pc2beam, MIT): its dominant plane is the vertical
  web. Perceived in its own frame it used to give "2 bars, 1 junction" with no word of doubt.
- A stand-in for the real five-storey frame of issue 13 (which may not be redistributed):
  five levels of a grid at ~360 points per m^2. It used to fail with "too little steel", also
  on one level; in millimetres with "no dominant plane" and no hint at the units.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bridgenav import cloud
from bridgenav.cli import app
from bridgenav.sim.scan import surface_scan
from bridgenav.sim.structures import SteelStructure, make_structure

DATA = Path(__file__).parent / "data"
IBEAM = DATA / "pc2beam_test_points.npy"
RUN = CliRunner()


def run(*args: object) -> tuple[int, str, str]:
    res = RUN.invoke(app, [*map(str, args)])
    return res.exit_code, res.stdout, res.stderr


@pytest.fixture
def identity(tmp_path: Path) -> Path:
    path = tmp_path / "map_from_sensor.txt"
    np.savetxt(path, np.eye(4))
    return path


class TestIBeamScan:
    def test_the_file_is_the_documented_one(self) -> None:
        pts = np.load(IBEAM)
        assert pts.shape == (3907, 3) and pts.dtype == np.float32
        assert np.ptp(pts, axis=0) == pytest.approx([0.298, 1.196, 0.901], abs=0.002)

    def test_in_its_own_frame_the_web_draws_a_warning(self) -> None:
        code, _, err = run("perceive", IBEAM, "--json", "/dev/null")
        assert code == 0, err
        assert "warning: the steel plane is 89.7 deg from the cloud's z axis" in err

    def test_with_the_up_axis_known_the_web_is_refused(self, identity: Path) -> None:
        code, _, err = run("perceive", IBEAM, "--transform", identity)
        assert code == 3
        assert "89.7 deg from the up axis (z) of the given transform" in err
        assert "--any-plane" in err

    def test_any_plane_segments_the_web_and_says_it_is_small(self, identity: Path) -> None:
        code, out, err = run("perceive", IBEAM, "--transform", identity, "--any-plane",
                             "--json", "/dev/null")
        assert code == 0, err
        assert "2 bars, 1 junctions" in out
        assert "warning: every bar is shorter than the robot" in err


@cache
def storeys() -> tuple[SteelStructure, np.ndarray]:
    grid = make_structure("grid", seed=1)
    levels = [surface_scan(grid, spacing_m=0.053, hole_fraction=0.1, web_height_m=0.3, seed=k)
              + np.float32([0.0, 0.0, 4.1 * k]) for k in range(5)]
    return grid, np.vstack(levels)


class TestFiveStoreyFrame:
    def test_several_levels_are_listed(self, tmp_path: Path) -> None:
        path = tmp_path / "frame.npy"
        cloud.write(path, storeys()[1])
        code, _, err = run("perceive", path)
        assert code == 3
        assert "horizontal planes at z = -0.00, 4.10, 8.20, 12.30, 16.40 m" in err
        assert "--z-range" in err

    def test_in_millimetres_the_units_are_named(self, tmp_path: Path) -> None:
        path = tmp_path / "frame_mm.npy"
        cloud.write(path, 1000.0 * storeys()[1])
        code, _, err = run("perceive", path)
        assert code in (1, 3) and "likely millimetres" in err and "--units mm" in err

    def test_one_level_at_lidar_density(self, tmp_path: Path) -> None:
        grid, pts = storeys()
        path = tmp_path / "frame_mm.npy"
        cloud.write(path, 1000.0 * pts)
        out_json = tmp_path / "level.json"
        code, _, err = run("perceive", path, "--units", "mm", "--z-range", "8.0", "8.4",
                           "--json", out_json)
        assert code == 0, err
        record = json.loads(out_json.read_text())
        d = record["diagnostics"]
        assert 0.03 < d["spacing_m"] < 0.05 and d["cell_m"] == 0.06
        junctions = np.array([c["centroid"] for c in record["clusters"]
                              if c["kind"] == "junction"])
        found = sum(float(np.hypot(*(junctions - j.centre_xy).T).min()) < 0.1
                    for j in grid.junctions)
        # Measured: 12 of the 18 junctions within 10 cm (13 perceived). Issue 13 reports 14
        # of 16 on the real frame with a hand-set 5 cm cell; the bar is set at two thirds.
        assert found >= 12 and len(junctions) <= len(grid.junctions)
