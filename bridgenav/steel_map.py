"""The steel map: one 2-D grid in ``map`` of where steel is, is not, or was never seen.

Each cell holds the log-odds that it is steel, accumulated frame by frame
(:meth:`SteelMap.fuse`): a cell holding a steel point of the frame gains ``hit_logodds``; a
cell inside the frame's view polygon holding none gains ``miss_logodds`` (observed empty); a
cell outside the view is left alone (unknown stays unknown). Values are clamped to
``+-clamp_logodds`` so that a mis-registered frame is outvoted by later ones. A cell is
*steel* at log-odds ``>= threshold_logodds``, *not steel* at ``<= -threshold_logodds``,
*unknown* in between (never seen, or evidence that cancels).

Storage is sparse: square tiles of ``tile_cells`` x ``tile_cells`` float32 cells, created
only where a frame touched the map, so memory grows with the area seen and not with the
bounding box of the bridge (at 2 cm: 1.0 MB per 100 m^2 seen, see ``bench/localisation.py``).

Cell ``(ix, iy)`` covers ``x in [ix, ix + 1) * resolution_m``, ``y in [iy, iy + 1) *
resolution_m`` in ``map``; tile ``(tx, ty)`` holds cells ``ix in [tx, tx + 1) * tile_cells``
(likewise y), row index ``iy``, column index ``ix``.

File format (:meth:`SteelMap.save`, :meth:`SteelMap.load`): one NumPy ``.npz`` archive (a zip
of ``.npy`` arrays, each CRC-checked by zip) holding

========================  ==================================================================
``format``                ``"bridgenav.steel_map"`` (0-d unicode array)
``version``               ``1`` (0-d int64)
``params``                (5,) float64: resolution_m, hit_logodds, miss_logodds,
                          clamp_logodds, threshold_logodds
``tile_cells``            0-d int64
``frames_fused``          0-d int64
``tile_index``            (K, 2) int64: ``(tx, ty)`` of each tile
``tiles``                 (K, tile_cells, tile_cells) float32 log-odds, ``[row, col]``
========================  ==================================================================

Anything else (not a zip, a bad CRC, a missing array, wrong shapes or values) raises
:class:`SteelMapFormatError` naming the file and the problem.
"""

from __future__ import annotations

import itertools
import math
import os
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import contourpy
import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from bridgenav.errors import InvalidInputError

__all__ = [
    "NOT_STEEL",
    "STEEL",
    "UNKNOWN",
    "FusionResult",
    "SensorModel",
    "StateGrid",
    "SteelMap",
    "SteelMapFormatError",
]

#: Cell states, as :meth:`SteelMap.states` and the wire message carry them.
UNKNOWN, STEEL, NOT_STEEL = 0, 1, 2

_FORMAT = "bridgenav.steel_map"
_VERSION = 1
#: A single frame spans a few metres; a fusion window wider than this is a bad pose or bad
#: points, not a frame (and would allocate a huge dense window).
_MAX_WINDOW_M = 50.0


class SteelMapFormatError(InvalidInputError):
    """A steel-map file that cannot be read: not the documented format, or corrupt."""


@dataclass(frozen=True, slots=True)
class SensorModel:
    """The inverse sensor model of one frame, in log-odds (natural log of p / (1 - p)).

    Attributes
    ----------
    hit_logodds : added to a cell holding a steel point (0.85: p = 0.7).
    miss_logodds : added to an in-view cell holding none (-0.4: p = 0.4). A steel cell then
        stays steel as long as it holds a point in more than a third of the frames that see
        it (``-miss / (hit - miss)``), which absorbs dropouts and sparse far points.
    clamp_logodds : the values are kept in ``[-clamp, clamp]`` (4.0: p = 0.982).
    threshold_logodds : steel at ``>= threshold``, not steel at ``<= -threshold`` (0.4).
    """

    hit_logodds: float = 0.85
    miss_logodds: float = -0.4
    clamp_logodds: float = 4.0
    threshold_logodds: float = 0.4

    def __post_init__(self) -> None:
        ok = (math.isfinite(self.hit_logodds) and self.hit_logodds > 0
              and math.isfinite(self.miss_logodds) and self.miss_logodds < 0
              and math.isfinite(self.clamp_logodds)
              and 0 < self.threshold_logodds <= self.clamp_logodds)
        if not ok:
            raise InvalidInputError(
                f"invalid SensorModel {self!r}: expected hit > 0 > miss and "
                "0 < threshold <= clamp, all finite")


@dataclass(frozen=True, slots=True)
class FusionResult:
    """What one :meth:`SteelMap.fuse` changed.

    Attributes
    ----------
    n_hit_cells : cells that held a steel point.
    n_miss_cells : in-view cells that held none.
    n_changed : cells whose state (steel / not steel / unknown) changed.
    n_tiles_created : tiles allocated by this frame.
    """

    n_hit_cells: int
    n_miss_cells: int
    n_changed: int
    n_tiles_created: int


@dataclass(frozen=True, slots=True, eq=False)
class StateGrid:
    """A dense window of cell states.

    Attributes
    ----------
    states : (rows, cols) uint8, read-only: :data:`UNKNOWN`, :data:`STEEL`, :data:`NOT_STEEL`;
        row ``r`` is y, column ``c`` is x.
    origin_xy_m : (x, y) in ``map`` of the corner of cell ``(0, 0)``.
    resolution_m : cell size.
    """

    states: NDArray[np.uint8]
    origin_xy_m: tuple[float, float]
    resolution_m: float

    def __post_init__(self) -> None:
        arr = np.ascontiguousarray(self.states, dtype=np.uint8)
        if arr.ndim != 2:
            raise InvalidInputError(f"states must be 2-D, got shape {arr.shape}")
        if arr.size and int(arr.max()) > NOT_STEEL:
            raise InvalidInputError("states hold a value other than 0, 1, 2")
        if not (math.isfinite(self.resolution_m) and self.resolution_m > 0):
            raise InvalidInputError(f"resolution_m = {self.resolution_m!r}; expected > 0")
        arr = arr.view()
        arr.flags.writeable = False
        object.__setattr__(self, "states", arr)
        object.__setattr__(self, "origin_xy_m",
                           (float(self.origin_xy_m[0]), float(self.origin_xy_m[1])))

    def cell_centres(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(cols,) x and (rows,) y of the cell centres in ``map``."""
        r, c = self.states.shape
        x0, y0 = self.origin_xy_m
        return (x0 + (np.arange(c) + 0.5) * self.resolution_m,
                y0 + (np.arange(r) + 0.5) * self.resolution_m)


def _pose_apply(xy: NDArray[np.float64], pose: NDArray[np.float64]) -> NDArray[np.float64]:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    out = np.empty_like(xy)
    # Column by column: (N, 2) @ (2, 2) is several times slower than four scaled adds.
    x, y = xy[:, 0], xy[:, 1]
    out[:, 0] = c * x - s * y + pose[0]
    out[:, 1] = s * x + c * y + pose[1]
    return out


def _as_xy(value: ArrayLike, name: str, *, min_rows: int = 0) -> NDArray[np.float64]:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InvalidInputError(f"{name} must be an (N, 2) real array: {err}") from err
    if arr.size == 0 and min_rows == 0:
        return np.empty((0, 2))
    if arr.ndim != 2 or arr.shape[1] != 2 or len(arr) < min_rows:
        raise InvalidInputError(
            f"{name} must be an (N, 2) array with N >= {min_rows}, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise InvalidInputError(f"{name} holds NaN or Inf")
    return arr


def steel_cells(count: NDArray[np.integer], *, min_points: int = 1,
                min_fraction: float = 0.0) -> NDArray[np.bool_]:
    """Which cells of one frame are steel, from the points each holds.

    Parameters
    ----------
    count : (rows, cols) int, points per cell.
    min_points : a steel cell holds at least this many points.
    min_fraction : and at least this share of the typical count of its 5 x 5 neighbourhood
        (the mean over the cells holding any). A cell the edge cuts holds fewer points than
        its full neighbours, so 0.5 puts the outline where half a cell is covered; 0 keeps
        every cell holding a point, and the outline then grows by the partly covered cells
        (+1.15 cm at 2 cm cells on the truss, against +0.15 cm with 0.5:
        ``bench/localisation.py``).

    Returns
    -------
    (rows, cols) bool
    """
    hit = count >= min_points
    if min_fraction > 0:
        occupied = ndimage.uniform_filter((count > 0).astype(np.float64), 5, mode="constant")
        typical = ndimage.uniform_filter(count.astype(np.float64), 5, mode="constant")
        hit &= count >= min_fraction * typical / np.maximum(occupied, 1e-9)
    return hit


class SteelMap:
    """A sparse, tiled log-odds grid of steel in ``map`` (see the module docstring).

    Parameters
    ----------
    resolution_m : float, default 0.02
        Cell size. 2 cm matches preprocessing's voxel, so each steel cell of a frame holds
        about one point; ``bench/localisation.py`` measures the boundary error it gives.
    tile_cells : int, default 64
        Cells per tile side (1.28 m at 2 cm).
    model : SensorModel

    Examples
    --------
    >>> m = SteelMap()
    >>> bar = (np.mgrid[0:100, -12:13].reshape(2, -1).T + 0.5) * 0.02  # 2 m x 0.5 m
    >>> view = [[-0.5, -1.0], [2.5, -1.0], [2.5, 1.0], [-0.5, 1.0]]
    >>> m.fuse(bar, view).n_hit_cells
    2500
    >>> round(m.steel_geometry().area, 2)  # one frame: the outline 3 mm inside the edge
    0.99
    >>> round(m.known_geometry().area, 2)
    6.0
    """

    def __init__(self, *, resolution_m: float = 0.02, tile_cells: int = 64,
                 model: SensorModel | None = None) -> None:
        if not (isinstance(resolution_m, int | float) and math.isfinite(resolution_m)
                and 0.001 <= resolution_m <= 1.0):
            raise InvalidInputError(f"resolution_m = {resolution_m!r}; expected 0.001-1 m")
        if isinstance(tile_cells, bool) or not isinstance(tile_cells, int) \
                or not 8 <= tile_cells <= 1024:
            raise InvalidInputError(f"tile_cells = {tile_cells!r}; expected an int in 8-1024")
        self.resolution_m = float(resolution_m)
        self.tile_cells = tile_cells
        self.model = SensorModel() if model is None else model
        self.frames_fused = 0
        self._tiles: dict[tuple[int, int], NDArray[np.float32]] = {}

    # -- size ------------------------------------------------------------------------
    @property
    def n_tiles(self) -> int:
        return len(self._tiles)

    @property
    def memory_bytes(self) -> int:
        """Bytes held by the cell arrays."""
        return sum(t.nbytes for t in self._tiles.values())

    def cell_bounds(self) -> tuple[int, int, int, int] | None:
        """``(ix0, iy0, ix1, iy1)``, half-open, of the allocated tiles; None when empty."""
        if not self._tiles:
            return None
        idx = np.array(list(self._tiles), dtype=np.int64)
        t = self.tile_cells
        return (int(idx[:, 0].min()) * t, int(idx[:, 1].min()) * t,
                (int(idx[:, 0].max()) + 1) * t, (int(idx[:, 1].max()) + 1) * t)

    # -- fusion ----------------------------------------------------------------------
    def fuse(self, steel_xy: ArrayLike, view_xy: ArrayLike | None, *,
             pose: ArrayLike | None = None, min_points: int = 1,
             min_fraction: float = 0.0) -> FusionResult:
        """Fuse one frame: its steel points and the polygon its camera saw.

        Parameters
        ----------
        steel_xy : (N, 2) real
            The frame's steel points (plane inliers), metres, in the frame of ``pose``.
        view_xy : (K, 2) real, K >= 3, or None
            The camera's view footprint on the plane, same frame. None marks nothing empty
            (the points still count as steel).
        pose : (3,) real, optional
            ``[x_m, y_m, yaw_rad]`` of that frame in ``map`` (``map <- base_link``); None:
            the inputs are already in ``map``.
        min_points, min_fraction : int, float
            A cell counts as steel in this frame when it holds at least ``min_points``
            points and ``min_fraction`` of its neighbourhood's typical count
            (:func:`steel_cells`; defaults 1 and 0: any point).

        Returns
        -------
        FusionResult

        Raises
        ------
        InvalidInputError
            Malformed inputs, an invalid view polygon, a frame wider than 50 m, or
            ``min_points < 1``.

        Notes
        -----
        One dense window over the frame's bounding box: the cells whose centres lie in the
        view polygon (one ``shapely.contains_xy``), the cells holding a point (one scatter),
        then one clipped add per tile the window overlaps. O(N + window cells).
        """
        if isinstance(min_points, bool) or not isinstance(min_points, int) or min_points < 1:
            raise InvalidInputError(f"min_points = {min_points!r}; expected an int >= 1")
        pts = _as_xy(steel_xy, "steel_xy")
        view = None if view_xy is None else _as_xy(view_xy, "view_xy", min_rows=3)
        if pose is not None:
            p = np.asarray(pose, dtype=np.float64).reshape(-1)
            if p.shape != (3,) or not np.isfinite(p).all():
                raise InvalidInputError(f"pose must be 3 finite numbers, got {pose!r}")
            pts = _pose_apply(pts, p)
            view = None if view is None else _pose_apply(view, p)
        parts = [a for a in (pts, view) if a is not None and len(a)]
        if not parts:
            return FusionResult(0, 0, 0, 0)
        # Per column: a reduction down the rows of an (N, 2) array is strided and slow.
        lo = np.array([min(float(a[:, k].min()) for a in parts) for k in (0, 1)])
        hi = np.array([max(float(a[:, k].max()) for a in parts) for k in (0, 1)])
        if (hi - lo).max() > _MAX_WINDOW_M:
            raise InvalidInputError(
                f"the frame spans {(hi - lo).max():.1f} m; expected at most {_MAX_WINDOW_M} m")
        res = self.resolution_m
        i0 = np.floor(lo / res).astype(np.int64)
        i1 = np.floor(hi / res).astype(np.int64) + 1
        w, h = (i1 - i0).tolist()
        delta = np.zeros((h, w), dtype=np.float32)
        n_miss = 0
        if view is not None:
            poly = shapely.Polygon(view)
            if not poly.is_valid or poly.area <= 0:
                raise InvalidInputError("view_xy is not a valid polygon of positive area")
            xs = (np.arange(i0[0], i1[0]) + 0.5) * res
            ys = (np.arange(i0[1], i1[1]) + 0.5) * res
            gx, gy = np.meshgrid(xs, ys)
            shapely.prepare(poly)
            inview = shapely.contains_xy(poly, gx, gy)
            delta[inview] = self.model.miss_logodds
        if len(pts):
            ix = np.floor(pts[:, 0] * (1.0 / res)).astype(np.int64) - i0[0]
            iy = np.floor(pts[:, 1] * (1.0 / res)).astype(np.int64) - i0[1]
            count = np.bincount(iy * w + ix, minlength=h * w).reshape(h, w)
            hit = steel_cells(count, min_points=min_points, min_fraction=min_fraction)
        else:
            hit = np.zeros((h, w), dtype=bool)
        delta[hit] = self.model.hit_logodds
        n_hit = int(hit.sum())
        if view is not None:
            n_miss = int((inview & ~hit).sum())
        changed, created = self._add(delta, int(i0[0]), int(i0[1]))
        self.frames_fused += 1
        return FusionResult(n_hit, n_miss, changed, created)

    def _add(self, delta: NDArray[np.float32], ix0: int, iy0: int) -> tuple[int, int]:
        """Add ``delta`` (rows y, cols x; cell (0, 0) at (ix0, iy0)) tile by tile."""
        t = self.tile_cells
        h, w = delta.shape
        clamp = self.model.clamp_logodds
        changed = created = 0
        for ty in range(iy0 // t, (iy0 + h - 1) // t + 1):
            for tx in range(ix0 // t, (ix0 + w - 1) // t + 1):
                # The overlap of tile (tx, ty) and the window, in both index spaces.
                gx0, gx1 = max(tx * t, ix0), min((tx + 1) * t, ix0 + w)
                gy0, gy1 = max(ty * t, iy0), min((ty + 1) * t, iy0 + h)
                d = delta[gy0 - iy0:gy1 - iy0, gx0 - ix0:gx1 - ix0]
                if not d.any():
                    continue
                tile = self._tiles.get((tx, ty))
                if tile is None:
                    tile = np.zeros((t, t), dtype=np.float32)
                    self._tiles[(tx, ty)] = tile
                    created += 1
                view = tile[gy0 - ty * t:gy1 - ty * t, gx0 - tx * t:gx1 - tx * t]
                before = self._state(view)
                np.clip(view + d, -clamp, clamp, out=view)
                changed += int((self._state(view) != before).sum())
        return changed, created

    def _state(self, logodds: NDArray[np.float32]) -> NDArray[np.uint8]:
        th = self.model.threshold_logodds
        out = np.zeros(logodds.shape, dtype=np.uint8)
        out[logodds >= th] = STEEL
        out[logodds <= -th] = NOT_STEEL
        return out

    # -- reading -----------------------------------------------------------------------
    def logodds(self, bounds: tuple[float, float, float, float] | None = None
                ) -> tuple[NDArray[np.float32], tuple[float, float]]:
        """A dense copy of the log-odds over ``bounds`` (x0, y0, x1, y1 in ``map``; default
        every allocated tile): ``(array[rows y, cols x], origin_xy_m)``; cells never
        touched are 0."""
        res, t = self.resolution_m, self.tile_cells
        if bounds is None:
            cb = self.cell_bounds()
            if cb is None:
                return np.zeros((0, 0), dtype=np.float32), (0.0, 0.0)
            ix0, iy0, ix1, iy1 = cb
        else:
            x0, y0, x1, y1 = (float(v) for v in bounds)
            if not (all(map(math.isfinite, (x0, y0, x1, y1))) and x1 > x0 and y1 > y0):
                raise InvalidInputError(f"bounds {bounds!r} are not a finite box")
            ix0, iy0 = math.floor(x0 / res), math.floor(y0 / res)
            ix1, iy1 = math.floor(x1 / res) + 1, math.floor(y1 / res) + 1
        out = np.zeros((iy1 - iy0, ix1 - ix0), dtype=np.float32)
        for (tx, ty), tile in self._tiles.items():
            gx0, gx1 = max(tx * t, ix0), min((tx + 1) * t, ix1)
            gy0, gy1 = max(ty * t, iy0), min((ty + 1) * t, iy1)
            if gx0 < gx1 and gy0 < gy1:
                out[gy0 - iy0:gy1 - iy0, gx0 - ix0:gx1 - ix0] = \
                    tile[gy0 - ty * t:gy1 - ty * t, gx0 - tx * t:gx1 - tx * t]
        return out, (ix0 * res, iy0 * res)

    def states(self, bounds: tuple[float, float, float, float] | None = None) -> StateGrid:
        """The cell states over ``bounds`` (default: every allocated tile)."""
        lo, origin = self.logodds(bounds)
        return StateGrid(self._state(lo), origin, self.resolution_m)

    def steel_geometry(self) -> shapely.Geometry:
        """The steel as shapely polygons in ``map`` (empty when none is known).

        The outline is the ``threshold_logodds`` contour of the log-odds, interpolated
        between cell centres, so it lies within a cell of the true edge; it never extends
        into unknown cells beyond a tenth of a cell. Holes are kept.
        """
        lo, origin = self.logodds()
        return _contour_region(lo, origin, self.resolution_m, self.model.threshold_logodds)

    def known_geometry(self) -> shapely.Geometry:
        """The observed area (steel or not steel, not unknown) as shapely polygons in
        ``map``."""
        lo, origin = self.logodds()
        th = self.model.threshold_logodds
        known = (np.abs(lo) >= th).astype(np.float32)
        return _contour_region(known, origin, self.resolution_m, 0.5)

    # -- conversions -------------------------------------------------------------------
    @classmethod
    def from_states(cls, grid: StateGrid, *, tile_cells: int = 64,
                    model: SensorModel | None = None) -> SteelMap:
        """A map holding ``grid``'s states (steel and not steel at full confidence), e.g. to
        rebuild :meth:`steel_geometry` from a received :class:`~bridgenav.msgs.SteelMapMsg`.

        Raises
        ------
        InvalidInputError
            The grid's origin is not on the cell lattice of its resolution.
        """
        out = cls(resolution_m=grid.resolution_m, tile_cells=tile_cells, model=model)
        ij = np.array(grid.origin_xy_m) / grid.resolution_m
        i0 = np.round(ij)
        if not np.allclose(ij, i0, atol=1e-6):
            raise InvalidInputError(
                f"origin {grid.origin_xy_m} is not a multiple of {grid.resolution_m} m")
        clamp = out.model.clamp_logodds
        lo = np.zeros(grid.states.shape, dtype=np.float32)
        lo[grid.states == STEEL] = clamp
        lo[grid.states == NOT_STEEL] = -clamp
        if lo.size:
            out._add(lo, int(i0[0]), int(i0[1]))
        return out

    # -- files -------------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the map to one ``.npz`` file (format in the module docstring), atomically
        (a temporary file in the same directory, then a rename).

        Raises
        ------
        OSError
            The file cannot be written.
        """
        path = Path(path)
        keys = sorted(self._tiles)
        t = self.tile_cells
        m = self.model
        arrays = {
            "format": np.array(_FORMAT),
            "version": np.array(_VERSION, dtype=np.int64),
            "params": np.array([self.resolution_m, m.hit_logodds, m.miss_logodds,
                                m.clamp_logodds, m.threshold_logodds], dtype=np.float64),
            "tile_cells": np.array(t, dtype=np.int64),
            "frames_fused": np.array(self.frames_fused, dtype=np.int64),
            "tile_index": np.array(keys, dtype=np.int64).reshape(-1, 2),
            "tiles": (np.stack([self._tiles[k] for k in keys]) if keys
                      else np.zeros((0, t, t), dtype=np.float32)),
        }
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent or ".")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez_compressed(f, **arrays)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> SteelMap:
        """Read a map written by :meth:`save`.

        Raises
        ------
        SteelMapFormatError
            The file is not a steel map of this version, or is corrupt (names the problem).
        OSError
            The file cannot be opened.
        """
        path = Path(path)
        with open(path, "rb") as f:
            head = f.read(4)
        if head != b"PK\x03\x04":
            raise SteelMapFormatError(f"{str(path)!r} is not a steel map (not an .npz archive)")
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except (zipfile.BadZipFile, ValueError, OSError, EOFError) as err:
            raise SteelMapFormatError(f"{str(path)!r} is corrupt: {err}") from err
        need = ("format", "version", "params", "tile_cells", "frames_fused", "tile_index",
                "tiles")
        missing = [k for k in need if k not in data]
        if missing:
            raise SteelMapFormatError(f"{str(path)!r} lacks arrays {missing}")
        if data["format"].shape != () or str(data["format"]) != _FORMAT:
            raise SteelMapFormatError(f"{str(path)!r} is not a {_FORMAT!r} file")
        if data["version"].shape != () or int(data["version"]) != _VERSION:
            raise SteelMapFormatError(
                f"{str(path)!r} is version {data['version']!r}; this build reads {_VERSION}")
        params, tiles, index = data["params"], data["tiles"], data["tile_index"]
        if params.shape != (5,) or not np.isfinite(params).all():
            raise SteelMapFormatError(f"{str(path)!r}: params must be 5 finite numbers")
        t = int(data["tile_cells"])
        if (tiles.dtype != np.float32 or tiles.ndim != 3 or tiles.shape[1:] != (t, t)
                or index.dtype != np.int64 or index.shape != (len(tiles), 2)):
            raise SteelMapFormatError(
                f"{str(path)!r}: tiles {tiles.dtype} {tiles.shape} and tile_index "
                f"{index.dtype} {index.shape} do not match tile_cells {t}")
        if len({tuple(k) for k in index.tolist()}) != len(index):
            raise SteelMapFormatError(f"{str(path)!r}: duplicate tile indices")
        try:
            model = SensorModel(*(float(v) for v in params[1:]))
            out = cls(resolution_m=float(params[0]), tile_cells=t, model=model)
        except InvalidInputError as err:
            raise SteelMapFormatError(f"{str(path)!r}: {err}") from err
        if not np.isfinite(tiles).all() or (np.abs(tiles) > model.clamp_logodds + 1e-6).any():
            raise SteelMapFormatError(f"{str(path)!r}: log-odds outside the clamp range")
        out.frames_fused = int(data["frames_fused"])
        for (tx, ty), tile in zip(index.tolist(), tiles, strict=True):
            out._tiles[(tx, ty)] = np.array(tile, dtype=np.float32)
        return out


def _contour_region(z: NDArray[np.float32], origin: tuple[float, float], res: float,
                    level: float) -> shapely.Geometry:
    """The region ``z >= level`` of a grid sampled at cell centres, as polygons."""
    if z.size == 0 or not (z >= level).any():
        return shapely.MultiPolygon()
    # A border below the level closes every contour inside the grid.
    pad = np.pad(z, 1, constant_values=min(float(z.min()), level) - 1.0)
    xs = origin[0] + (np.arange(pad.shape[1]) - 0.5) * res
    ys = origin[1] + (np.arange(pad.shape[0]) - 0.5) * res
    gen = contourpy.contour_generator(xs, ys, pad, fill_type=contourpy.FillType.OuterOffset)
    points, offsets = gen.filled(level, np.inf)
    polys = []
    for pts, offs in zip(points, offsets, strict=True):
        rings = [pts[a:b] for a, b in itertools.pairwise(offs)]
        polys.append(shapely.Polygon(rings[0], rings[1:]))
    geom = shapely.union_all(np.array(polys, dtype=object))
    return geom if geom.is_valid else shapely.make_valid(geom)
