"""`bridgenav map build` and `bridgenav map show` (typer's CliRunner)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bridgenav.cli import app
from bridgenav.steel_map import NOT_STEEL, STEEL, SteelMap

POSES = [(0.3, 0.0, 0.0), (0.6, 0.0, 0.0), (0.9, 0.02, 0.05)]


@pytest.fixture(scope="module")
def frames(tmp_path_factory: pytest.TempPathFactory) -> list[tuple[Path, Path]]:
    d = tmp_path_factory.mktemp("frames")
    out = []
    for k, (x, y, yaw) in enumerate(POSES):
        cloud, truth = d / f"f{k}.npy", d / f"f{k}.json"
        r = CliRunner().invoke(app, ["synth", "truss", "--pose",
                                     f"{x},{y},{yaw}", "--out", str(cloud),
                                     "--truth", str(truth)])
        assert r.exit_code == 0, r.output
        out.append((cloud, truth))
    return out


def _args(frames: list[tuple[Path, Path]]) -> list[str]:
    return [str(c) for c, _ in frames] + [a for _, t in frames for a in ("--truth", str(t))]


class TestBuild:
    def test_registers_frames_whose_odometry_is_off(self, frames, tmp_path: Path) -> None:
        # the last frame's recorded pose is off by (3 cm, -2 cm): registration finds it
        shifted = tmp_path / "shifted.json"
        record = json.loads(frames[2][1].read_text())
        record["frame"]["pose"] = [POSES[2][0] + 0.03, POSES[2][1] - 0.02, POSES[2][2]]
        shifted.write_text(json.dumps(record))
        args = _args([*frames[:2], (frames[2][0], shifted)])
        out, traj = tmp_path / "m.npz", tmp_path / "t.json"
        r = CliRunner().invoke(app, ["map", "build", *args, "--out", str(out),
                                     "--trajectory", str(traj)])
        assert r.exit_code == 0, r.output
        assert "3 of 3 frames registered" in r.output
        rows = json.loads(traj.read_text())["frames"]
        assert [row["mode"] for row in rows] == ["registered"] * 3
        last = np.array(rows[-1]["pose"])
        assert np.hypot(*(last[:2] - POSES[2][:2])) < 0.01
        m = SteelMap.load(out)
        assert m.frames_fused == 3
        assert (m.states().states == STEEL).sum() > 1000

    def test_no_register_fuses_at_the_given_poses(self, frames, tmp_path: Path) -> None:
        out, traj = tmp_path / "m.npz", tmp_path / "t.json"
        r = CliRunner().invoke(app, ["map", "build", *_args(frames), "--out", str(out),
                                     "--trajectory", str(traj), "--no-register"])
        assert r.exit_code == 0, r.output
        rows = json.loads(traj.read_text())["frames"]
        assert [row["pose"] for row in rows] == [list(p) for p in POSES]

    def test_one_truth_per_cloud(self, frames, tmp_path: Path) -> None:
        r = CliRunner().invoke(app, ["map", "build", str(frames[0][0]), str(frames[1][0]),
                                     "--truth", str(frames[0][1]), "--out",
                                     str(tmp_path / "m.npz")])
        assert r.exit_code == 1
        assert "one --truth per cloud" in r.output

    def test_a_truth_without_a_camera(self, frames, tmp_path: Path) -> None:
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps({"frame": {"pose": [0, 0, 0]}}))
        r = CliRunner().invoke(app, ["map", "build", str(frames[0][0]), "--truth", str(bad),
                                     "--out", str(tmp_path / "m.npz")])
        assert r.exit_code == 1
        assert "no usable frame pose" in r.output


class TestShow:
    def test_draws_three_states_and_the_trajectory(self, frames, tmp_path: Path) -> None:
        out, traj = tmp_path / "m.npz", tmp_path / "t.json"
        assert CliRunner().invoke(app, ["map", "build", *_args(frames), "--out", str(out),
                                        "--trajectory", str(traj)]).exit_code == 0
        png = tmp_path / "m.png"
        r = CliRunner().invoke(app, ["map", "show", str(out), "--out", str(png),
                                     "--trajectory", str(traj)])
        assert r.exit_code == 0, r.output
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        counts = SteelMap.load(out).states().states
        assert f"'steel': {(counts == STEEL).sum()}" in r.output
        assert f"'not steel': {(counts == NOT_STEEL).sum()}" in r.output

    def test_a_corrupt_map(self, tmp_path: Path) -> None:
        bad = tmp_path / "bad.npz"
        bad.write_bytes(b"not a map at all")
        r = CliRunner().invoke(app, ["map", "show", str(bad), "--out", str(tmp_path / "x.png")])
        assert r.exit_code == 1
        assert "not a steel map" in r.output

    def test_an_empty_map(self, tmp_path: Path) -> None:
        SteelMap().save(tmp_path / "e.npz")
        r = CliRunner().invoke(app, ["map", "show", str(tmp_path / "e.npz"), "--out",
                                     str(tmp_path / "x.png")])
        assert r.exit_code == 1
        assert "empty map" in r.output
