"""The robot's own steel, for its safety checks: what the stack has perceived or mapped.

The driver's gate and the motion controller check motion against steel the robot knows, not
against anything a command or a plan claims (and the path planner keeps a mission's route
on it, :mod:`bridgenav.services.path_planner`). Two sources, in ``map``:

- ``map/steel`` (the localizer's fused :class:`~bridgenav.steel_map.SteelMap`): once one has
  arrived, the newest is the robot's steel;
- until then, ``perception/structure``: the union of the cluster polygons of every structure
  perceived so far (a frame's structure covers the view ahead, not always the ground under
  the robot, so earlier frames are kept).

A message that does not convert (invalid polygons, a malformed map) is reported as an event
and changes nothing. Preparing a region costs tens to hundreds of milliseconds for a large
structure (its 1 cm raster), so it is done in a worker thread of its own
(:meth:`Service.thread`), never in a control loop: loops read :attr:`KnownSteel.region`,
which is replaced whole.
"""

from __future__ import annotations

import shapely

from bridgenav.msgs import SteelMapMsg, StructureMsg, keys
from bridgenav.pibc import SteelRegion, prepare_steel
from bridgenav.services.common import Latest, steel_of
from bridgenav.services.runner import Service
from bridgenav.steel_map import StateGrid, SteelMap

__all__ = ["KnownSteel"]


class KnownSteel:
    """The robot's steel as a prepared :class:`SteelRegion` (None before any is known), and
    as shapely polygons (:attr:`geometry`; with ``prepare=False`` only those, for a reader
    that plans rather than checks). With ``known=True``, :attr:`known` is the area the map has
    observed (None until a map arrives), for a planner that needs to know where the unseen
    begins."""

    def __init__(self, svc: Service, *, poll_s: float = 0.05, prepare: bool = True,
                 known: bool = False) -> None:
        self._svc = svc
        self._poll_s = poll_s
        self._prepare = prepare
        self._with_known = known
        self.geometry: shapely.Geometry | None = None
        self.known: shapely.Geometry | None = None
        self._structures = Latest(svc, keys.structure(svc.robot_id), StructureMsg)
        self._map = Latest(svc, keys.steel_map(svc.robot_id), SteelMapMsg)
        self._perceived: shapely.Geometry | None = None
        self._from_map = False
        self.region: SteelRegion | None = None
        self.source = "none"

    def start(self) -> KnownSteel:
        """Keep :attr:`region` up to date in a worker thread until the service stops.

        It first fetches the current map and structure from their latched publishers, so a
        restarted process knows the steel at once."""
        def loop() -> None:
            for key, kind, take in ((self._map.key, SteelMapMsg, self._take_map),
                                    (self._structures.key, StructureMsg, self._take_structure)):
                msg = self._svc.fetch(key, kind)
                if msg is not None:
                    with self._svc.guard(key, msg):
                        take(msg)
            while not self._svc.wait(self._poll_s):
                self.poll()

        self._svc.thread(loop, "known-steel")
        return self

    def poll(self) -> SteelRegion | None:
        """Take in what arrived since the last call; the current region."""
        for latest, take in ((self._map, self._take_map),
                             (self._structures, self._take_structure)):
            msg = latest.poll()
            if msg is not None:
                with self._svc.guard(latest.key, msg):
                    take(msg)
        return self.region

    def _take_map(self, msg: SteelMapMsg) -> None:
        grid = StateGrid(msg.states(), (msg.origin_x_m, msg.origin_y_m), msg.resolution_m)
        fused = SteelMap.from_states(grid)
        if self._with_known:
            self.known = fused.known_geometry()
        self._set(fused.steel_geometry())
        self._from_map = True
        self.source = f"map/steel of {msg.frames_fused} frames"

    def _take_structure(self, msg: StructureMsg) -> None:
        if self._from_map:
            return  # the fused map is the robot's steel from then on
        steel = steel_of(msg)
        if self._perceived is not None:
            # frames stream: most add nothing; re-preparing (a 1 cm raster) costs 50-700 ms
            if shapely.area(shapely.difference(steel, self._perceived)) < 1e-4:
                return
            steel = shapely.union(self._perceived, steel)
        self._perceived = steel
        self._set(steel)
        self.source = "perceived structures"

    def _set(self, steel: shapely.Geometry) -> None:
        region = prepare_steel(steel) if self._prepare else None
        self.geometry, self.region = steel, region
