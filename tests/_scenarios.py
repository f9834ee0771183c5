"""Scenarios that more than one test drives."""

from __future__ import annotations

from bridgenav.sim.mission import entry_pose
from bridgenav.sim.structures import make_structure

#: A structure larger than one view: the I of seed 9, from its entry pose, is inspected in
#: three frames. Its flanges are the widest of seeds 1-12 (0.62-0.66 m): ``simulate_mission``
#: completes it with the feet 7 cm inside the steel, which leaves the stack's 4 cm margin
#: room for the map's error at the turns (seed 1 from one flange failed a turn at 4 cm).
MULTI_FRAME_SHAPE, MULTI_FRAME_SEED = "I", 9
MULTI_FRAME_START = tuple(round(float(v), 4) for v in entry_pose(
    make_structure(MULTI_FRAME_SHAPE, seed=MULTI_FRAME_SEED)))
