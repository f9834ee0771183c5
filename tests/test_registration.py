"""Registration: known offsets recovered, degeneracy on a straight bar, refusals, failures."""

from __future__ import annotations

import functools
import math
import warnings

import numpy as np
import pytest
import shapely
import shapely.affinity

from bridgenav.errors import InvalidInputError
from bridgenav.localization import compose, invert
from bridgenav.registration import (
    FarFromMapError,
    ImplausibleCorrectionWarning,
    RegistrationError,
    register,
    scan_edges,
)
from bridgenav.steel_map import SteelMap

#: A trapezoid like the mast camera's footprint (base_link).
VIEW = np.array([[-0.4, -0.9], [1.66, -2.0], [1.66, 2.0], [-0.4, 0.9]])
CROSS = shapely.union_all([shapely.box(-3.0, -0.3, 3.0, 0.3), shapely.box(-0.3, -3.0, 0.3, 3.0)])
BAR = shapely.box(-8.0, -0.3, 8.0, 0.3)


def _frame(steel: shapely.Geometry, pose: np.ndarray, rng: np.random.Generator,
           spacing_m: float = 0.008) -> np.ndarray:
    """Dense plane points of ``steel`` inside the view at ``pose``, in base_link."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    view_map = VIEW @ np.array([[c, s], [-s, c]]) + pose[:2]
    seen = steel.intersection(shapely.Polygon(view_map))
    x0, y0, x1, y1 = seen.bounds
    g = np.mgrid[x0:x1:spacing_m, y0:y1:spacing_m].reshape(2, -1).T
    g = g + rng.uniform(0, spacing_m, g.shape)
    g = g[shapely.contains_xy(seen, g[:, 0], g[:, 1])]
    inv = invert(pose)
    ci, si = math.cos(inv[2]), math.sin(inv[2])
    return g @ np.array([[ci, si], [-si, ci]]) + inv[:2]


def _map(steel: shapely.Geometry, poses: list[np.ndarray], seed: int = 0) -> SteelMap:
    rng = np.random.default_rng(seed)
    m = SteelMap()
    for p in poses:
        m.fuse(_frame(steel, p, rng), VIEW, pose=p, min_points=2)
    return m


@functools.cache
def _cross_map() -> SteelMap:
    return _map(CROSS, [np.array([-1.0, 0.0, 0.0]), np.array([-0.8, 0.1, 0.3]),
                        np.array([0.0, -1.2, math.pi / 2])])


@functools.cache
def _bar_map() -> SteelMap:
    return _map(BAR, [np.array([x, 0.0, 0.0]) for x in (-4.0, -2.5, -1.0, 0.5, 2.0)])


@functools.cache
def _cross_frame() -> np.ndarray:
    return _frame(CROSS, np.array([-0.9, 0.05, 0.1]), np.random.default_rng(9))


@functools.cache
def _bar_frame() -> np.ndarray:
    return _frame(BAR, np.array([-1.5, 0.02, 0.0]), np.random.default_rng(2))


class TestRegister:
    @pytest.mark.parametrize("method", ["field", "icp"])
    @pytest.mark.parametrize("offset", [(0.03, -0.02, 1.0), (-0.05, 0.04, -2.0),
                                        (0.0, 0.0, 3.0)])
    def test_recovers_a_known_offset_at_a_junction(self, method: str, offset) -> None:
        m = _cross_map()
        truth = np.array([-0.9, 0.05, 0.1])
        pts = _cross_frame()
        guess = truth + np.array([offset[0], offset[1], math.radians(offset[2])])
        reg = register(pts, VIEW, m, guess, method=method)
        assert reg.accepted
        if method == "field":
            assert reg.n_constrained == 3
        err = reg.pose - truth
        assert np.hypot(err[0], err[1]) < 0.006
        assert abs(math.degrees(err[2])) < 0.2

    def test_straight_bar_keeps_the_along_bar_offset(self) -> None:
        m = _bar_map()
        truth = np.array([-1.5, 0.02, 0.0])
        pts = _bar_frame()
        guess = truth + np.array([0.06, -0.03, math.radians(1.5)])  # along, cross, yaw
        reg = register(pts, VIEW, m, guess)
        assert reg.accepted
        assert reg.n_constrained == 2
        weak = reg.eigenvectors[:, 0]
        assert abs(weak[0]) > 0.99                          # the unconstrained one: along x
        assert reg.eigenvalues[0] < 0.05 * reg.eigenvalues[1]
        assert reg.pose[0] == pytest.approx(guess[0], abs=0.003)  # kept from odometry
        assert reg.pose[1] == pytest.approx(truth[1], abs=0.005)  # cross-track corrected
        assert math.degrees(reg.pose[2] - truth[2]) == pytest.approx(0.0, abs=0.2)

    def test_icp_baseline_cannot_tell_the_bar_is_degenerate(self) -> None:
        m = _bar_map()
        truth = np.array([-1.5, 0.02, 0.0])
        pts = _bar_frame()
        reg = register(pts, VIEW, m, truth + np.array([0.06, -0.03, 0.0]), method="icp")
        assert reg.n_constrained == 3

    def test_implausible_correction_is_refused(self) -> None:
        m = _cross_map()
        truth = np.array([-0.9, 0.05, 0.1])
        pts = _cross_frame()
        guess = truth + np.array([0.12, 0.0, 0.0])
        with pytest.warns(ImplausibleCorrectionWarning, match="exceeds"):
            reg = register(pts, VIEW, m, guess, max_correction=(0.05, math.radians(5)))
        assert not reg.accepted
        np.testing.assert_array_equal(reg.pose, guess)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert register(pts, VIEW, m, guess).accepted   # the default allows 0.3 m

    def test_far_from_the_map(self) -> None:
        m = _cross_map()
        pts = _cross_frame()
        with pytest.raises(FarFromMapError, match="no known outline"):
            register(pts, VIEW, m, np.array([30.0, 30.0, 0.0]))

    def test_too_little_outline(self) -> None:
        with pytest.raises(RegistrationError, match="outline points"):
            register(np.empty((0, 2)), VIEW, _cross_map(), np.zeros(3))

    def test_bad_input(self) -> None:
        with pytest.raises(InvalidInputError, match="guess"):
            register(np.empty((0, 2)), VIEW, _cross_map(), [0.0, 0.0])
        with pytest.raises(InvalidInputError, match="method"):
            register(np.empty((0, 2)), VIEW, _cross_map(), np.zeros(3), method="ndt")


class TestScanEdges:
    def test_outline_only_where_steel_meets_observed_plate(self) -> None:
        # a bar across the whole view: its two long edges are outline, its cut ends are not
        pts = _frame(BAR, np.array([0.0, 0.0, 0.0]), np.random.default_rng(1))
        e = scan_edges(pts, VIEW)
        assert len(e) > 100
        np.testing.assert_allclose(np.abs(e[:, 1]), 0.3, atol=0.02)
        assert np.all(e[:, 0] > -0.4) and np.all(e[:, 0] < 1.66)

    def test_a_bar_end_in_view_is_outline(self) -> None:
        end = shapely.box(-2.0, -0.3, 0.8, 0.3)
        pts = _frame(end, np.array([0.0, 0.0, 0.0]), np.random.default_rng(1))
        e = scan_edges(pts, VIEW)
        assert (np.abs(e[:, 0] - 0.8) < 0.02).sum() >= 25   # ~0.6 m of end edge

    def test_bad_view(self) -> None:
        with pytest.raises(InvalidInputError, match="view_xy"):
            scan_edges(np.zeros((3, 2)), [[0, 0], [1, 1]])


def test_compose_and_invert() -> None:
    a, b = np.array([1.0, 2.0, 0.5]), np.array([-0.3, 0.7, -1.1])
    np.testing.assert_allclose(compose(compose(a, b), invert(b)), a, atol=1e-12)
    np.testing.assert_allclose(compose(invert(a), a), 0.0, atol=1e-12)
