"""The steel map: fusion (steel, observed empty, unknown), tiles, geometry, files."""

from __future__ import annotations

import math
import zipfile

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from bridgenav.errors import InvalidInputError
from bridgenav.steel_map import (
    NOT_STEEL,
    STEEL,
    UNKNOWN,
    SensorModel,
    StateGrid,
    SteelMap,
    SteelMapFormatError,
)

RES = 0.02
VIEW = np.array([[-0.5, -1.0], [2.5, -1.0], [2.5, 1.0], [-0.5, 1.0]])


def _samples(poly: shapely.Geometry, spacing_m: float, rng: np.random.Generator
             ) -> np.ndarray:
    """Jittered points filling ``poly`` about ``spacing_m`` apart (a frame's plane points)."""
    x0, y0, x1, y1 = poly.bounds
    g = np.mgrid[x0:x1:spacing_m, y0:y1:spacing_m].reshape(2, -1).T
    g = g + rng.uniform(0, spacing_m, g.shape)
    return g[shapely.contains_xy(poly, g[:, 0], g[:, 1])]


def _state_at(m: SteelMap, x: float, y: float) -> int:
    grid = m.states((x - 0.001, y - 0.001, x + 0.001, y + 0.001))
    xs, ys = grid.cell_centres()
    return int(grid.states[np.argmin(np.abs(ys - y)), np.argmin(np.abs(xs - x))])


class TestFuse:
    def test_steel_empty_and_unknown(self) -> None:
        m = SteelMap()
        bar = shapely.box(0.0, -0.25, 2.0, 0.25)
        r = m.fuse(_samples(bar, 0.01, np.random.default_rng(0)), VIEW)
        assert r.n_hit_cells == pytest.approx(100 * 26, abs=30)  # y edges cut cells in half
        assert _state_at(m, 1.0, 0.0) == STEEL
        assert _state_at(m, 1.0, 0.6) == NOT_STEEL       # in view, no steel: observed empty
        assert _state_at(m, 1.0, 1.5) == UNKNOWN         # outside the view: never seen
        assert _state_at(m, 3.0, 0.0) == UNKNOWN

    def test_without_view_nothing_is_marked_empty(self) -> None:
        m = SteelMap()
        m.fuse([[0.01, 0.01], [0.05, 0.01]], None)
        grid = m.states()
        assert (grid.states == NOT_STEEL).sum() == 0
        assert (grid.states == STEEL).sum() == 2

    def test_pose_places_the_frame(self) -> None:
        rng = np.random.default_rng(1)
        pts = _samples(shapely.box(0.3, -0.2, 1.5, 0.2), 0.01, rng)
        view = np.array([[0.0, -0.8], [1.8, -1.2], [1.8, 1.2], [0.0, 0.8]])
        pose = np.array([3.0, -1.0, 0.7])
        a, b = SteelMap(), SteelMap()
        a.fuse(pts, view, pose=pose)
        c, s = math.cos(0.7), math.sin(0.7)
        rot = np.array([[c, -s], [s, c]])
        b.fuse(pts @ rot.T + pose[:2], view @ rot.T + pose[:2])
        la, oa = a.logodds()
        lb, ob = b.logodds()
        assert oa == ob
        np.testing.assert_array_equal(la, lb)

    def test_evidence_accumulates_and_is_clamped(self) -> None:
        model = SensorModel()
        m = SteelMap(model=model)
        cell = np.array([[0.51, 0.51]])
        view = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
        m.fuse(cell, view)            # +0.85: steel
        assert _state_at(m, 0.51, 0.51) == STEEL
        m.fuse(np.empty((0, 2)), view)
        m.fuse(np.empty((0, 2)), view)  # +0.85 - 0.8 = 0.05: the evidence cancels
        assert _state_at(m, 0.51, 0.51) == UNKNOWN
        for _ in range(40):
            m.fuse(cell, view)
        lo, _ = m.logodds()
        assert lo.max() == pytest.approx(model.clamp_logodds)
        assert lo.min() == pytest.approx(-model.clamp_logodds)
        # a clamped cell is outvoted by a bounded number of contrary frames
        n = math.ceil((model.clamp_logodds + model.threshold_logodds) / -model.miss_logodds)
        for _ in range(n):
            m.fuse(np.empty((0, 2)), view)
        assert _state_at(m, 0.51, 0.51) == NOT_STEEL

    def test_min_points_ignores_a_lone_return(self) -> None:
        m = SteelMap()
        m.fuse([[0.011, 0.011], [0.012, 0.013], [0.5, 0.5]], VIEW, min_points=2)
        assert _state_at(m, 0.01, 0.01) == STEEL
        assert _state_at(m, 0.5, 0.5) == NOT_STEEL

    def test_changed_counts_state_changes(self) -> None:
        m = SteelMap()
        first = m.fuse([[0.01, 0.01]], VIEW)
        assert first.n_changed == first.n_hit_cells + first.n_miss_cells
        assert m.fuse([[0.01, 0.01]], VIEW).n_changed == 0

    def test_sparse_tiles(self) -> None:
        m = SteelMap(resolution_m=RES, tile_cells=64)
        view = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
        m.fuse(np.empty((0, 2)), view)
        m.fuse(np.empty((0, 2)), view + np.array([40.0, 30.0]))  # far: a few tiles, not a box
        assert m.n_tiles == 1 + 4  # the far square straddles two tiles each way
        assert m.memory_bytes == 5 * 64 * 64 * 4
        assert m.frames_fused == 2

    @settings(max_examples=25, deadline=None)
    @given(seed=st.integers(0, 10_000), tile=st.sampled_from([8, 13, 64]))
    def test_tiling_does_not_change_the_cells(self, seed: int, tile: int) -> None:
        rng = np.random.default_rng(seed)
        ref, tiled = SteelMap(tile_cells=256), SteelMap(tile_cells=tile)
        for _ in range(3):
            c = rng.uniform(-3, 3, 2)
            view = c + rng.uniform(-1.5, 1.5, (3, 2)) @ np.diag([1.0, 1.0])
            if shapely.Polygon(view).area < 1e-3:
                continue
            pts = c + rng.uniform(-1.0, 1.0, (200, 2))
            for m in (ref, tiled):
                m.fuse(pts, view)
        if ref.n_tiles == 0:
            return
        x0, y0 = -6.0, -6.0
        a, _ = ref.logodds((x0, y0, 6.0, 6.0))
        b, _ = tiled.logodds((x0, y0, 6.0, 6.0))
        np.testing.assert_array_equal(a, b)

    @pytest.mark.parametrize(("steel", "view", "pose", "match"), [
        ([[0, 0, 0]], None, None, "steel_xy"),
        ([[np.nan, 0]], None, None, "NaN"),
        ([[0, 0]], [[0, 0], [1, 0]], None, "view_xy"),
        ([[0, 0]], [[0, 0], [1, 1], [0, 1], [1, 0]], None, "valid polygon"),
        ([[0, 0], [80, 0]], None, None, "spans"),
        ([[0, 0]], None, [0, 0], "pose"),
    ])
    def test_bad_input(self, steel, view, pose, match: str) -> None:
        with pytest.raises(InvalidInputError, match=match):
            SteelMap().fuse(steel, view, pose=pose)
        with pytest.raises(InvalidInputError, match="min_points"):
            SteelMap().fuse([[0, 0]], None, min_points=0)

    @pytest.mark.parametrize("kwargs", [{"resolution_m": 0.0}, {"resolution_m": 2.0},
                                        {"tile_cells": 4}, {"tile_cells": 64.0}])
    def test_bad_construction(self, kwargs) -> None:
        with pytest.raises(InvalidInputError):
            SteelMap(**kwargs)

    def test_bad_model(self) -> None:
        with pytest.raises(InvalidInputError, match="SensorModel"):
            SensorModel(hit_logodds=-1.0)


class TestGeometry:
    @pytest.mark.parametrize("angle_deg", [0.0, 17.0, 45.0])
    def test_outline_within_a_cell_of_the_truth(self, angle_deg: float) -> None:
        rng = np.random.default_rng(3)
        truth = shapely.affinity.rotate(
            shapely.union_all([shapely.box(0.0, -0.3, 3.0, 0.3), shapely.box(1.2, -1.5, 1.8, 1.5)]),
            angle_deg, origin=(1.5, 0.0))
        view = truth.buffer(0.8, join_style="mitre").envelope
        m = SteelMap()
        for _ in range(5):
            m.fuse(_samples(truth, 0.01, rng), np.asarray(view.exterior.coords)[:-1])
        steel = m.steel_geometry()
        # mean distance between the outlines: the symmetric difference over the perimeter
        mean_offset = steel.symmetric_difference(truth).area / truth.length
        assert mean_offset < 0.5 * RES
        assert (steel.area - truth.area) / truth.length > -0.1 * RES  # never much inside
        assert shapely.hausdorff_distance(steel.boundary, truth.boundary) < 1.5 * RES
        assert m.known_geometry().area == pytest.approx(view.area, rel=0.02)

    def test_unknown_stays_out_of_the_steel(self) -> None:
        m = SteelMap()
        pts = _samples(shapely.box(0, -0.25, 2, 0.25), 0.01, np.random.default_rng(4))
        m.fuse(pts, None)  # steel with no view: bordered by unknown, not by empty
        steel = m.steel_geometry()
        # a half-covered edge cell holds points, so the outline may reach one cell out
        assert steel.within(shapely.box(0, -0.25, 2, 0.25).buffer(RES))
        assert steel.area > 0.95

    def test_empty_map(self) -> None:
        m = SteelMap()
        assert m.steel_geometry().is_empty
        assert m.known_geometry().is_empty
        assert m.states().states.shape == (0, 0)
        assert m.cell_bounds() is None

    def test_from_states_round_trip(self) -> None:
        m = SteelMap()
        pts = _samples(shapely.box(0, -0.25, 2, 0.25), 0.01, np.random.default_rng(5))
        m.fuse(pts, VIEW)
        grid = m.states()
        back = SteelMap.from_states(grid)
        np.testing.assert_array_equal(back.states().states, grid.states)
        assert back.states().origin_xy_m == grid.origin_xy_m
        assert back.steel_geometry().symmetric_difference(m.steel_geometry()).area < 0.01

    def test_from_states_off_lattice(self) -> None:
        grid = StateGrid(np.zeros((2, 2), np.uint8), (0.005, 0.0), RES)
        with pytest.raises(InvalidInputError, match="multiple"):
            SteelMap.from_states(grid)

    def test_bad_state_grid(self) -> None:
        with pytest.raises(InvalidInputError, match="0, 1, 2"):
            StateGrid(np.full((2, 2), 3, np.uint8), (0.0, 0.0), RES)


class TestFiles:
    def _map(self) -> SteelMap:
        m = SteelMap(tile_cells=32)
        rng = np.random.default_rng(6)
        for k in range(3):
            pts = _samples(shapely.box(0, -0.25, 2, 0.25), 0.01, rng)
            m.fuse(pts, VIEW + np.array([k * 0.5, 0.0]))
        return m

    def test_round_trip(self, tmp_path) -> None:
        m = self._map()
        m.save(tmp_path / "m.map")
        back = SteelMap.load(tmp_path / "m.map")
        a, oa = m.logodds()
        b, ob = back.logodds()
        np.testing.assert_array_equal(a, b)
        assert oa == ob
        assert (back.resolution_m, back.tile_cells, back.model, back.frames_fused) == \
            (m.resolution_m, m.tile_cells, m.model, m.frames_fused)
        assert [p.name for p in tmp_path.iterdir()] == ["m.map"]   # no temporary left

    def test_empty_round_trip(self, tmp_path) -> None:
        SteelMap().save(tmp_path / "e.map")
        assert SteelMap.load(tmp_path / "e.map").n_tiles == 0

    def test_not_a_map(self, tmp_path) -> None:
        (tmp_path / "x.map").write_bytes(b"hello world")
        with pytest.raises(SteelMapFormatError, match="not a steel map"):
            SteelMap.load(tmp_path / "x.map")

    def test_truncated(self, tmp_path) -> None:
        self._map().save(tmp_path / "m.map")
        data = (tmp_path / "m.map").read_bytes()
        (tmp_path / "t.map").write_bytes(data[: len(data) // 2])
        with pytest.raises(SteelMapFormatError, match="corrupt"):
            SteelMap.load(tmp_path / "t.map")

    def test_flipped_byte(self, tmp_path) -> None:
        self._map().save(tmp_path / "m.map")
        data = bytearray((tmp_path / "m.map").read_bytes())
        with zipfile.ZipFile(tmp_path / "m.map") as z:
            info = z.getinfo("tiles.npy")
        data[info.header_offset + 30 + len(info.filename) + info.compress_size // 2] ^= 0xFF
        (tmp_path / "f.map").write_bytes(bytes(data))
        with pytest.raises(SteelMapFormatError, match="corrupt"):
            SteelMap.load(tmp_path / "f.map")

    @pytest.mark.parametrize(("change", "match"), [
        ({"format": np.array("other")}, "not a"),
        ({"version": np.array(9)}, "version"),
        ({"params": np.array([0.02, 1.0])}, "params"),
        ({"tile_index": np.zeros((1, 3), np.int64)}, "do not match"),
        ({"tiles": np.full((1, 32, 32), 9.0, np.float32),
          "tile_index": np.zeros((1, 2), np.int64)}, "clamp"),
        ({"params": np.array([0.02, -1.0, -0.4, 4.0, 0.4])}, "SensorModel"),
    ])
    def test_bad_contents(self, tmp_path, change, match: str) -> None:
        self._map().save(tmp_path / "m.map")
        with np.load(tmp_path / "m.map") as z:
            arrays = {k: z[k] for k in z.files}
        arrays.update(change)
        with open(tmp_path / "b.map", "wb") as f:
            np.savez(f, **arrays)
        with pytest.raises(SteelMapFormatError, match=match):
            SteelMap.load(tmp_path / "b.map")

    def test_missing_array(self, tmp_path) -> None:
        with open(tmp_path / "b.map", "wb") as f:
            np.savez(f, format=np.array("bridgenav.steel_map"))
        with pytest.raises(SteelMapFormatError, match="lacks"):
            SteelMap.load(tmp_path / "b.map")
