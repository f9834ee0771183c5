"""A simulated depth camera on the robot: ray-cast pinhole frames of a steel structure.

The camera is a pinhole (default modelled on a common RGB-D sensor: 848 x 480 pixels, 87 x 58
degrees field of view, 0.3-3 m depth range) fixed on the robot by an extrinsic ``base_link <-
camera``. The ``camera`` frame is the optical frame of RGB-D drivers: z along the optical axis,
x right in the image, y down. A frame is one ray per pixel, all cast at once:

1. ray-plane intersection with the steel's top surface (``top_z_m``) for every pixel;
2. one lookup per hit in the steel's raster (exact shapely near the outline) keeps those on steel;
3. rays that miss the top but pass under its edge within the plate thickness hit a flange side
   face (found by bisection on the few such rays); these points are off the steel plane, as a
   real sensor's are, and preprocessing removes them;
4. depth noise along each ray, sigma(z) = ``noise_sigma0_m + noise_k_per_m * z**2`` (z = depth
   along the optical axis, what a depth image stores; the quadratic growth of stereo depth
   error), then the depth window ``min_depth_m <= z <= max_depth_m`` on the measured depth;
5. dropouts (each pixel's return lost with probability ``dropout_fraction``) and
   ``n_outliers`` stray returns (flying pixels: a random pixel at a random depth in range).

"Range" in this module always means that depth z. The robot body does not occlude the view.

Mounts (:data:`MOUNTS`, :func:`mount`): ``"mast"`` (the default) is a camera on a mast 1.10 m
above the robot's reference point and 0.50 m behind it, looking forward and 56 degrees down. Its
view of the steel plane (:meth:`DepthCamera.footprint`, 6.0 m^2) is a trapezoid from 0.40 m
behind the reference point (so the steel under the rear foot is in view) to 1.66 m ahead,
1.83 m wide at its near edge and 4.02 m at its far edge. One frame from
:attr:`SteelStructure.view_pose` then holds a whole paper shape, every bar to within its last
0.1 m, in 100k-400k points. A lower or steeper camera packs more points on a small shape but
no longer fits a cross or an I; a higher one fits more but leaves the L under 100k points.
``"paper"`` is the published robot's extrinsic (0.416 m up, 0.397 m behind, looking backwards
and ~33 degrees down, PAPER-NOTES.md): it sees only a fan of steel behind the robot, so a
single-frame mission cannot see a whole shape with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from bridgenav.errors import InvalidInputError, NoSteelInViewError
from bridgenav.pibc import SteelRegion, prepare_steel
from bridgenav.robot import RobotModel, as_poses
from bridgenav.transform import Transform


class Scene(Protocol):
    """What the camera needs of a structure (:class:`bridgenav.sim.structures.SteelStructure`
    is one): a protocol, so the camera does not import the structures that use it."""

    @property
    def name(self) -> str: ...
    @property
    def steel(self) -> shapely.Geometry: ...
    @property
    def top_z_m(self) -> float: ...
    @property
    def thickness_m(self) -> float: ...

__all__ = [
    "LABEL_OUTLIER",
    "LABEL_SIDE",
    "LABEL_TOP",
    "MOUNTS",
    "CameraConfig",
    "DepthCamera",
    "Frame",
    "Scene",
    "find_view_pose",
    "mount",
]

LABEL_TOP, LABEL_SIDE, LABEL_OUTLIER = 0, 1, 2

# Optical frame (z forward, x right, y down) expressed in a body frame (x forward, y left, z up).
_R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _looking(xyz_m: tuple[float, float, float], *, yaw_rad: float, pitch_down_rad: float
             ) -> Transform:
    """``base_link <- camera`` for an optical camera at ``xyz_m`` whose axis points along
    ``yaw_rad`` (about z) tilted ``pitch_down_rad`` below the horizontal, image rows level."""
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    cp, sp = math.cos(pitch_down_rad), math.sin(pitch_down_rad)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    return Transform(rz @ ry @ _R_BODY_OPTICAL, np.asarray(xyz_m, dtype=np.float64))


MOUNTS: dict[str, Transform] = {
    "mast": _looking((-0.50, 0.0, 1.10), yaw_rad=0.0, pitch_down_rad=math.radians(56.0)),
    "paper": Transform.from_xyz_rpy((-0.397, 0.0, 0.416), (-2.147192, 0.0, math.pi / 2)),
}


def mount(name: str) -> Transform:
    """The ``base_link <- camera`` extrinsic of a named mount (``"mast"`` or ``"paper"``).

    Raises
    ------
    InvalidInputError
        For an unknown name.

    Examples
    --------
    >>> [round(float(v), 3) for v in mount("paper").translation]
    [-0.397, 0.0, 0.416]
    """
    try:
        return MOUNTS[name]
    except KeyError:
        raise InvalidInputError(f"unknown mount {name!r}; expected one of {list(MOUNTS)}") from None


@dataclass(frozen=True, slots=True)
class CameraConfig:
    """Intrinsics, noise model and mount of the simulated depth camera.

    Attributes
    ----------
    width_px, height_px : image size (848 x 480).
    hfov_deg, vfov_deg : full field of view across and down the image (87, 58 degrees).
    min_depth_m, max_depth_m : valid measured depth (0.3, 3.0 m).
    noise_sigma0_m, noise_k_per_m : depth noise sigma(z) = sigma0 + k z^2 (0.5 mm + 1.5 mm/m^2
        z^2: 2 mm at 1 m, 6.5 mm at 2 m, 14 mm at 3 m).
    dropout_fraction : probability that a pixel's return is lost (0.02).
    n_outliers : stray returns per frame (30).
    side_faces : also ray-cast the flange side faces over the plate thickness.
    extrinsic : ``base_link <- camera`` (default :func:`mount` ``("mast")``).
    """

    width_px: int = 848
    height_px: int = 480
    hfov_deg: float = 87.0
    vfov_deg: float = 58.0
    min_depth_m: float = 0.3
    max_depth_m: float = 3.0
    noise_sigma0_m: float = 0.0005
    noise_k_per_m: float = 0.0015
    dropout_fraction: float = 0.02
    n_outliers: int = 30
    side_faces: bool = True
    extrinsic: Transform = field(default_factory=lambda: MOUNTS["mast"])

    def __post_init__(self) -> None:
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 2:
                raise InvalidInputError(f"CameraConfig.{name} = {v!r}; expected an int >= 2")
        if isinstance(self.n_outliers, bool) or not isinstance(self.n_outliers, int) \
                or self.n_outliers < 0:
            raise InvalidInputError(
                f"CameraConfig.n_outliers = {self.n_outliers!r}; expected an int >= 0")
        checks = {
            "hfov_deg": 0.0 < self.hfov_deg < 180.0,
            "vfov_deg": 0.0 < self.vfov_deg < 180.0,
            "min_depth_m": self.min_depth_m > 0.0,
            "max_depth_m": self.min_depth_m < self.max_depth_m,
            "noise_sigma0_m": self.noise_sigma0_m >= 0.0,
            "noise_k_per_m": self.noise_k_per_m >= 0.0,
            "dropout_fraction": 0.0 <= self.dropout_fraction < 1.0,
        }
        for name, ok in checks.items():
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and ok):
                raise InvalidInputError(f"CameraConfig.{name} = {v!r} is out of range")
        if not isinstance(self.extrinsic, Transform):
            raise InvalidInputError(
                f"CameraConfig.extrinsic must be a Transform, got {type(self.extrinsic).__name__}")

    @property
    def fx(self) -> float:
        """Focal length across the image, pixels."""
        return (self.width_px / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def fy(self) -> float:
        """Focal length down the image, pixels."""
        return (self.height_px / 2.0) / math.tan(math.radians(self.vfov_deg) / 2.0)

    @property
    def intrinsic_matrix(self) -> NDArray[np.float64]:
        """(3, 3) pinhole matrix K (principal point at the image centre)."""
        return np.array([[self.fx, 0.0, self.width_px / 2.0],
                         [0.0, self.fy, self.height_px / 2.0],
                         [0.0, 0.0, 1.0]])

    def sigma_m(self, depth_m: ArrayLike) -> NDArray[np.float64]:
        """Depth noise standard deviation at ``depth_m`` (metres)."""
        z = np.asarray(depth_m, dtype=np.float64)
        return self.noise_sigma0_m + self.noise_k_per_m * z * z

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready intrinsics and noise model (the extrinsic is written by :class:`Frame`)."""
        return {
            "width_px": self.width_px, "height_px": self.height_px,
            "hfov_deg": self.hfov_deg, "vfov_deg": self.vfov_deg,
            "fx": self.fx, "fy": self.fy, "cx": self.width_px / 2.0, "cy": self.height_px / 2.0,
            "min_depth_m": self.min_depth_m, "max_depth_m": self.max_depth_m,
            "noise_sigma0_m": self.noise_sigma0_m, "noise_k_per_m": self.noise_k_per_m,
            "dropout_fraction": self.dropout_fraction, "n_outliers": self.n_outliers,
            "side_faces": self.side_faces,
        }


def _rpy_from_rotation(r: NDArray[np.float64]) -> tuple[float, float, float]:
    """Roll, pitch, yaw with R = Rz(yaw) Ry(pitch) Rx(roll) (the inverse of rotation_from_rpy)."""
    pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    if abs(r[2, 0]) < 1.0 - 1e-9:
        return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])
    return 0.0, pitch, math.atan2(-r[0, 1], r[1, 1])


@dataclass(frozen=True, slots=True, eq=False)
class Frame:
    """One depth frame and where it was taken.

    Attributes
    ----------
    points : (N, 3) float32, read-only: the points in the ``camera`` (optical) frame, in
        pixel order (row-major).
    pose : (3,) float64, read-only: robot pose ``[x_m, y_m, yaw_rad]`` in ``map``.
    extrinsic : ``base_link <- camera``.
    top_z_m : height of the steel's top surface in ``map`` (where ``base_link`` sits).
    labels : (N,) uint8, read-only, simulator truth: :data:`LABEL_TOP` (steel top face),
        :data:`LABEL_SIDE` (a flange side face), :data:`LABEL_OUTLIER` (a stray return).
    pixel_index : (N,) int32, read-only: ``row * width_px + column`` of each point.
    """

    points: NDArray[np.float32]
    pose: NDArray[np.float64]
    extrinsic: Transform
    top_z_m: float
    labels: NDArray[np.uint8]
    pixel_index: NDArray[np.int32]

    @property
    def map_from_camera(self) -> Transform:
        """``map <- camera`` = pose (at ``top_z_m``) composed with the extrinsic."""
        x, y, yaw = (float(v) for v in self.pose)
        return Transform.from_pose2d(x, y, yaw, z_m=self.top_z_m) @ self.extrinsic

    def points_map(self) -> NDArray[np.float64]:
        """(N, 3) float64: the points in ``map``."""
        return self.map_from_camera.apply(self.points.astype(np.float64))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready pose, extrinsic (4 x 4 and xyz + rpy) and counts, to bring the cloud
        into ``map``: ``p_map = from_pose2d(*pose, z_m=top_z_m) @ extrinsic``."""
        e = self.extrinsic
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = e.rotation, e.translation
        return {
            "frame_id": "camera",
            "pose": [float(v) for v in self.pose],
            "pose_frame_id": "map",
            "top_z_m": self.top_z_m,
            "extrinsic": {
                "parent": "base_link",
                "child": "camera",
                "matrix": m.tolist(),
                "xyz_m": [float(v) for v in e.translation],
                "rpy_rad": list(_rpy_from_rotation(e.rotation)),
            },
            "n_points": len(self.points),
            "n_side": int((self.labels == LABEL_SIDE).sum()),
            "n_outliers": int((self.labels == LABEL_OUTLIER).sum()),
        }


def _ro(a: NDArray[Any]) -> NDArray[Any]:
    a.flags.writeable = False
    return a


class DepthCamera:
    """The simulated depth camera; :meth:`capture` takes a frame.

    Parameters
    ----------
    config : CameraConfig
        Intrinsics, noise, mount. The pixel rays are computed once here.

    Examples
    --------
    >>> from bridgenav.sim.structures import make_structure
    >>> s = make_structure("cross")
    >>> frame = DepthCamera().capture(s, s.view_pose, seed=1)
    >>> 100_000 <= len(frame.points) <= 400_000
    True
    """

    __slots__ = ("_steel", "_u", "_v", "config")

    def __init__(self, config: CameraConfig | None = None) -> None:
        self.config = CameraConfig() if config is None else config
        c = self.config
        u = (np.arange(c.width_px) + 0.5 - c.width_px / 2.0) / c.fx
        v = (np.arange(c.height_px) + 0.5 - c.height_px / 2.0) / c.fy
        # Pixel rays scaled to unit depth, (u, v, 1) in the camera frame, row-major: a point
        # at depth z along pixel k is (u[k] z, v[k] z, z). Kept as flat contiguous arrays so
        # every per-pixel step below is a fast 1-D numpy expression.
        self._u = _ro(np.tile(u, c.height_px))
        self._v = _ro(np.repeat(v, c.width_px))
        self._steel: tuple[shapely.Geometry, SteelRegion] | None = None

    def _steel_of(self, structure: Scene) -> SteelRegion:
        """``structure``'s steel prepared for point queries, kept while the steel is the same
        object (a camera films one structure frame after frame)."""
        if self._steel is None or self._steel[0] is not structure.steel:
            self._steel = (structure.steel, prepare_steel(structure.steel))
        return self._steel[1]

    def half_planes(self, *, plane_z_m: float = 0.0) -> tuple[NDArray[np.float64],
                                                               NDArray[np.float64]]:
        """The camera's view of the plane ``z = plane_z_m`` in ``base_link`` as half-planes.

        Returns
        -------
        a : (6, 2) float64, unit rows; b : (6,) float64
            A plane point (x, y) is in view (inside the four image edges and the depth window)
            iff ``a @ [x, y] + b <= 0`` for every row; ``a @ p + b`` is its signed distance
            (metres) outside each edge.
        """
        c = self.config
        r, t = c.extrinsic.rotation, c.extrinsic.translation
        # q = R^T (p - t) for p = (x, y, plane_z): q = M [x, y] + q0.
        m = r.T[:, :2]
        q0 = r.T @ (np.array([0.0, 0.0, plane_z_m]) - t)
        tx = (c.width_px / 2.0) / c.fx
        ty = (c.height_px / 2.0) / c.fy
        # Rows as linear forms in q: each is  w . q + k <= 0.
        w = np.array([[0, 0, -1], [0, 0, 1], [1, 0, -tx], [-1, 0, -tx], [0, 1, -ty], [0, -1, -ty]],
                     dtype=np.float64)
        k = np.array([c.min_depth_m, -c.max_depth_m, 0, 0, 0, 0], dtype=np.float64)
        a = w @ m
        b = w @ q0 + k
        norm = np.hypot(a[:, 0], a[:, 1])
        if (norm < 1e-12).any():
            raise InvalidInputError("the camera's optical axis is parallel to the steel plane")
        return a / norm[:, None], b / norm

    def footprint(self, *, plane_z_m: float = 0.0) -> shapely.Polygon:
        """The region of the plane ``z = plane_z_m`` (``base_link``) the camera sees, as a
        convex polygon (empty when it sees none of it). For figures and sizing."""
        a, b = self.half_planes(plane_z_m=plane_z_m)
        poly = np.array([[-20.0, -20.0], [20.0, -20.0], [20.0, 20.0], [-20.0, 20.0]])
        for ai, bi in zip(a, b, strict=True):
            poly = _clip(poly, ai, bi)
            if len(poly) < 3:
                return shapely.Polygon()
        return shapely.Polygon(poly)

    def view_xy(self, *, plane_z_m: float = 0.0) -> NDArray[np.float64]:
        """The view footprint (frustum within the depth window) on the plane ``z =
        plane_z_m`` of ``base_link``: (K, 2) float64 polygon vertices, not closed, counter-
        clockwise, as :class:`~bridgenav.msgs.PointCloudMsg` ``view_xy`` carries it.

        Raises
        ------
        InvalidInputError
            The camera sees none of the plane.

        Examples
        --------
        >>> xy = DepthCamera().view_xy()
        >>> round(float(xy[:, 0].min()), 2), round(float(xy[:, 0].max()), 2)
        (-0.4, 1.66)
        """
        poly = self.footprint(plane_z_m=plane_z_m)
        if poly.is_empty:
            raise InvalidInputError("the camera sees none of the steel plane")
        return np.asarray(shapely.orient_polygons(poly).exterior.coords, dtype=np.float64)[:-1]

    def capture(self, structure: Scene, pose_xyyaw: ArrayLike, *,
                seed: int | np.random.Generator = 0, allow_empty: bool = False) -> Frame:
        """Take one frame of ``structure`` from the robot at ``pose_xyyaw``.

        Parameters
        ----------
        structure : Scene
            A :class:`~bridgenav.sim.structures.SteelStructure`, or anything with its
            ``name``, ``steel``, ``top_z_m`` and ``thickness_m``.
        pose_xyyaw : (3,) array_like
            ``[x_m, y_m, yaw_rad]`` in ``map``; ``base_link`` sits at ``structure.top_z_m``.
        seed : int or numpy Generator, default 0
            Noise, dropouts and outliers; the same seed gives the same frame.
        allow_empty : bool, default False
            When the camera sees no steel, return the frame anyway (it then holds only the
            stray outliers) instead of raising.

        Returns
        -------
        Frame
            Points in the ``camera`` frame, plus the pose and the extrinsic.

        Raises
        ------
        InvalidInputError
            ``pose_xyyaw`` is not three finite numbers, or the camera is not above the steel.
        NoSteelInViewError
            No pixel sees steel from this pose (unless ``allow_empty``).

        Notes
        -----
        All pixels at once: one ray-plane intersection, one lookup per ray in the steel's
        raster (:func:`bridgenav.pibc.prepare_steel`, prepared at the structure's first frame;
        exact shapely only near the outline), a 12-step bisection on the few side-face rays.
        O(W H) numpy work.
        """
        pose = as_poses(pose_xyyaw, name="pose_xyyaw")
        if pose.shape[0] != 1:
            raise InvalidInputError(f"pose_xyyaw must be one pose (3,), got {pose.shape[0]}")
        pose = pose[0]
        c = self.config
        rng = np.random.default_rng(seed)
        top = float(structure.top_z_m)
        cam = Transform.from_pose2d(pose[0], pose[1], pose[2], z_m=top) @ c.extrinsic
        centre = cam.translation
        if centre[2] <= top + 1e-6:
            raise InvalidInputError(
                f"the camera is at z = {centre[2]:.3f} m, not above the steel top at {top} m")
        r = cam.rotation
        cx, cy, cz = (float(v) for v in centre)
        # Map-frame direction of each pixel's ray per unit depth: R (u, v, 1).
        dz = r[2, 0] * self._u + r[2, 1] * self._v + r[2, 2]
        n_px = len(dz)
        with np.errstate(divide="ignore"):
            depth = (top - cz) / dz  # top-face depth; negative or inf for rays not going down
        # Only rays whose top-face depth could still measure inside the window after noise.
        reach = c.max_depth_m + 5.0 * float(c.sigma_m(c.max_depth_m))
        cand = np.flatnonzero((dz < -1e-9) & (depth <= reach))
        u, v, dzc = self._u[cand], self._v[cand], dz[cand]
        dx = r[0, 0] * u + r[0, 1] * v + r[0, 2]
        dy = r[1, 0] * u + r[1, 1] * v + r[1, 2]
        zc = depth[cand]
        hx, hy = cx + zc * dx, cy + zc * dy
        z_bottom = (top - structure.thickness_m - cz) / dzc
        bx, by = cx + z_bottom * dx, cy + z_bottom * dy
        on_steel = self._steel_of(structure).points_on_steel
        on_top = on_steel(np.column_stack([hx, hy]))
        idx = [cand[on_top]]
        z_true = [zc[on_top]]
        lab = [np.full(int(on_top.sum()), LABEL_TOP, np.uint8)]
        if c.side_faces and structure.thickness_m > 0:
            off = ~on_top
            under = np.zeros_like(off)
            under[off] = on_steel(np.column_stack([bx[off], by[off]]))
            side_dx, side_dy = dx[under], dy[under]
            lo, hi = zc[under], z_bottom[under]  # lo: off the steel outline, hi: on it
            for _ in range(12):
                mid = 0.5 * (lo + hi)
                inside = on_steel(np.column_stack([cx + mid * side_dx, cy + mid * side_dy]))
                hi = np.where(inside, mid, hi)
                lo = np.where(inside, lo, mid)
            idx.append(cand[under])
            z_true.append(0.5 * (lo + hi))
            lab.append(np.full(len(lo), LABEL_SIDE, np.uint8))
        pix = np.concatenate(idx)
        z = np.concatenate(z_true)
        labels = np.concatenate(lab)
        if len(pix) == 0 and not allow_empty:
            x, y, yaw = (float(v) for v in pose)
            raise NoSteelInViewError(
                f"the camera sees no steel of {structure.name!r} from pose "
                f"({x:.3f}, {y:.3f}, {yaw:.3f})")

        kept = rng.random(len(pix)) >= c.dropout_fraction
        z_meas = z + rng.standard_normal(len(pix)) * c.sigma_m(z)
        kept &= (z_meas >= c.min_depth_m) & (z_meas <= c.max_depth_m)
        pix, z_meas, labels = pix[kept], z_meas[kept], labels[kept]

        if c.n_outliers:
            out_pix = rng.choice(n_px, size=min(c.n_outliers, n_px), replace=False)
            out_z = rng.uniform(c.min_depth_m, c.max_depth_m, size=len(out_pix))
            keep = ~np.isin(pix, out_pix)  # a flying pixel replaces that pixel's return
            pix = np.concatenate([pix[keep], out_pix])
            z_meas = np.concatenate([z_meas[keep], out_z])
            labels = np.concatenate([labels[keep], np.full(len(out_pix), LABEL_OUTLIER, np.uint8)])
        order = np.argsort(pix, kind="stable")
        pix, z_meas, labels = pix[order], z_meas[order], labels[order]
        points = np.empty((len(pix), 3), dtype=np.float32)
        points[:, 0] = self._u[pix] * z_meas
        points[:, 1] = self._v[pix] * z_meas
        points[:, 2] = z_meas
        return Frame(
            points=_ro(points),
            pose=_ro(pose.copy()),
            extrinsic=c.extrinsic,
            top_z_m=top,
            labels=_ro(labels),
            pixel_index=_ro(pix.astype(np.int32)),
        )


def _clip(poly: NDArray[np.float64], a: NDArray[np.float64], b: float) -> NDArray[np.float64]:
    """Clip a convex polygon (K, 2) to the half-plane ``a . p + b <= 0`` (Sutherland-Hodgman)."""
    s = poly @ a + b
    out: list[NDArray[np.float64]] = []
    for i in range(len(poly)):
        j = (i + 1) % len(poly)
        if s[i] <= 0:
            out.append(poly[i])
        if (s[i] < 0 < s[j]) or (s[j] < 0 < s[i]):
            out.append(poly[i] + (poly[j] - poly[i]) * (s[i] / (s[i] - s[j])))
    return np.array(out).reshape(-1, 2)


def find_view_pose(steel: shapely.Geometry, *, required_xy: ArrayLike | None = None,
                   region: tuple[float, float, float] | None = None,
                   camera: DepthCamera | None = None, robot: RobotModel | None = None,
                   margin_m: float = 0.02, view_margin_m: float = 0.05,
                   grid_m: float | None = None, n_headings: int = 36) -> NDArray[np.float64]:
    """A safe robot pose from which the camera sees the steel well.

    Parameters
    ----------
    steel : shapely geometry in ``map``.
    required_xy : (P, 2) array_like, optional
        Points that must all be in view (``view_margin_m`` inside the camera's view of the
        plane). Among the poses that see them all, the one with the most expected points wins;
        when none sees them all, the one that misses them by the least.
    region : (x, y, radius), optional
        Look only at poses within ``radius`` of (x, y) and pick the one with the most expected
        points (for layouts larger than one frame).
    camera : DepthCamera, default ``DepthCamera()``.
    robot : RobotModel, default ``RobotModel()``.
    margin_m : every foot corner at least this far inside ``steel``.
    grid_m : candidate position spacing (default 5 cm, 10 cm with ``region``).
    n_headings : evenly spaced candidate headings.

    Returns
    -------
    (3,) float64 ``[x_m, y_m, yaw_rad]``.

    Raises
    ------
    InvalidInputError
        No candidate pose has both feet on steel.

    Notes
    -----
    Candidates: a grid of positions on the steel times ``n_headings`` headings; the feet are
    checked with one ``contains_xy`` on the steel shrunk by ``margin_m``. The camera's view of
    the plane is six half-planes (:meth:`DepthCamera.half_planes`); the expected point count is
    the sum, over sample points of the steel in view, of the pixel density on the plane,
    fx fy h / z^3 per square metre (h the camera's height above the plane, z the depth), times
    the sample's area and (1 - dropout). O(candidates x (P + samples)).
    """
    camera = DepthCamera() if camera is None else camera
    robot = RobotModel() if robot is None else robot
    cfg = camera.config
    grid = grid_m if grid_m is not None else (0.10 if region is not None else 0.05)
    safe_area = steel.buffer(-margin_m)
    shapely.prepare(safe_area)
    x0, y0, x1, y1 = steel.bounds
    gx, gy = np.meshgrid(np.arange(x0, x1, grid) + grid / 2, np.arange(y0, y1, grid) + grid / 2)
    pos = np.column_stack([gx.ravel(), gy.ravel()])
    pos = pos[shapely.contains_xy(safe_area, pos[:, 0], pos[:, 1])]
    if region is not None:
        pos = pos[np.hypot(pos[:, 0] - region[0], pos[:, 1] - region[1]) <= region[2]]
    headings = np.arange(n_headings) * (2.0 * math.pi / n_headings)
    poses = np.column_stack([np.repeat(pos, len(headings), axis=0),
                             np.tile(headings, len(pos))])
    if len(poses):
        corners = robot.footprint_corners(poses).reshape(-1, 2)
        ok = shapely.contains_xy(safe_area, corners[:, 0], corners[:, 1])
        poses = poses[ok.reshape(-1, 8).all(axis=1)]
    if not len(poses):
        raise InvalidInputError("no candidate view pose keeps both feet on the steel")

    a, b = camera.half_planes()
    height = float(cfg.extrinsic.translation[2])
    r, t = cfg.extrinsic.rotation, cfg.extrinsic.translation
    depth_row = r.T[2, :2]  # depth of a plane point p: depth_row . p + depth0
    depth0 = float(-(r.T @ t)[2])

    def to_base(xy: NDArray[np.float64], p: NDArray[np.float64]) -> NDArray[np.float64]:
        """(K, S, 2): points xy (S, 2) in map expressed in each pose's base_link."""
        c, s = np.cos(p[:, 2])[:, None], np.sin(p[:, 2])[:, None]
        dx = xy[None, :, 0] - p[:, 0:1]
        dy = xy[None, :, 1] - p[:, 1:2]
        return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)

    sample_step = grid
    sx, sy = np.meshgrid(np.arange(x0, x1, sample_step) + sample_step / 2,
                         np.arange(y0, y1, sample_step) + sample_step / 2)
    samples = np.column_stack([sx.ravel(), sy.ravel()])
    samples = samples[shapely.contains_xy(steel, samples[:, 0], samples[:, 1])]
    if region is not None:
        reach = region[2] + 4.0
        samples = samples[np.hypot(samples[:, 0] - region[0], samples[:, 1] - region[1]) <= reach]
    weight = sample_step**2 * cfg.fx * cfg.fy * height * (1.0 - cfg.dropout_fraction)

    def expected_points(p: NDArray[np.float64], pts: NDArray[np.float64], w: float
                        ) -> NDArray[np.float64]:
        out = np.empty(len(p))
        for lo in range(0, len(p), 512):  # chunks bound the (K, S, 2) temporaries
            q = to_base(pts, p[lo:lo + 512])
            inside = (q @ a.T + b <= 0.0).all(axis=-1)
            z = q @ depth_row + depth0
            out[lo:lo + 512] = np.where(inside, w / np.maximum(z, 1e-3) ** 3, 0.0).sum(1)
        return out

    def best(p: NDArray[np.float64]) -> NDArray[np.float64]:
        # Rank every candidate on a quarter of the samples, then the best few on all.
        coarse = expected_points(p, samples[::4], 4.0 * weight)
        top = p[np.argsort(-coarse, kind="stable")[:32]]
        return top[int(np.argmax(expected_points(top, samples, weight)))]

    if required_xy is not None:
        req = np.asarray(required_xy, dtype=np.float64).reshape(-1, 2)
        margin = np.empty(len(poses))
        for lo in range(0, len(poses), 2048):
            q = to_base(req, poses[lo:lo + 2048])
            margin[lo:lo + 2048] = -(q @ a.T + b).max(axis=(1, 2))
        feasible = margin >= view_margin_m
        if not feasible.any():
            return poses[int(np.argmax(margin))]
        poses = poses[feasible]
    return best(poses)
