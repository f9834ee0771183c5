"""Registration: where a frame's steel lies on the steel map, from the odometry guess.

What a frame and the map share is the *outline* of the steel where both saw it: the border
between steel and observed-empty plate. :func:`scan_edges` rasterises a frame's plane points
(``base_link``) at the map's resolution and returns the midpoints of the cell sides between a
steel cell and an in-view empty cell. A side next to the view's own border is not an
outline (the steel goes on, unseen), so a bar cut by the edge of the view gives no false
bar end. The map side is a signed distance field to its steel / not-steel border, defined
only where that border is known (a cell whose nearest border is steel meeting *unknown* is
left out, for the same reason).

:func:`register` minimises ``sum rho(sdf(T p))`` over the rigid motion ``T`` (Gauss-Newton,
Huber weights, matches farther than a shrinking gate dropped), then judges the result:

- the information matrix ``H = J^T J`` at the optimum (yaw scaled by 1 m, so its three
  eigenvalues compare) counts, per direction, how many outline points pin it (the field's
  gradient has unit length). On a single straight bar every outline point is parallel to the
  bar and the along-bar eigenvalue is ~0; at a junction all three are large. Directions whose
  eigenvalue is below ``min_information`` keep the guess: the correction is projected onto
  the constrained eigenvectors;
- a correction larger than ``max_correction`` (what the drift since the last fix can
  explain) is not applied: :class:`ImplausibleCorrectionWarning`, ``accepted = False``.

``method="icp"`` is the baseline the benchmark measures against: point-to-point ICP from the
same outline points to the map's outline points (scipy ``cKDTree``, closed-form 2-D Kabsch
step). Its information matrix is that of point-to-point distances, which has no null
direction on a straight bar: it cannot tell that the along-bar offset is unobservable.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage
from scipy.spatial import cKDTree

from bridgenav.errors import InfeasibleError, InvalidInputError
from bridgenav.steel_map import NOT_STEEL, STEEL, UNKNOWN, SteelMap, steel_cells

__all__ = [
    "FarFromMapError",
    "ImplausibleCorrectionWarning",
    "Registration",
    "RegistrationError",
    "register",
    "scan_edges",
]

#: Yaw is scaled by this lever arm (metres per radian) to compare it with translation.
YAW_SCALE_M = 1.0


class RegistrationError(InfeasibleError):
    """A frame could not be registered to the map (too little outline, no convergence)."""


class FarFromMapError(RegistrationError):
    """The frame's view, at the guessed pose, does not overlap the known map's outline."""


class ImplausibleCorrectionWarning(UserWarning):
    """A registration asked for a larger correction than the odometry drift can explain;
    it was not applied."""


@dataclass(frozen=True, slots=True, eq=False)
class Registration:
    """The outcome of :func:`register`.

    Attributes
    ----------
    pose : (3,) ``[x_m, y_m, yaw_rad]`` of ``base_link`` in ``map`` to use: the guess plus
        the correction along the constrained directions (the guess itself when not
        accepted).
    optimum : (3,) the unconstrained optimum.
    correction : (3,) ``pose - guess`` (yaw wrapped).
    information : (3, 3) ``J^T J`` at the optimum, yaw scaled by :data:`YAW_SCALE_M`.
    eigenvalues : (3,) ascending eigenvalues of ``information`` (outline points' worth).
    eigenvectors : (3, 3) the matching unit eigenvectors, one per column.
    constrained : (3,) bool, which eigen-directions were corrected.
    accepted : False when the correction was implausible (then ``pose`` is the guess).
    n_points : outline points of the frame; n_matched : of them, inside the final gate.
    rms_m : RMS distance of the matched points to the map's outline.
    iterations : solver iterations.
    method : ``"field"`` or ``"icp"``.
    """

    pose: NDArray[np.float64]
    optimum: NDArray[np.float64]
    correction: NDArray[np.float64]
    information: NDArray[np.float64]
    eigenvalues: NDArray[np.float64]
    eigenvectors: NDArray[np.float64]
    constrained: NDArray[np.bool_]
    accepted: bool
    n_points: int
    n_matched: int
    rms_m: float
    iterations: int
    method: str
    message: str = field(default="")

    def __post_init__(self) -> None:
        for name in ("pose", "optimum", "correction", "information", "eigenvalues",
                     "eigenvectors", "constrained"):
            getattr(self, name).flags.writeable = False

    @property
    def n_constrained(self) -> int:
        return int(self.constrained.sum())


# ---------------------------------------------------------------------------------------
# The frame's outline
# ---------------------------------------------------------------------------------------

_SIDES = ((0, 1), (0, -1), (1, 0), (-1, 0))  # (drow, dcol): +y, -y, +x, -x neighbours


def scan_edges(steel_xy: ArrayLike, view_xy: ArrayLike, *, resolution_m: float = 0.02,
               min_points: int = 1, min_fraction: float = 0.0) -> NDArray[np.float64]:
    """The outline points of one frame: steel meeting observed-empty plate.

    Parameters
    ----------
    steel_xy : (N, 2) real
        The frame's plane points in ``base_link`` (a raw cloud's inliers: several per cell).
    view_xy : (K, 2) real, K >= 3
        The camera's view footprint on the plane, ``base_link``.
    resolution_m : float
        Raster cell size (the map's).
    min_points, min_fraction : int, float
        Which cells are steel (:func:`bridgenav.steel_map.steel_cells`); use the map's.

    Returns
    -------
    (M, 2) float64
        Midpoints of the cell sides between a steel cell and an empty in-view cell
        (``base_link``), within a cell of the true outline. (The outermost raw point of
        each cell was measured as an alternative: against the map's raster outline it
        biased the cross-track estimate by 2 cm within 13 frames of the truss drive.)

    Raises
    ------
    InvalidInputError
        Malformed inputs or an invalid view polygon.

    Notes
    -----
    O(N + cells of the view's bounding box): one scatter, one ``contains_xy``, four shifts.
    """
    pts = np.asarray(steel_xy, dtype=np.float64)
    view = np.asarray(view_xy, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or view.ndim != 2 or view.shape[1] != 2 \
            or len(view) < 3:
        raise InvalidInputError(
            f"steel_xy must be (N, 2) and view_xy (K >= 3, 2); got {pts.shape}, {view.shape}")
    poly = shapely.Polygon(view)
    if not poly.is_valid or poly.area <= 0:
        raise InvalidInputError("view_xy is not a valid polygon of positive area")
    res = float(resolution_m)
    x0, y0, x1, y1 = poly.bounds
    ix0, iy0 = math.floor(x0 / res), math.floor(y0 / res)
    w, h = math.floor(x1 / res) + 1 - ix0, math.floor(y1 / res) + 1 - iy0
    ix = np.floor(pts[:, 0] * (1.0 / res)).astype(np.int64) - ix0
    iy = np.floor(pts[:, 1] * (1.0 / res)).astype(np.int64) - iy0
    ok = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    count = np.bincount(iy[ok] * w + ix[ok], minlength=w * h).reshape(h, w)
    steel = steel_cells(count, min_points=min_points, min_fraction=min_fraction)
    # A cell is observed empty only well inside the view: a cell the view's border crosses
    # is partly unseen.
    inner = poly.buffer(-res)
    gx, gy = np.meshgrid((np.arange(w) + ix0 + 0.5) * res, (np.arange(h) + iy0 + 0.5) * res)
    inview = shapely.contains_xy(inner, gx, gy) if not inner.is_empty else np.zeros_like(steel)
    empty = inview & ~steel
    out = []
    for dr, dc in _SIDES:
        nb = np.zeros_like(empty)
        src = empty[max(dr, 0):h + min(dr, 0), max(dc, 0):w + min(dc, 0)]
        nb[max(-dr, 0):h + min(-dr, 0), max(-dc, 0):w + min(-dc, 0)] = src
        r, c = np.nonzero(steel & nb)
        out.append(np.column_stack([(c + ix0 + 0.5 + 0.5 * dc) * res,
                                    (r + iy0 + 0.5 + 0.5 * dr) * res]))
    return np.concatenate(out)


# ---------------------------------------------------------------------------------------
# The map's outline as a field
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class _Field:
    sdf: NDArray[np.float64]       # signed distance to the steel border: < 0 on steel
    gx: NDArray[np.float64]
    gy: NDArray[np.float64]
    valid: NDArray[np.bool_]       # the nearest border there is steel / not steel
    origin: tuple[float, float]    # centre of cell (0, 0)
    res: float

    def sample(self, xy: NDArray[np.float64]) -> tuple[NDArray[np.float64],
                                                       NDArray[np.float64], NDArray[np.bool_]]:
        """Bilinear ``sdf``, its gradient (M, 2) and validity at points ``xy``."""
        u = (xy[:, 0] - self.origin[0]) / self.res
        v = (xy[:, 1] - self.origin[1]) / self.res
        h, w = self.sdf.shape
        c0 = np.floor(u).astype(np.int64)
        r0 = np.floor(v).astype(np.int64)
        inside = (c0 >= 0) & (c0 < w - 1) & (r0 >= 0) & (r0 < h - 1)
        c0 = np.clip(c0, 0, w - 2)
        r0 = np.clip(r0, 0, h - 2)
        fu, fv = u - c0, v - r0
        wts = ((1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv)
        idx = ((r0, c0), (r0, c0 + 1), (r0 + 1, c0), (r0 + 1, c0 + 1))
        val = sum(wt * self.sdf[i] for wt, i in zip(wts, idx, strict=True))
        gx = sum(wt * self.gx[i] for wt, i in zip(wts, idx, strict=True))
        gy = sum(wt * self.gy[i] for wt, i in zip(wts, idx, strict=True))
        ok = inside & self.valid[idx[0]] & self.valid[idx[1]] & self.valid[idx[2]] \
            & self.valid[idx[3]]
        return val, np.column_stack([gx, gy]), ok


def _map_field(states: NDArray[np.uint8], origin_corner: tuple[float, float],
               res: float) -> _Field:
    steel = states == STEEL
    d_in, near_in = ndimage.distance_transform_edt(steel, return_indices=True)
    d_out = ndimage.distance_transform_edt(~steel)
    # The border lies half a cell beyond the last steel cell centre.
    sdf = np.where(steel, -(d_in - 0.5), d_out - 0.5) * res
    nearest_state = states[near_in[0], near_in[1]]
    valid = np.where(steel, nearest_state == NOT_STEEL, states == NOT_STEEL)
    valid &= (states != UNKNOWN)
    gy, gx = np.gradient(sdf, res)
    return _Field(sdf, gx, gy, valid,
                  (origin_corner[0] + 0.5 * res, origin_corner[1] + 0.5 * res), res)


def _map_outline(states: NDArray[np.uint8], origin_corner: tuple[float, float],
                 res: float) -> NDArray[np.float64]:
    """Midpoints of the cell sides between steel and not-steel cells (for the baseline)."""
    steel, empty = states == STEEL, states == NOT_STEEL
    h, w = states.shape
    out = []
    for dr, dc in _SIDES:
        nb = np.zeros_like(empty)
        nb[max(-dr, 0):h + min(-dr, 0), max(-dc, 0):w + min(-dc, 0)] = \
            empty[max(dr, 0):h + min(dr, 0), max(dc, 0):w + min(dc, 0)]
        r, c = np.nonzero(steel & nb)
        out.append(np.column_stack([origin_corner[0] + (c + 0.5 + 0.5 * dc) * res,
                                    origin_corner[1] + (r + 0.5 + 0.5 * dr) * res]))
    return np.concatenate(out)


# ---------------------------------------------------------------------------------------
# Registration
# ---------------------------------------------------------------------------------------


def _apply(pose: NDArray[np.float64], xy: NDArray[np.float64]) -> NDArray[np.float64]:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    x, y = xy[:, 0], xy[:, 1]
    return np.column_stack([c * x - s * y + pose[0], s * x + c * y + pose[1]])


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


_GATES_M = (0.30, 0.15, 0.08, 0.05)


def _solve_field(fld: _Field, pts: NDArray[np.float64], guess: NDArray[np.float64],
                 *, huber_m: float, max_iterations: int
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64], int, float, int]:
    pose = guess.copy()
    scale = np.array([1.0, 1.0, 1.0 / YAW_SCALE_M])
    it = 0
    h_s = np.zeros((3, 3))
    rms, n_ok = math.inf, 0
    for gate in _GATES_M:
        for _ in range(max_iterations):
            it += 1
            q = _apply(pose, pts)
            r, g, ok = fld.sample(q)
            ok &= np.abs(r) <= gate
            n_ok = int(ok.sum())
            if n_ok < 3:
                raise RegistrationError(
                    f"only {n_ok} of {len(pts)} outline points fall near the map's outline "
                    f"within {gate:.2f} m")
            r, g = r[ok], g[ok]
            c, s = math.cos(pose[2]), math.sin(pose[2])
            p = pts[ok]
            dq = np.column_stack([-s * p[:, 0] - c * p[:, 1], c * p[:, 0] - s * p[:, 1]])
            jac = np.column_stack([g, (g * dq).sum(axis=1)]) / scale   # scaled yaw column
            wt = np.minimum(1.0, huber_m / np.maximum(np.abs(r), 1e-12))
            h_s = (jac * wt[:, None]).T @ jac
            b = (jac * wt[:, None]).T @ r
            # Levenberg damping keeps an unobservable direction where the guess put it.
            step = -np.linalg.solve(h_s + 1e-3 * (np.trace(h_s) / 3 + 1.0) * np.eye(3), b)
            pose = pose + step / scale
            rms = float(np.sqrt(np.mean(r * r)))
            if np.abs(step).max() < 1e-5:
                break
    return pose, h_s, it, rms, n_ok


def _kabsch2(a: NDArray[np.float64], b: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
    """The rotation angle and translation taking points ``a`` onto ``b`` (least squares)."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    m = (a - ca).T @ (b - cb)
    ang = math.atan2(m[0, 1] - m[1, 0], m[0, 0] + m[1, 1])
    c, s = math.cos(ang), math.sin(ang)
    return ang, cb - ca @ np.array([[c, s], [-s, c]])


def _solve_icp(tree: cKDTree, target: NDArray[np.float64], pts: NDArray[np.float64],
               guess: NDArray[np.float64], *, max_iterations: int
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], int, float, int]:
    pose = guess.copy()
    it = 0
    rms, n_ok = math.inf, 0
    dq = np.zeros((0, 2))
    for gate in _GATES_M:
        for _ in range(max_iterations):
            it += 1
            q = _apply(pose, pts)
            d, j = tree.query(q, distance_upper_bound=gate)
            ok = np.isfinite(d)
            n_ok = int(ok.sum())
            if n_ok < 3:
                raise RegistrationError(
                    f"only {n_ok} of {len(pts)} outline points have a map outline point "
                    f"within {gate:.2f} m")
            ang, t = _kabsch2(q[ok], target[j[ok]])
            c, s = math.cos(ang), math.sin(ang)
            rot = np.array([[c, -s], [s, c]])
            pose = np.array([*(rot @ pose[:2] + t), pose[2] + ang])
            rms = float(np.sqrt(np.mean(d[ok] ** 2)))
            if abs(ang) < 1e-6 and np.abs(t).max() < 1e-5:
                break
        p = pts[ok]
        c, s = math.cos(pose[2]), math.sin(pose[2])
        dq = np.column_stack([-s * p[:, 0] - c * p[:, 1], c * p[:, 0] - s * p[:, 1]])
    # Point-to-point information: each match pins x, y and, by its lever arm, yaw.
    n = len(dq)
    h_s = np.array([[n, 0.0, dq[:, 0].sum()], [0.0, n, dq[:, 1].sum()],
                    [dq[:, 0].sum(), dq[:, 1].sum(), (dq * dq).sum()]])
    h_s[2, :] /= YAW_SCALE_M
    h_s[:, 2] /= YAW_SCALE_M
    return pose, h_s, it, rms, n_ok


def register(
    steel_xy: ArrayLike,
    view_xy: ArrayLike,
    steel_map: SteelMap,
    guess: ArrayLike,
    *,
    method: Literal["field", "icp"] = "field",
    max_correction: tuple[float, float] = (0.3, math.radians(10.0)),
    min_information: float = 10.0,
    min_points: int = 30,
    huber_m: float = 0.02,
    max_iterations: int = 15,
    edges: NDArray[np.float64] | None = None,
) -> Registration:
    """Align one frame to the steel map, starting from the odometry guess.

    Parameters
    ----------
    steel_xy : (N, 2) real
        The frame's plane points in ``base_link`` (a raw cloud's inliers).
    view_xy : (K, 2) real
        The camera's view footprint on the plane, ``base_link``.
    steel_map : SteelMap
        The map so far (``map``).
    guess : (3,) real
        ``[x_m, y_m, yaw_rad]`` of ``base_link`` in ``map`` from odometry (``T_map_odom``
        composed with the odometry pose).
    method : ``"field"`` (Gauss-Newton on the map's signed distance field, the default) or
        ``"icp"`` (the point-to-point baseline).
    max_correction : (metres, radians)
        The largest translation and rotation the drift since the last fix can explain;
        beyond either the correction is refused (:class:`ImplausibleCorrectionWarning`).
    min_information : float
        Eigenvalue (outline points' worth, yaw scaled by 1 m) below which a direction is
        unconstrained and keeps the guess.
    min_points : int
        Fewest outline points a frame needs.
    huber_m : float
        Huber threshold on the point-to-outline distance.
    max_iterations : int
        Iterations per gate (0.30, 0.15, 0.08, 0.05 m).
    edges : (M, 2) array, optional
        The frame's outline points if already computed (:func:`scan_edges`).

    Returns
    -------
    Registration

    Raises
    ------
    InvalidInputError
        Malformed inputs.
    FarFromMapError
        The map has no known outline under the frame's view at the guess.
    RegistrationError
        Fewer than ``min_points`` outline points in the frame, or too few of them near the
        map's outline.

    Warns
    -----
    ImplausibleCorrectionWarning
        The correction exceeds ``max_correction`` (the result is not accepted).

    Notes
    -----
    The map window is the view at the guess grown by the largest gate and correction. Cost:
    two Euclidean distance transforms of that window (``scipy.ndimage``) and, per
    iteration, one bilinear lookup of the M outline points: O(window + M x iterations).
    """
    g = np.asarray(guess, dtype=np.float64).reshape(-1)
    if g.shape != (3,) or not np.isfinite(g).all():
        raise InvalidInputError(f"guess must be 3 finite numbers, got {guess!r}")
    if method not in ("field", "icp"):
        raise InvalidInputError(f"method = {method!r}; expected 'field' or 'icp'")
    view = np.asarray(view_xy, dtype=np.float64)
    res = steel_map.resolution_m
    pts = scan_edges(steel_xy, view, resolution_m=res) if edges is None else edges
    if len(pts) < min_points:
        raise RegistrationError(
            f"the frame shows {len(pts)} outline points (steel meeting empty plate); "
            f"at least {min_points} are needed")
    vmap = _apply(g, view)
    grow = _GATES_M[0] + max_correction[0] + 2 * res
    x0, y0 = vmap.min(axis=0) - grow
    x1, y1 = vmap.max(axis=0) + grow
    grid = steel_map.states((x0, y0, x1, y1))
    states = grid.states
    if method == "field":
        fld = _map_field(states, grid.origin_xy_m, res)
        near = fld.valid & (np.abs(fld.sdf) <= _GATES_M[0])
        if near.sum() < min_points:
            raise FarFromMapError(
                f"the map has no known outline under the view at ({g[0]:.2f}, {g[1]:.2f}, "
                f"{g[2]:.2f})")
        optimum, h_s, it, rms, n_ok = _solve_field(fld, pts, g, huber_m=huber_m,
                                                   max_iterations=max_iterations)
    else:
        target = _map_outline(states, grid.origin_xy_m, res)
        if len(target) < min_points:
            raise FarFromMapError(
                f"the map has no known outline under the view at ({g[0]:.2f}, {g[1]:.2f}, "
                f"{g[2]:.2f})")
        optimum, h_s, it, rms, n_ok = _solve_icp(cKDTree(target), target, pts, g,
                                                 max_iterations=max_iterations)
    evals, evecs = np.linalg.eigh(h_s)
    constrained = evals >= min_information
    full = optimum - g
    full[2] = _wrap(full[2])
    scaled = full * [1.0, 1.0, YAW_SCALE_M]
    basis = evecs[:, constrained]
    kept = basis @ (basis.T @ scaled)
    corr = kept / [1.0, 1.0, YAW_SCALE_M]
    shift, turn = float(np.hypot(corr[0], corr[1])), abs(float(corr[2]))
    accepted = shift <= max_correction[0] and turn <= max_correction[1]
    message = ""
    if not accepted:
        message = (f"correction of {shift:.3f} m and {math.degrees(turn):.2f} deg exceeds what "
                   f"the drift explains ({max_correction[0]:.3f} m, "
                   f"{math.degrees(max_correction[1]):.2f} deg); not applied")
        warnings.warn(message, ImplausibleCorrectionWarning, stacklevel=2)
        corr = np.zeros(3)
    elif not constrained.all():
        message = (f"{int((~constrained).sum())} of 3 directions unconstrained "
                   f"(eigenvalue {evals[0]:.1f} < {min_information:g}); kept from odometry")
    pose = g + corr
    return Registration(
        pose=pose, optimum=optimum, correction=corr, information=h_s,
        eigenvalues=evals, eigenvectors=evecs, constrained=constrained, accepted=accepted,
        n_points=len(pts), n_matched=n_ok, rms_m=rms, iterations=it, method=method,
        message=message,
    )
