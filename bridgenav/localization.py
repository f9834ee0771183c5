"""Localisation: keep ``T_map_odom`` from registered frames and build the steel map with them.

Frames are REP-105's. ``odom`` is where wheel odometry integrates: continuous, never jumps,
drifts. ``map`` is where the steel map, the plans and inspection progress live; it is
defined by the first frame (``map`` = ``odom`` when it was taken) and corrected by
observation. The robot's pose in ``map`` is ``T_map_odom o T_odom_base``:
:meth:`Localizer.map_pose` composes it at the odometry rate, and :meth:`Localizer.process`
updates ``T_map_odom`` once per frame:

1. :func:`plane_frame`: the frame's steel-plane points in ``base_link`` (preprocessing's
   RANSAC plane, then every raw point within ``inlier_m`` of it, moved along its own camera
   ray onto the plane, which removes the depth noise from x, y);
2. :func:`~bridgenav.registration.register` from the odometry guess (skipped for the first
   frame: it anchors ``map``). Only the constrained directions are corrected; the rest,
   e.g. along a single straight bar, keep odometry. A correction larger than the drift
   since the last fix can explain is refused;
3. the frame is fused into the :class:`~bridgenav.steel_map.SteelMap` at the corrected pose
   (at the odometry guess when registration failed, so new ground is still mapped; not at
   all when the correction was refused, so a bad frame never pollutes the map).

The localizer is *dead-reckoning* after any frame that did not register (no plane, too
little outline, far from the map, refused): the pose is then odometry propagated from the
last good ``T_map_odom``.

A localizer's state survives its process: :meth:`Localizer.save` writes the map
(``steel_map.npz``, :meth:`SteelMap.save`) and ``T_map_odom`` with the drift since the last
fix (``localizer.json``) into a directory, each file atomically, and
:meth:`Localizer.restore` reads them back. Odometry runs on in the robot's driver while the
localizer is down, so the restored ``T_map_odom`` still maps its poses into ``map``.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bridgenav.errors import BridgenavError, InvalidInputError, NoPlaneError
from bridgenav.preprocess import PreprocessConfig, preprocess
from bridgenav.registration import (
    ImplausibleCorrectionWarning,
    Registration,
    RegistrationError,
    register,
    scan_edges,
)
from bridgenav.steel_map import FusionResult, SteelMap
from bridgenav.transform import Transform

__all__ = [
    "FrameOutcome",
    "ImplausibleCorrectionError",
    "Localizer",
    "LocalizerConfig",
    "LocalizerStateError",
    "PlaneFrame",
    "compose",
    "invert",
    "plane_frame",
]


_PREPROCESS = PreprocessConfig()  # frozen, so one shared default is safe


class ImplausibleCorrectionError(RegistrationError):
    """A frame's registration asked for a correction the drift cannot explain (refused)."""


# ---------------------------------------------------------------------------------------
# SE(2)
# ---------------------------------------------------------------------------------------


class LocalizerStateError(InvalidInputError):
    """A saved localizer state that cannot be read back (names the file and the problem)."""


#: The files of a saved localizer state (:meth:`Localizer.save`).
MAP_FILE, STATE_FILE = "steel_map.npz", "localizer.json"
_STATE_FORMAT = "bridgenav.localizer/1"


def compose(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """``a o b`` of two planar poses ``[x_m, y_m, yaw_rad]`` (``T_ab o T_bc = T_ac``)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]])


def invert(a: ArrayLike) -> NDArray[np.float64]:
    """The inverse of a planar pose."""
    a = np.asarray(a, dtype=np.float64)
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2]])


# ---------------------------------------------------------------------------------------
# One frame's plane points
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class PlaneFrame:
    """A frame's steel-plane points in ``base_link``.

    Attributes
    ----------
    xy : (N, 2) float64, read-only: every raw inlier, moved along its ray onto the plane.
    n_input : points given (NaN included).
    duration_s : time taken.
    """

    xy: NDArray[np.float64]
    n_input: int
    duration_s: float

    def __post_init__(self) -> None:
        self.xy.flags.writeable = False


def plane_frame(points: ArrayLike, extrinsic: Transform, *, inlier_m: float = 0.01,
                config: PreprocessConfig = _PREPROCESS) -> PlaneFrame:
    """The steel-plane points of one depth frame, in ``base_link``.

    Parameters
    ----------
    points : (N, 3) real
        The frame in ``camera`` (NaN allowed).
    extrinsic : Transform
        ``base_link <- camera``.
    inlier_m : float
        Raw points within this distance of the fitted plane are kept (1 cm: the depth noise
        across the plane at 3 m is about 6 mm; flange side faces fall below it).
    config : PreprocessConfig
        Preprocessing (voxel, outliers, RANSAC) that finds the plane.

    Returns
    -------
    PlaneFrame

    Raises
    ------
    InvalidInputError
        Malformed points or extrinsic.
    NoPlaneError
        No dominant plane, or the plane is not the level ``z = 0`` of ``base_link`` (the
        robot stands on the steel it sees).

    Notes
    -----
    The plane comes from :func:`bridgenav.preprocess.preprocess` on the voxelised cloud;
    then one pass over the raw points: transform, distance to the plane, ray-plane
    intersection. O(N).
    """
    t0 = time.perf_counter()
    pre = preprocess(points, transform=extrinsic, config=config)
    if not pre.level:
        raise NoPlaneError(
            f"the steel plane is tilted {pre.plane.tilt_deg:.1f} deg or offset "
            f"{pre.plane.offset_m:.3f} m from base_link's z = 0; expected the plane the robot "
            "stands on")
    raw = np.asarray(points, dtype=np.float64)
    raw = raw[np.isfinite(raw).all(axis=1)]
    p = extrinsic.apply(raw)
    n, d = pre.plane.normal, pre.plane.offset_m
    dist = p @ n - d
    p = p[np.abs(dist) <= inlier_m]
    centre = extrinsic.translation
    ray = p - centre
    along = (d - centre @ n) / (ray @ n)
    on_plane = centre + along[:, None] * ray
    return PlaneFrame(np.ascontiguousarray(on_plane[:, :2]), len(raw),
                      time.perf_counter() - t0)


# ---------------------------------------------------------------------------------------
# The localizer
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class LocalizerConfig:
    """Options of :class:`Localizer`.

    Attributes
    ----------
    resolution_m : steel-map cell size (2 cm, chosen in ``bench/localisation.py``).
    method : registration method (``"field"``; ``"icp"`` is the baseline).
    min_information : a direction with fewer outline points' worth is unconstrained (10;
        a straight bar's along-bar direction measures 0-3, the truss's junctions 20-60).
    correction_base_m, correction_per_m : the largest plausible translation correction is
        ``base + per_m * distance`` driven since the last fix (0.05 m + 10 %: five times the
        2 % scale error, plus the lateral error of a heading error).
    correction_base_deg, correction_deg_per_m, correction_turn_fraction : likewise for yaw,
        ``base + per_m * distance + fraction * |turned|`` (2 deg + 2 deg/m + 10 %).
    min_points : cells holding fewer raw points are not steel in a frame (1: the raw cloud
        has several points per steel cell; 2 made far edges ragged and measured worse on the
        truss drive).
    min_fraction : nor are cells holding less than this share of their neighbourhood's
        typical count (:func:`bridgenav.steel_map.steel_cells`): 0.5 puts the map's outline
        within 0.15 cm of the truth on average at 2 cm cells, against 1.15 cm outside it
        with any point counting (``bench/localisation.py``, table 4).
    """

    resolution_m: float = 0.02
    method: Literal["field", "icp"] = "field"
    min_information: float = 10.0
    correction_base_m: float = 0.05
    correction_per_m: float = 0.10
    correction_base_deg: float = 2.0
    correction_deg_per_m: float = 2.0
    correction_turn_fraction: float = 0.10
    min_points: int = 1
    min_fraction: float = 0.5

    def __post_init__(self) -> None:
        for name in ("resolution_m", "min_information", "correction_base_m", "correction_per_m",
                     "correction_base_deg", "correction_deg_per_m", "correction_turn_fraction",
                     "min_fraction"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise InvalidInputError(f"LocalizerConfig.{name} = {v!r}; expected >= 0")


@dataclass(frozen=True, slots=True, eq=False)
class FrameOutcome:
    """What :meth:`Localizer.process` did with one frame.

    Attributes
    ----------
    pose : (3,) the frame's pose in ``map`` after the update.
    guess : (3,) the odometry guess it started from.
    map_from_odom : (3,) ``T_map_odom`` after the update.
    registration : the registration, or None (first frame, or it failed).
    fusion : what fusing the frame changed, or None when it was not fused.
    error : why the frame did not register (None when it did, or anchored the map).
    mode : ``"registered"`` or ``"dead_reckoning"`` after this frame.
    stamp_ns : the frame's capture time, as given.
    timings_s : ``edges``, ``register``, ``fuse`` seconds.
    """

    pose: NDArray[np.float64]
    guess: NDArray[np.float64]
    map_from_odom: NDArray[np.float64]
    registration: Registration | None
    fusion: FusionResult | None
    error: BridgenavError | None
    mode: Literal["registered", "dead_reckoning"]
    stamp_ns: int | None = None
    timings_s: dict[str, float] = field(default_factory=dict)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class Localizer:
    """``T_map_odom`` and the steel map, updated frame by frame (module docstring).

    Parameters
    ----------
    config : LocalizerConfig
    steel_map : SteelMap, optional
        A map to localise in (e.g. loaded from a file); default an empty map, which the
        first frame anchors.

    Examples
    --------
    >>> loc = Localizer()
    >>> loc.map_pose([1.0, 2.0, 0.5]).tolist()
    [1.0, 2.0, 0.5]
    >>> loc.mode
    'dead_reckoning'
    """

    def __init__(self, config: LocalizerConfig | None = None, *,
                 steel_map: SteelMap | None = None) -> None:
        self.config = LocalizerConfig() if config is None else config
        self.map = (SteelMap(resolution_m=self.config.resolution_m) if steel_map is None
                    else steel_map)
        self.map_from_odom = np.zeros(3)
        self.mode: Literal["registered", "dead_reckoning"] = "dead_reckoning"
        self.last: FrameOutcome | None = None
        self._travel = (0.0, 0.0)                           # metres, radians since the fix
        self._prev_odom: NDArray[np.float64] | None = None
        self._stamp_ns: int | None = None
        #: capture time (ns) of the newest frame fused into the map; None before any
        self.map_stamp_ns: int | None = None
        self._saved_map_stamp_ns: int | None = None

    def save(self, directory: str | os.PathLike[str], *, with_map: bool = True) -> None:
        """Write the state into ``directory``: ``localizer.json`` (``T_map_odom``, the travel
        since the last fix that bounds the next correction, the last odometry pose, the
        capture time of the saved map's newest frame) and, with ``with_map``,
        ``steel_map.npz``. Each file is replaced atomically, so a process killed mid-write
        leaves the previous one. O(map tiles).

        Raises
        ------
        OSError
            The directory cannot be written.
        """
        d = Path(directory)
        if with_map:
            self.map.save(d / MAP_FILE)
            self._saved_map_stamp_ns = self.map_stamp_ns
        state = {"format": _STATE_FORMAT, "map_from_odom": self.map_from_odom.tolist(),
                 "travel": list(self._travel),
                 "prev_odom": None if self._prev_odom is None else self._prev_odom.tolist(),
                 "map_stamp_ns": self._saved_map_stamp_ns}
        fd, tmp = tempfile.mkstemp(prefix=f".{STATE_FILE}.", dir=d)
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(state, f)
            os.replace(tmp, d / STATE_FILE)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    @classmethod
    def restore(cls, directory: str | os.PathLike[str],
                config: LocalizerConfig | None = None) -> Localizer | None:
        """The localizer :meth:`save` left in ``directory``; None when it holds no state.
        It is dead-reckoning until its next frame registers.

        Raises
        ------
        LocalizerStateError
            A state file that is corrupt, of another format, or without its map.
        """
        d = Path(directory)
        state_path, map_path = d / STATE_FILE, d / MAP_FILE
        if not state_path.exists():
            return None
        try:
            state = json.loads(state_path.read_text())
            if not isinstance(state, dict) or state.get("format") != _STATE_FORMAT:
                raise ValueError(f"not a {_STATE_FORMAT!r} file")
            t = np.array(state["map_from_odom"], dtype=np.float64)
            travel = tuple(float(v) for v in state["travel"])
            prev = (None if state["prev_odom"] is None
                    else np.array(state["prev_odom"], dtype=np.float64))
            stamp = state.get("map_stamp_ns")
            if stamp is not None and (not isinstance(stamp, int) or stamp < 0):
                raise ValueError(f"map_stamp_ns = {stamp!r}; expected a time in ns or null")
            given = [t, np.array(travel), *([] if prev is None else [prev])]
            if (t.shape != (3,) or len(travel) != 2 or (prev is not None and prev.shape != (3,))
                    or not all(np.isfinite(a).all() for a in given)):
                raise ValueError("map_from_odom, travel or prev_odom malformed")
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise LocalizerStateError(f"{str(state_path)!r}: {err}") from err
        if not map_path.exists():
            raise LocalizerStateError(f"{str(state_path)!r} has no {MAP_FILE} beside it")
        try:
            steel_map = SteelMap.load(map_path)
        except (InvalidInputError, OSError) as err:
            raise LocalizerStateError(str(err)) from err
        out = cls(config, steel_map=steel_map)
        out.map_from_odom = t
        out._travel = (travel[0], travel[1])
        out._prev_odom = prev
        out.map_stamp_ns = out._saved_map_stamp_ns = stamp
        return out

    def map_pose(self, odom_pose: ArrayLike) -> NDArray[np.float64]:
        """The pose in ``map`` of an odometry pose: ``T_map_odom o odom_pose``."""
        return compose(self.map_from_odom, odom_pose)

    def max_correction(self) -> tuple[float, float]:
        """The largest plausible correction now: (metres, radians)."""
        c = self.config
        dist, turned = self._travel
        return (c.correction_base_m + c.correction_per_m * dist,
                math.radians(c.correction_base_deg + c.correction_deg_per_m * dist)
                + c.correction_turn_fraction * turned)

    def process(self, frame: PlaneFrame | BridgenavError, view_xy: ArrayLike,
                odom_pose: ArrayLike, *, stamp_ns: int | None = None) -> FrameOutcome:
        """Register one frame taken at ``odom_pose``, update ``T_map_odom``, fuse it.

        Parameters
        ----------
        frame : PlaneFrame, or the error :func:`plane_frame` raised for it (the frame then
            only moves the localizer to dead-reckoning).
        view_xy : (K, 2) real
            The camera's view footprint on the plane, ``base_link``.
        odom_pose : (3,) real
            ``T_odom_base`` at capture.
        stamp_ns : int, optional
            The capture time, kept in the outcome.

        Returns
        -------
        FrameOutcome
            Registration failures are carried in ``error``, not raised.

        Raises
        ------
        InvalidInputError
            A malformed pose or view polygon.
        """
        odom = np.asarray(odom_pose, dtype=np.float64).reshape(-1)
        if odom.shape != (3,) or not np.isfinite(odom).all():
            raise InvalidInputError(f"odom_pose must be 3 finite numbers, got {odom_pose!r}")
        if self._prev_odom is not None:
            step = compose(invert(self._prev_odom), odom)
            self._travel = (self._travel[0] + float(np.hypot(step[0], step[1])),
                            self._travel[1] + abs(_wrap(float(step[2]))))
        self._prev_odom = odom
        guess = self.map_pose(odom)
        timings: dict[str, float] = {}
        self._stamp_ns = stamp_ns
        if isinstance(frame, BridgenavError):
            return self._finish(guess, guess, None, None, frame, timings)
        view = np.asarray(view_xy, dtype=np.float64)
        reg: Registration | None = None
        error: BridgenavError | None = None
        pose = guess
        fuse = True
        if self.map.frames_fused:
            t0 = time.perf_counter()
            try:
                edges = scan_edges(frame.xy, view, resolution_m=self.map.resolution_m,
                                   min_points=self.config.min_points,
                                   min_fraction=self.config.min_fraction)
                timings["edges"] = time.perf_counter() - t0
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", ImplausibleCorrectionWarning)
                    reg = register(frame.xy, view, self.map, guess, edges=edges,
                                   method=self.config.method,
                                   max_correction=self.max_correction(),
                                   min_information=self.config.min_information)
            except RegistrationError as err:
                error = err
            timings["register"] = time.perf_counter() - t0 - timings.get("edges", 0.0)
            if reg is not None and not reg.accepted:
                error = ImplausibleCorrectionError(reg.message)
                fuse = False
            elif reg is not None:
                pose = reg.pose
        fusion = None
        if fuse:
            t0 = time.perf_counter()
            fusion = self.map.fuse(frame.xy, view, pose=pose, min_points=self.config.min_points,
                                   min_fraction=self.config.min_fraction)
            timings["fuse"] = time.perf_counter() - t0
            self.map_stamp_ns = stamp_ns
        if error is None:
            self.map_from_odom = compose(pose, invert(odom))
            self.map_from_odom[2] = _wrap(float(self.map_from_odom[2]))
            self._travel = (0.0, 0.0)
        return self._finish(pose, guess, reg, fusion, error, timings)

    def _finish(self, pose: NDArray[np.float64], guess: NDArray[np.float64],
                reg: Registration | None, fusion: FusionResult | None,
                error: BridgenavError | None, timings: dict[str, float]) -> FrameOutcome:
        self.mode = "dead_reckoning" if error is not None else "registered"
        self.last = FrameOutcome(pose, guess, self.map_from_odom.copy(), reg, fusion, error,
                                 self.mode, self._stamp_ns, timings)
        return self.last
