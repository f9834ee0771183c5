"""Tests of bridgenav.preprocess: each step on constructed inputs, the pipeline, bad input."""

from __future__ import annotations

import importlib.util
import math

import numpy as np
import pytest

from bridgenav.errors import InvalidInputError, NoPlaneError
from bridgenav.preprocess import (
    PreprocessConfig,
    crop_box,
    fit_plane,
    preprocess,
    remove_statistical_outliers,
    voxel_downsample,
)
from bridgenav.transform import Transform, rotation_from_rpy


def tilted_plane(
    n: int, *, tilt_deg: float, azimuth_deg: float, offset_m: float, noise_m: float,
    outlier_fraction: float, seed: int, half_size_m: float = 1.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Points of a noisy square plane with the given normal, plus uniform outliers around it.

    Returns the (n, 3) points (shuffled) and the true unit normal.
    """  # fmt: skip
    rng = np.random.default_rng(seed)
    t, a = math.radians(tilt_deg), math.radians(azimuth_deg)
    normal = np.array([math.sin(t) * math.cos(a), math.sin(t) * math.sin(a), math.cos(t)])
    u = np.cross(normal, [0.0, 0.0, 1.0] if abs(normal[2]) < 0.9 else [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    n_out = round(n * outlier_fraction)
    st = rng.uniform(-half_size_m, half_size_m, (n - n_out, 2))
    height = offset_m + rng.normal(0, noise_m, (n - n_out, 1))
    on = st[:, :1] * u + st[:, 1:] * v + height * normal
    out = rng.uniform(-half_size_m, half_size_m, (n_out, 3)) + offset_m * normal
    pts = np.vstack([on, out])
    return pts[rng.permutation(n)], normal


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, abs(float(a @ b)))))


# -------------------------------------------------------------------------------------- steps


class TestFitPlane:
    @pytest.mark.parametrize("seed", range(5))
    @pytest.mark.parametrize(("tilt", "azimuth"), [(0, 0), (12, 40), (35, 200), (60, 300),
                                                   (80, 90), (90, 10)])  # fmt: skip
    def test_recovers_a_tilted_noisy_plane_with_30_percent_outliers(self, seed, tilt, azimuth):
        pts, normal = tilted_plane(6000, tilt_deg=tilt, azimuth_deg=azimuth, offset_m=0.4,
                                   noise_m=0.004, outlier_fraction=0.3, seed=seed)  # fmt: skip
        fit = fit_plane(pts, seed=seed)
        assert angle_deg(fit.plane.normal, normal) < 1.0
        true_offset = 0.4 * math.copysign(1.0, normal @ fit.plane.normal)
        assert fit.plane.offset_m == pytest.approx(true_offset, abs=0.005)
        assert fit.plane.n_inliers >= 0.7 * 6000 * 0.95  # the plane's points, nearly all
        assert fit.plane.rms_m < 0.008
        assert np.linalg.norm(fit.plane.normal) == pytest.approx(1.0)

    @pytest.mark.parametrize("seed", range(10))
    def test_finds_a_plane_holding_a_quarter_of_the_points(self, seed):
        pts, normal = tilted_plane(4000, tilt_deg=40, azimuth_deg=120, offset_m=0.2,
                                   noise_m=0.003, outlier_fraction=0.75, seed=seed)  # fmt: skip
        fit = fit_plane(pts, seed=seed)
        assert angle_deg(fit.plane.normal, normal) < 1.0
        assert fit.plane.n_inliers >= 1000

    def test_normal_points_up(self):
        pts, normal = tilted_plane(2000, tilt_deg=30, azimuth_deg=0, offset_m=-1.0,
                                   noise_m=0.001, outlier_fraction=0.0, seed=1)  # fmt: skip
        fit = fit_plane(pts)
        assert fit.plane.normal[2] > 0 and fit.plane.tilt_deg == pytest.approx(30, abs=0.5)
        assert angle_deg(fit.plane.normal, normal) < 0.5
        assert fit.plane.offset_m == pytest.approx(-1.0, abs=0.002)

    def test_same_seed_same_plane(self):
        pts, _ = tilted_plane(3000, tilt_deg=20, azimuth_deg=10, offset_m=0.0, noise_m=0.01,
                              outlier_fraction=0.3, seed=4)  # fmt: skip
        a, b = fit_plane(pts, seed=7), fit_plane(pts, seed=7)
        np.testing.assert_array_equal(a.plane.normal, b.plane.normal)
        np.testing.assert_array_equal(a.inliers, b.inliers)

    def test_inliers_are_the_points_within_the_distance(self):
        pts, _ = tilted_plane(3000, tilt_deg=5, azimuth_deg=0, offset_m=0.0, noise_m=0.003,
                              outlier_fraction=0.3, seed=2)  # fmt: skip
        fit = fit_plane(pts, distance_m=0.01)
        np.testing.assert_array_equal(fit.inliers, np.abs(fit.plane.distance_m(pts)) <= 0.01)
        assert fit.inlier_fraction == pytest.approx(fit.plane.n_inliers / 3000)

    def test_picks_the_larger_of_two_planes(self):
        big, n_big = tilted_plane(3000, tilt_deg=0, azimuth_deg=0, offset_m=0.0, noise_m=0.002,
                                  outlier_fraction=0.0, seed=0)  # fmt: skip
        wall, _ = tilted_plane(1500, tilt_deg=90, azimuth_deg=0, offset_m=0.5, noise_m=0.002,
                               outlier_fraction=0.0, seed=1)  # fmt: skip
        fit = fit_plane(np.vstack([big, wall]))
        assert angle_deg(fit.plane.normal, n_big) < 0.5

    def test_isotropic_noise_ball_has_no_plane(self):
        rng = np.random.default_rng(0)
        ball = rng.normal(size=(5000, 3))
        ball /= np.linalg.norm(ball, axis=1, keepdims=True)
        ball *= rng.uniform(0, 1, (5000, 1)) ** (1 / 3) * 0.5  # uniform in a 0.5 m ball
        with pytest.raises(NoPlaneError, match="no dominant plane"):
            fit_plane(ball)

    def test_a_plane_holding_too_few_points(self):
        # 25 % of the points on a plane: found with min_fraction 0.2, refused with 0.3
        pts, _ = tilted_plane(4000, tilt_deg=10, azimuth_deg=0, offset_m=0.0, noise_m=0.002,
                              outlier_fraction=0.75, seed=3)  # fmt: skip
        with pytest.raises(NoPlaneError, match=r"holds \d+ of 4000 points"):
            fit_plane(pts, min_fraction=0.3)
        assert fit_plane(pts, min_fraction=0.2).plane.tilt_deg == pytest.approx(10, abs=0.5)

    def test_collinear_points(self):
        line = np.outer(np.linspace(0, 1, 200), [1.0, 2.0, 3.0])
        with pytest.raises(NoPlaneError, match="collinear"):
            fit_plane(line)

    def test_too_few_points(self):
        with pytest.raises(NoPlaneError, match="a plane needs at least 50"):
            fit_plane(np.random.default_rng(0).random((20, 3)))

    @pytest.mark.parametrize(
        ("kwargs", "match"),
        [
            ({"distance_m": 0.0}, "distance_m"),
            ({"hypotheses": 0}, "hypotheses"),
            ({"min_fraction": 1.5}, "min_fraction"),
            ({"min_points": 2}, "min_points"),
        ],
    )
    def test_bad_options(self, kwargs, match):
        with pytest.raises(InvalidInputError, match=match):
            fit_plane(np.random.default_rng(0).random((100, 3)), **kwargs)

    def test_nan_is_rejected(self):
        pts = np.random.default_rng(0).random((100, 3))
        pts[3, 1] = np.nan
        with pytest.raises(InvalidInputError, match="1 points with NaN or Inf"):
            fit_plane(pts)


class TestVoxelDownsample:
    def test_known_counts_and_centroids(self):
        v = 0.1  # voxel (i, j, k) spans [i - 1/2, i + 1/2) * v
        pts = np.array(
            [
                [0.01, 0.02, 0.00], [-0.03, 0.04, 0.02], [0.04, -0.04, -0.04],  # voxel (0,0,0)
                [0.21, 0.00, 0.00], [0.19, 0.02, 0.00],                       # voxel (2,0,0)
                [0.00, 0.00, 1.00],                                           # voxel (0,0,10)
            ]
        )  # fmt: skip
        g = voxel_downsample(pts, voxel_m=v)
        got = {tuple(np.round(p, 6)): int(c) for p, c in zip(g.points, g.counts, strict=True)}
        assert got == {(round(0.02 / 3, 6), round(0.02 / 3, 6), round(-0.02 / 3, 6)): 3,
                       (0.2, 0.01, 0.0): 2, (0.0, 0.0, 1.0): 1}  # fmt: skip
        assert g.counts.sum() == len(pts)

    def test_grid_is_centred_on_the_origin(self):
        g = voxel_downsample([[0.0099, 0, 0], [-0.0099, 0, 0], [0.0101, 0, 0]], voxel_m=0.02)
        assert sorted(g.counts.tolist()) == [1, 2]
        # A level plane at z = 0 with a few mm of noise stays in one layer of voxels
        # (a grid with a boundary at z = 0 would split it into two).
        rng = np.random.default_rng(0)
        xy = rng.uniform(0.01, 0.99, (60000, 2))  # voxels 1..49 in x and y
        plane = np.column_stack([xy, rng.normal(0, 0.0015, 60000)])
        assert len(voxel_downsample(plane, voxel_m=0.02).points) == 49 * 49

    def test_matches_a_reference_on_random_input(self):
        rng = np.random.default_rng(1)
        pts = rng.uniform(-2, 2, (20000, 3)).astype(np.float32)
        g = voxel_downsample(pts, voxel_m=0.25)
        keys = np.floor(pts.astype(np.float64) / 0.25 + 0.5).astype(np.int64)
        uniq, inv, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
        ref = np.stack([np.bincount(inv.ravel(), weights=pts[:, i]) for i in range(3)], 1)
        ref /= counts[:, None]
        order_got = np.lexsort(np.floor(g.points / 0.25 + 0.5).T)
        order_ref = np.lexsort(uniq.T)
        np.testing.assert_allclose(g.points[order_got], ref[order_ref], atol=1e-6)
        np.testing.assert_array_equal(g.counts[order_got], counts[order_ref])

    def test_wide_extent_uses_64_bit_keys(self):
        # 2 km at 1 cm: 2e5 cells per axis, 8e15 keys, so four 16-bit radix passes.
        pts = np.array([[0.0, 0.0, 0.0], [2000.0, 2000.0, 2000.0], [0.001, 0.0, 0.0],
                        [2000.001, 2000.0, 2000.0], [1000.0, 0.0, 2000.0]])  # fmt: skip
        g = voxel_downsample(pts, voxel_m=0.01)
        assert sorted(g.counts.tolist()) == [1, 2, 2]
        assert len(g.points) == 3

    def test_input_order_does_not_matter(self):
        # Grouped by voxel (as a depth image in pixel order mostly is), runs of equal keys
        # are merged before sorting; shuffled, every point's key is sorted. Same result.
        rng = np.random.default_rng(2)
        pts = rng.uniform(0, 1, (5000, 3))
        pts = pts[np.lexsort(np.floor(pts / 0.1 + 0.5).T)]
        a = voxel_downsample(pts, voxel_m=0.1)
        b = voxel_downsample(pts[rng.permutation(5000)], voxel_m=0.1)
        np.testing.assert_allclose(a.points, b.points, atol=1e-12)
        np.testing.assert_array_equal(a.counts, b.counts)

    def test_extent_too_large(self):
        with pytest.raises(InvalidInputError, match="too many"):
            voxel_downsample([[0, 0, 0], [1e9, 1e9, 1e9]], voxel_m=0.001)

    def test_bad_input(self):
        with pytest.raises(InvalidInputError, match="voxel_m"):
            voxel_downsample([[0, 0, 0]], voxel_m=-1.0)
        with pytest.raises(InvalidInputError, match="NaN"):
            voxel_downsample([[0, 0, np.nan]], voxel_m=0.1)
        with pytest.raises(InvalidInputError, match="empty"):
            voxel_downsample(np.empty((0, 3)), voxel_m=0.1)


class TestStatisticalOutliers:
    def test_isolated_points_are_the_outliers(self):
        grid = np.stack(np.meshgrid(np.arange(20), np.arange(20), [0.0]), -1).reshape(-1, 3)
        grid = grid * 0.02
        far = np.array([[1.0, 1.0, 1.0], [-1.0, 0.2, 0.0], [0.2, 0.2, 0.5]])
        f = remove_statistical_outliers(np.vstack([grid, far]), neighbours=8, std_ratio=2.0)
        assert f.n_outliers == 3
        assert not f.inliers[-3:].any() and f.inliers[:-3].all()

    def test_matches_brute_force(self):
        rng = np.random.default_rng(0)
        pts = rng.normal(size=(300, 3))
        d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
        mean_k = np.sort(d, axis=1)[:, 1:7].mean(axis=1)
        thr = mean_k.mean() + 1.5 * mean_k.std()
        f = remove_statistical_outliers(pts, neighbours=6, std_ratio=1.5)
        np.testing.assert_allclose(f.mean_distance_m, mean_k)
        assert f.threshold_m == pytest.approx(thr)
        np.testing.assert_array_equal(f.inliers, mean_k <= thr)

    def test_bad_input(self):
        with pytest.raises(InvalidInputError, match="needs more than 5 points"):
            remove_statistical_outliers(np.zeros((5, 3)), neighbours=8)
        with pytest.raises(InvalidInputError, match="std_ratio"):
            remove_statistical_outliers(np.zeros((50, 3)), std_ratio=0)


class TestCropBox:
    def test_bounds_are_inclusive_and_nan_is_outside(self):
        pts = [[0, 0, 0], [1, 1, 1], [1.01, 0, 0], [np.nan, 0, 0], [0, 0, -5]]
        got = crop_box(pts, min_m=(-1, -1, -1), max_m=(1, 1, 1))
        assert got.tolist() == [True, True, False, False, False]

    def test_open_sides(self):
        pts = [[100, -100, 0], [0, 0, 2], [0, np.nan, 0]]
        got = crop_box(pts, min_m=(-np.inf, -np.inf, -1), max_m=(np.inf, np.inf, 1))
        assert got.tolist() == [True, False, False]

    def test_bad_box(self):
        with pytest.raises(InvalidInputError, match="exceeds max"):
            crop_box([[0, 0, 0]], min_m=(1, 0, 0), max_m=(0, 1, 1))
        with pytest.raises(InvalidInputError, match="3 numbers"):
            crop_box([[0, 0, 0]], min_m=(0, 0), max_m=(1, 1))


# ----------------------------------------------------------------------------------- pipeline


def flat_cloud(n: int = 40000, *, seed: int = 0, noise_m: float = 0.002) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xy = rng.uniform([0.3, -1.0], [2.3, 1.0], (n, 2))
    return np.column_stack([xy, rng.normal(0, noise_m, n)])


class TestPreprocess:
    def test_level_plane_gives_x_y_exactly(self):
        out = preprocess(flat_cloud())
        assert out.level
        np.testing.assert_array_equal(out.T_plane_target.rotation, np.eye(3))
        np.testing.assert_array_equal(out.T_plane_target.translation, np.zeros(3))
        np.testing.assert_array_equal(out.xy, out.points[:, :2])
        assert out.xy.dtype == np.float64 and out.xy.shape[1] == 2
        assert out.plane.tilt_deg < 0.2 and abs(out.plane.offset_m) < 0.001

    def test_camera_frame_through_the_transform(self):
        base = flat_cloud(seed=1).astype(np.float64)
        # camera 1.2 m up, pitched 50 degrees down, yawed a little: base_link <- camera
        t_base_cam = Transform(rotation_from_rpy(-math.pi / 2 - math.radians(50), 0.0, -0.3),
                               [0.1, 0.05, 1.2])  # fmt: skip
        cam = t_base_cam.inverse().apply(base).astype(np.float32)
        out = preprocess(cam, transform=t_base_cam)
        assert out.level
        np.testing.assert_array_equal(out.xy, out.points[:, :2])
        # the 2-D cloud covers the true rectangle, to within a voxel
        assert out.xy.min(axis=0) == pytest.approx([0.3, -1.0], abs=0.02)
        assert out.xy.max(axis=0) == pytest.approx([2.3, 1.0], abs=0.02)
        # without the transform the plane is found in the camera frame, tilted
        raw = preprocess(cam)
        assert not raw.level and raw.plane.tilt_deg > 30

    def test_tilted_plane_maps_back(self):
        pts, normal = tilted_plane(40000, tilt_deg=25, azimuth_deg=30, offset_m=0.7,
                                   noise_m=0.002, outlier_fraction=0.0, seed=5)  # fmt: skip
        out = preprocess(pts)
        assert not out.level
        assert angle_deg(out.plane.normal, normal) < 0.3
        on_plane = out.to_target(out.xy)
        # to_target puts each 2-D point on the plane, at the foot of its 3-D point
        np.testing.assert_allclose(out.plane.distance_m(on_plane), 0.0, atol=1e-9)
        foot = out.points - out.plane.distance_m(out.points)[:, None] * out.plane.normal
        np.testing.assert_allclose(on_plane, foot, atol=1e-9)
        # the plane frame is rigid: 2-D distances equal in-plane 3-D distances
        i, j = np.arange(0, len(foot) - 1, 97), np.arange(1, len(foot), 97)
        d2 = np.linalg.norm(out.xy[i] - out.xy[j], axis=1)
        np.testing.assert_allclose(d2, np.linalg.norm(foot[i] - foot[j], axis=1), atol=1e-9)
        # the rotation is the smallest one: the in-plane axis perpendicular to the tilt
        # (horizontal, along normal x z) is kept
        axis = np.cross(out.plane.normal, [0, 0, 1.0])
        axis /= np.linalg.norm(axis)
        np.testing.assert_allclose(out.T_plane_target.rotation @ axis, axis, atol=1e-12)

    def test_horizontal_plane_away_from_z0_is_shifted_not_level(self):
        pts = flat_cloud(seed=2) + np.array([0.0, 0.0, 0.3])
        out = preprocess(pts)
        assert not out.level
        assert out.plane.offset_m == pytest.approx(0.3, abs=0.002)
        np.testing.assert_allclose(out.T_plane_target.apply(out.points)[:, 2],
                                   out.plane.distance_m(out.points), atol=1e-9)  # fmt: skip

    def test_counts_of_what_was_removed(self):
        rng = np.random.default_rng(7)
        plane = flat_cloud(30000, seed=7)
        nan = np.full((123, 3), np.nan)
        inf = np.array([[np.inf, 0, 0], [0, -np.inf, 0]])
        far = rng.uniform(5, 6, (40, 3))  # outside the crop box
        stray = np.array([[1.0, 0.0, 0.6], [1.5, 0.5, -0.7], [2.0, -0.5, 0.9]])  # isolated
        shelf = np.column_stack([rng.uniform(0.5, 0.7, (3000, 2)), np.full(3000, 0.25)])
        pts = np.vstack([plane, nan, inf, far, stray, shelf])[rng.permutation(33168)]
        cfg = PreprocessConfig(crop_min_m=(-3, -3, -1), crop_max_m=(3, 3, 1))
        out = preprocess(pts, config=cfg)
        r = out.removed
        assert out.n_input == len(pts) == 33168
        assert r.non_finite == 125
        assert r.cropped == 40
        assert r.outliers >= 3  # the strays (a few shelf-edge voxels may go too)
        assert r.off_plane > 0.9 * 100  # the shelf's 10 x 10 voxels
        assert r.voxel_merged == 30000 + 3 + 3000 - (r.outliers + r.off_plane + len(out.xy))
        assert out.n_input - r.total == len(out.xy)
        assert np.abs(out.points[:, 2]).max() <= 0.021
        assert out.durations.total_s > 0

    def test_same_input_same_result(self):
        pts = flat_cloud(seed=3)
        a, b = preprocess(pts), preprocess(pts)
        np.testing.assert_array_equal(a.xy, b.xy)
        assert a.removed == b.removed and a.plane.n_inliers == b.plane.n_inliers

    def test_results_are_read_only(self):
        out = preprocess(flat_cloud(seed=4))
        with pytest.raises(ValueError, match="read-only"):
            out.xy[0, 0] = 1.0

    @pytest.mark.parametrize(
        ("points", "error", "match"),
        [
            (np.empty((0, 3)), InvalidInputError, r"empty cloud \(0 points\)"),
            (np.zeros((10, 2)), InvalidInputError, r"shape \(N, 3\), got \(10, 2\)"),
            (np.zeros((10, 4)), InvalidInputError, r"points\[:, :3\]"),
            (np.zeros(3), InvalidInputError, r"got \(3,\)"),
            (np.full((10, 3), np.nan), InvalidInputError, "every one of the 10 points"),
            (np.array([[np.inf, 0, 0]] * 5), InvalidInputError, "NaN or Inf"),
            (np.array([["a", "b", "c"]]), InvalidInputError, "real numbers"),
            (np.ones((10, 3), dtype=complex), InvalidInputError, "real numbers"),
            ([[1, 2, 3], [4, 5]], InvalidInputError, "array of numbers"),
            (np.zeros((30, 3)), NoPlaneError, "only 1 voxels"),
        ],
    )
    def test_bad_input(self, points, error, match):
        with pytest.raises(error, match=match):
            preprocess(points)

    def test_noise_ball_has_no_plane(self):
        rng = np.random.default_rng(5)
        ball = rng.normal(size=(50000, 3))
        radius = 0.5 * rng.uniform(0, 1, (50000, 1)) ** (1 / 3)
        ball *= radius / np.linalg.norm(ball, axis=1, keepdims=True)
        with pytest.raises(NoPlaneError, match="no dominant plane"):
            preprocess(ball)

    def test_everything_cropped(self):
        cfg = PreprocessConfig(crop_min_m=(10, 10, 10), crop_max_m=(11, 11, 11))
        with pytest.raises(NoPlaneError, match="no point inside the crop box"):
            preprocess(flat_cloud(), config=cfg)

    def test_bad_transform_and_config(self):
        with pytest.raises(InvalidInputError, match="Transform"):
            preprocess(flat_cloud(), transform=np.eye(4))  # type: ignore[arg-type]
        with pytest.raises(InvalidInputError, match="PreprocessConfig"):
            preprocess(flat_cloud(), config={"voxel_m": 0.01})  # type: ignore[arg-type]

    @pytest.mark.parametrize(
        ("kwargs", "match"),
        [
            ({"voxel_m": 0.0}, "voxel_m"),
            ({"voxel_m": float("nan")}, "voxel_m"),
            ({"outlier_neighbours": 0}, "outlier_neighbours"),
            ({"plane_hypotheses": 2.5}, "plane_hypotheses"),
            ({"min_plane_fraction": -0.1}, "min_plane_fraction"),
            ({"crop_min_m": (0, 0, 1), "crop_max_m": (1, 1, 0)}, "exceeds max"),
            ({"crop_min_m": (0, 0)}, "3 numbers"),
            ({"seed": -1}, "seed"),
        ],
    )
    def test_config_is_validated(self, kwargs, match):
        with pytest.raises(InvalidInputError, match=match):
            PreprocessConfig(**kwargs)


@pytest.mark.skipif(
    importlib.util.find_spec("bridgenav.sim.camera") is None, reason="no simulated camera"
)
class TestSimulatedFrame:
    def test_steel_plane_of_a_camera_frame(self):
        import shapely

        from bridgenav.sim.camera import DepthCamera
        from bridgenav.sim.structures import make_structure

        structure = make_structure("cross", seed=0)
        frame = DepthCamera().capture(structure, structure.view_pose, seed=0)
        out = preprocess(frame.points, transform=frame.extrinsic)
        assert out.level and out.plane.tilt_deg < 0.5 and abs(out.plane.offset_m) < 0.005
        # every 2-D point lies on the steel (to within a voxel), in the map frame
        x, y, yaw = frame.pose
        xy_map = Transform.from_pose2d(x, y, yaw).apply(
            np.column_stack([out.xy, np.zeros(len(out.xy))])
        )[:, :2]
        on_steel = shapely.contains_xy(structure.steel.buffer(0.02), xy_map[:, 0], xy_map[:, 1])
        assert on_steel.mean() > 0.999
