"""The simulated depth camera (bridgenav.sim.camera): geometry, noise, coverage, bad input."""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np
import pytest
import shapely
from scipy.spatial import cKDTree

from bridgenav.errors import InvalidInputError, NoSteelInViewError
from bridgenav.sim.camera import (
    LABEL_OUTLIER,
    LABEL_SIDE,
    LABEL_TOP,
    CameraConfig,
    DepthCamera,
    Frame,
    mount,
)
from bridgenav.sim.structures import PAPER_SHAPES, make_structure
from bridgenav.transform import Transform

CAMERA = DepthCamera()
CFG = CAMERA.config


@functools.cache
def frame_of(shape: str, seed: int) -> tuple:
    """The structure and the default camera's frame from its view pose (frames are immutable,
    so tests share them)."""
    s = make_structure(shape, seed=seed)
    return s, CAMERA.capture(s, s.view_pose, seed=0)


def true_depth(frame: Frame, plane_z_m: float) -> np.ndarray:
    """Depth at which each point's ray meets the plane z = plane_z_m (map), camera frame."""
    t = frame.map_from_camera
    normal_c = t.rotation.T @ np.array([0.0, 0.0, 1.0])
    origin_c = t.inverse().apply(np.array([[0.0, 0.0, plane_z_m]]))[0]
    rays = frame.points.astype(np.float64) / frame.points[:, 2:3]
    return float(normal_c @ origin_c) / (rays @ normal_c)


def required_region(s) -> shapely.Geometry:
    """The steel a whole-structure frame must show: all of it but the last 0.1 m of each bar."""
    ends = {v.id for v in s.graph.vertices if v.kind == "end"}
    cut = []
    for m in s.members:
        for vid, xy in ((m.u, m.centreline[0]), (m.v, m.centreline[1])):
            if vid in ends:
                d = m.direction
                n = np.array([-d[1], d[0]]) * m.width_m
                cut.append(shapely.Polygon([xy - n - d * 0.1, xy + n - d * 0.1,
                                            xy + n + d * 0.1, xy - n + d * 0.1]))
    return s.steel.difference(shapely.unary_union(cut)).buffer(-0.01)


@pytest.mark.parametrize("shape", PAPER_SHAPES)
@pytest.mark.parametrize("seed", [0, 3, 11])
class TestPaperShapesFromViewPose:
    def test_point_count_and_frame(self, shape, seed):
        _, f = frame_of(shape, seed)
        assert 100_000 <= len(f.points) <= 400_000
        assert f.points.dtype == np.float32 and f.points.shape[1] == 3
        assert np.isfinite(f.points).all()
        assert not f.points.flags.writeable and not f.labels.flags.writeable
        assert (CFG.min_depth_m <= f.points[:, 2]).all()
        assert (f.points[:, 2] <= CFG.max_depth_m).all()

    def test_points_lie_on_steel_surfaces(self, shape, seed):
        s, f = frame_of(shape, seed)
        pm = f.points_map()
        top = f.labels == LABEL_TOP
        side = f.labels == LABEL_SIDE
        assert (f.labels == LABEL_OUTLIER).sum() == CFG.n_outliers
        # Top-face points: the noise-free ray hit is on steel, and the measured depth is within
        # 6 sigma of it.
        z_true = true_depth(f, s.top_z_m)
        rays = f.points.astype(np.float64) / f.points[:, 2:3]
        hit = f.map_from_camera.apply(rays * z_true[:, None])
        inside = shapely.contains_xy(s.steel.buffer(1e-6), hit[top, 0], hit[top, 1])
        assert inside.all()
        resid = f.points[top, 2] - z_true[top]
        assert (np.abs(resid) <= 6 * CFG.sigma_m(z_true[top]) + 1e-5).all()
        # Side-face points: over the plate thickness, on the steel's outline.
        assert side.any()
        zs = pm[side, 2]
        tol = 6 * CFG.sigma_m(f.points[side, 2]).max()
        assert ((zs <= s.top_z_m + tol) & (zs >= s.top_z_m - s.thickness_m - tol)).all()
        edge_d = shapely.distance(s.steel.boundary, shapely.points(pm[side, :2]))
        assert (edge_d <= tol * 2 + 1e-3).all()
        # Everything but the injected outliers lies in the steel buffered by a few cm.
        near = shapely.contains_xy(s.steel.buffer(0.1), pm[:, 0], pm[:, 1]) & (
            np.abs(pm[:, 2] - s.top_z_m) < 0.1)
        assert (~near).sum() <= CFG.n_outliers
        assert near[~(f.labels == LABEL_OUTLIER)].all()

    def test_whole_structure_in_one_frame(self, shape, seed):
        s, f = frame_of(shape, seed)
        region = required_region(s)
        x0, y0, x1, y1 = region.bounds
        gx, gy = np.meshgrid(np.arange(x0, x1, 0.04), np.arange(y0, y1, 0.04))
        probe = np.column_stack([gx.ravel(), gy.ravel()])
        probe = probe[shapely.contains_xy(region, probe[:, 0], probe[:, 1])]
        pts = f.points_map()[f.labels == LABEL_TOP, :2]
        gap, _ = cKDTree(pts).query(probe)
        # Every 4 cm probe of the steel (bar ends but their last 0.1 m) has a point within
        # 3 cm; dropouts leave no holes that big.
        assert gap.max() <= 0.03, f"{(gap > 0.03).mean():.1%} of probes unseen"
        for m in s.members:
            assert shapely.contains_xy(m.polygon, pts[:, 0], pts[:, 1]).sum() > 2000


@pytest.mark.parametrize("shape", ["truss", "grid"])
@pytest.mark.parametrize("seed", [0, 4])
def test_large_layouts_from_view_pose(shape, seed):
    s, f = frame_of(shape, seed)
    assert 100_000 <= len(f.points) <= 400_000
    pm = f.points_map()
    steel_pts = f.labels != LABEL_OUTLIER
    assert shapely.contains_xy(s.steel.buffer(0.1), pm[steel_pts, 0], pm[steel_pts, 1]).all()
    # far larger than one frame: the frame sees a fraction of the steel
    seen = shapely.MultiPoint(pm[steel_pts, :2][::50]).convex_hull
    assert seen.intersection(s.steel).area < 0.5 * s.steel.area


def test_noise_sigma_grows_with_depth_squared():
    cfg = CameraConfig(noise_sigma0_m=0.001, noise_k_per_m=0.004, n_outliers=0,
                       side_faces=False)
    s = make_structure("truss")
    f = DepthCamera(cfg).capture(s, s.view_pose, seed=5)
    z_true = true_depth(f, s.top_z_m)
    resid = f.points[:, 2] - z_true
    edges = np.quantile(z_true, np.linspace(0.01, 0.99, 12))
    assert edges[-1] - edges[0] > 1.0  # a frame spans a wide range of depths
    mids, sigmas = [], []
    for lo, hi in itertools.pairwise(edges):
        sel = (z_true >= lo) & (z_true < hi)
        assert sel.sum() > 2000
        mids.append(z_true[sel].mean())
        sigmas.append(resid[sel].std())
    mids, sigmas = np.array(mids), np.array(sigmas)
    assert (np.diff(sigmas) > 0).all()
    (k, sigma0), *_ = np.linalg.lstsq(np.column_stack([mids**2, np.ones_like(mids)]), sigmas,
                                      rcond=None)
    assert k == pytest.approx(0.004, rel=0.1)
    assert sigma0 == pytest.approx(0.001, abs=0.0006)
    # The depth noise has zero mean.
    assert abs(resid.mean()) < 1e-4


def test_noise_free_points_are_exact():
    cfg = CameraConfig(noise_sigma0_m=0.0, noise_k_per_m=0.0, dropout_fraction=0.0,
                       n_outliers=0, side_faces=False)
    s = make_structure("K", seed=2)
    f = DepthCamera(cfg).capture(s, s.view_pose)
    pm = f.points_map()
    assert np.abs(pm[:, 2] - s.top_z_m).max() < 1e-5
    assert shapely.contains_xy(s.steel.buffer(1e-5), pm[:, 0], pm[:, 1]).all()
    # Every top-face return lies inside the camera's footprint on the plane.
    base = Transform.from_pose2d(*s.view_pose).inverse().apply(pm)
    assert DepthCamera(cfg).footprint().buffer(1e-5).contains(shapely.MultiPoint(base[:, :2]))


def test_dropouts_and_outliers_as_configured():
    s = make_structure("cross")
    base = DepthCamera(CameraConfig(dropout_fraction=0.0, n_outliers=0)).capture(
        s, s.view_pose, seed=1)
    lossy = DepthCamera(CameraConfig(dropout_fraction=0.3, n_outliers=0)).capture(
        s, s.view_pose, seed=1)
    assert len(lossy.points) / len(base.points) == pytest.approx(0.7, abs=0.01)
    assert np.isin(lossy.pixel_index, base.pixel_index).all()
    assert not (base.labels == LABEL_OUTLIER).any()
    noisy = DepthCamera(CameraConfig(dropout_fraction=0.0, n_outliers=500)).capture(
        s, s.view_pose, seed=1)
    assert (noisy.labels == LABEL_OUTLIER).sum() == 500
    out = noisy.points[noisy.labels == LABEL_OUTLIER]
    assert ((out[:, 2] >= 0.3) & (out[:, 2] <= 3.0)).all()
    assert len(np.unique(noisy.pixel_index)) == len(noisy.pixel_index)  # one return per pixel


def test_same_seed_same_frame_other_seed_other_frame():
    s = make_structure("T", seed=4)
    a = CAMERA.capture(s, s.view_pose, seed=9)
    b = CAMERA.capture(s, s.view_pose, seed=np.random.default_rng(9))
    c = CAMERA.capture(s, s.view_pose, seed=10)
    assert np.array_equal(a.points, b.points) and np.array_equal(a.labels, b.labels)
    assert len(a.points) != len(c.points) or not np.array_equal(a.points, c.points)


def test_paper_mount_sees_a_fan_behind_the_robot():
    s = make_structure("cross")
    cam = DepthCamera(CameraConfig(extrinsic=mount("paper"), n_outliers=0))
    pose = np.array([0.6, 0.0, 0.0])  # on the +x arm, facing its free end
    f = cam.capture(s, pose)
    base = Transform.from_pose2d(*pose).inverse().apply(f.points_map())
    assert (base[:, 0] < -0.3).all()  # it looks backwards, nothing ahead of the robot
    bearing = np.degrees(np.arctan2(base[:, 1], -base[:, 0]))
    assert np.abs(bearing).max() < 60.0  # a fan about the backward direction
    ahead = [m for m in s.members if m.centreline[1][0] > 1.0]  # the +x arm's free end
    (arm,) = ahead
    pm = f.points_map()
    assert not shapely.contains_xy(arm.polygon, pm[:, 0], pm[:, 1]).any()


def test_frame_dict_brings_the_cloud_into_map():
    s, f = frame_of("I", 2)
    d = f.to_dict()
    assert d["pose"] == pytest.approx(list(s.view_pose))
    m = np.array(d["extrinsic"]["matrix"])
    via_rpy = Transform.from_xyz_rpy(d["extrinsic"]["xyz_m"], d["extrinsic"]["rpy_rad"])
    assert np.allclose(via_rpy.rotation, m[:3, :3]) and np.allclose(via_rpy.translation, m[:3, 3])
    x, y, yaw = d["pose"]
    t = Transform.from_pose2d(x, y, yaw, z_m=d["top_z_m"]) @ via_rpy
    assert np.allclose(t.apply(f.points.astype(np.float64)), f.points_map(), atol=1e-9)
    assert d["n_points"] == len(f.points) and d["n_outliers"] == CFG.n_outliers


def test_one_camera_filming_two_structures_takes_each_as_a_fresh_camera_does() -> None:
    # the camera keeps the steel it prepared for the last structure: switching must not
    # reuse it
    cross, tee = make_structure("cross"), make_structure("T")
    cam = DepthCamera()
    for s in (cross, tee, cross):
        got = cam.capture(s, s.view_pose, seed=4).points
        fresh = DepthCamera().capture(s, s.view_pose, seed=4).points
        assert got.shape == fresh.shape and np.array_equal(got, fresh), s.name


def test_paper_extrinsic_looks_backwards_33_degrees_down():
    axis = mount("paper").rotation @ np.array([0.0, 0.0, 1.0])
    assert axis[0] < 0 and abs(axis[1]) < 1e-9
    assert math.degrees(math.atan2(-axis[2], -axis[0])) == pytest.approx(33.0, abs=0.5)


def test_default_intrinsics():
    assert (CFG.width_px, CFG.height_px) == (848, 480)
    assert 2 * math.degrees(math.atan(424 / CFG.fx)) == pytest.approx(87.0)
    assert 2 * math.degrees(math.atan(240 / CFG.fy)) == pytest.approx(58.0)
    assert CFG.sigma_m(2.0) == pytest.approx(0.0005 + 0.0015 * 4)


class TestBadInput:
    s = make_structure("L")

    @pytest.mark.parametrize("pose", [[np.nan, 0.0, 0.0], [0.0, np.inf, 0.0]])
    def test_non_finite_pose(self, pose):
        with pytest.raises(InvalidInputError, match="NaN or Inf"):
            CAMERA.capture(self.s, pose)

    @pytest.mark.parametrize("pose", [[0.0, 0.0], [[0.0, 0.0, 0.0], [1.0, 1.0, 0.0]], "abc"])
    def test_wrong_pose_shape(self, pose):
        with pytest.raises(InvalidInputError, match="pose_xyyaw"):
            CAMERA.capture(self.s, pose)

    def test_no_steel_in_view(self):
        with pytest.raises(NoSteelInViewError, match=r"sees no steel of 'L' from pose \(20\.000"):
            CAMERA.capture(self.s, [20.0, 0.0, 0.0])

    def test_no_steel_in_view_allowed(self):
        f = CAMERA.capture(self.s, [20.0, 0.0, 0.0], allow_empty=True)
        assert (f.labels == LABEL_OUTLIER).all() and len(f.points) == CFG.n_outliers

    def test_camera_below_the_steel(self):
        cam = DepthCamera(CameraConfig(extrinsic=Transform.from_xyz_rpy([0.0, 0.0, -0.5])))
        with pytest.raises(InvalidInputError, match="not above the steel"):
            cam.capture(self.s, self.s.view_pose)

    @pytest.mark.parametrize(
        ("field", "value"),
        [("width_px", 0), ("hfov_deg", 190.0), ("max_depth_m", 0.1), ("dropout_fraction", 1.0),
         ("n_outliers", -1), ("noise_k_per_m", float("nan")), ("extrinsic", "mast")],
    )
    def test_bad_config(self, field, value):
        with pytest.raises(InvalidInputError, match=field):
            CameraConfig(**{field: value})

    def test_unknown_mount(self):
        with pytest.raises(InvalidInputError, match="unknown mount 'roof'"):
            mount("roof")


class TestSynthCommand:
    def run(self, *args: str):
        from typer.testing import CliRunner

        from bridgenav.cli import app

        return CliRunner().invoke(app, ["synth", *args])

    def test_writes_cloud_and_truth_that_bring_it_into_map(self, tmp_path):
        import json

        from bridgenav.cloud import read
        from bridgenav.sim.structures import SteelStructure

        cloud, truth = tmp_path / "cloud.pcd", tmp_path / "truth.json"
        res = self.run("cross", "--seed", "3", "--out", str(cloud), "--truth", str(truth))
        assert res.exit_code == 0, res.output
        points = read(cloud)
        data = json.loads(truth.read_text())
        s = SteelStructure.from_truth_dict(data)
        assert s.to_truth_dict()["members"] == make_structure("cross", seed=3).to_truth_dict()[
            "members"]
        frame = data["frame"]
        assert frame["n_points"] == len(points) and 100_000 <= len(points) <= 400_000
        assert frame["pose"] == pytest.approx(list(s.view_pose))
        m = np.array(frame["extrinsic"]["matrix"])
        x, y, yaw = frame["pose"]
        pm = Transform.from_pose2d(x, y, yaw, z_m=frame["top_z_m"]) @ Transform(m[:3, :3],
                                                                              m[:3, 3])
        xyz = pm.apply(points.astype(np.float64))
        on = shapely.contains_xy(s.steel.buffer(0.1), xyz[:, 0], xyz[:, 1])
        assert (~on).sum() <= frame["n_outliers"]
        assert f"{len(points)} points" in res.output

    def test_pose_option(self, tmp_path):
        out = tmp_path / "c.npy"
        res = self.run("truss", "--out", str(out), "--pose", "-0.5,0,0")
        assert res.exit_code == 0, res.output
        assert "from pose (-0.500, 0.000, 0.000)" in res.output
        assert np.load(out).shape[1] == 3

    @pytest.mark.parametrize(
        ("args", "code", "message"),
        [(["Z"], 1, "unknown shape 'Z'"),
         (["L", "--pose", "1,2"], 1, "expected three numbers"),
         (["L", "--pose", "a,b,c"], 1, "expected X,Y,YAW numbers"),
         (["L", "--pose", "nan,0,0"], 1, "NaN or Inf"),
         (["L", "--pose", "30,0,0"], 3, "sees no steel"),
         (["L", "--mount", "roof"], 1, "unknown mount")],
    )
    def test_bad_input(self, tmp_path, args, code, message):
        res = self.run(*args, "--out", str(tmp_path / "c.pcd"))
        assert res.exit_code == code
        assert message in res.output
        assert not (tmp_path / "c.pcd").exists()
