"""The localizer's saved state (:meth:`Localizer.save` / :meth:`Localizer.restore`): what a
restarted process continues from."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from bridgenav.localization import (
    MAP_FILE,
    STATE_FILE,
    Localizer,
    LocalizerStateError,
    compose,
    plane_frame,
)
from bridgenav.sim.camera import DepthCamera
from bridgenav.sim.structures import make_structure


@pytest.fixture(scope="module")
def corrected() -> Localizer:
    """A localizer that anchored a map on the cross and corrected a frame's odometry."""
    s, cam = make_structure("cross"), DepthCamera()
    view, start = cam.view_xy(), np.asarray(s.view_pose)
    truth = compose(start, [0.15, 0.0, 0.05])
    odom = truth + np.array([0.03, -0.02, math.radians(0.6)])
    loc = Localizer()
    for seed, (pose, at) in enumerate(((start, start), (truth, odom)), start=1):
        shot = cam.capture(s, pose, seed=seed)
        out = loc.process(plane_frame(shot.points, shot.extrinsic), view, at,
                          stamp_ns=seed * 1_000)
        assert out.error is None, out.error
    assert np.hypot(*(loc.map_pose(odom) - truth)[:2]) < 0.01
    return loc


def test_restore_gives_back_the_map_and_the_correction(corrected: Localizer,
                                                       tmp_path: Path) -> None:
    corrected.save(tmp_path)
    back = Localizer.restore(tmp_path)
    assert back is not None
    np.testing.assert_array_equal(back.map_from_odom, corrected.map_from_odom)
    assert back.max_correction() == corrected.max_correction()
    assert back.map.frames_fused == corrected.map.frames_fused == 2
    assert back.map.steel_geometry().equals(corrected.map.steel_geometry())
    assert back.mode == "dead_reckoning"  # until its next frame registers
    assert back.map_stamp_ns == corrected.map_stamp_ns == 2_000  # the saved map's newest frame


def test_the_state_alone_keeps_the_last_map(corrected: Localizer, tmp_path: Path) -> None:
    corrected.save(tmp_path)
    written = (tmp_path / MAP_FILE).stat().st_mtime_ns
    corrected.map_stamp_ns = 3_000  # a newer frame fused, the map not saved with it
    try:
        corrected.save(tmp_path, with_map=False)
    finally:
        corrected.map_stamp_ns = 2_000
    assert (tmp_path / MAP_FILE).stat().st_mtime_ns == written
    back = Localizer.restore(tmp_path)
    assert back is not None and back.map_stamp_ns == 2_000  # the stamp of the map on disk


def test_an_empty_directory_holds_no_state(tmp_path: Path) -> None:
    assert Localizer.restore(tmp_path) is None


@pytest.mark.parametrize("state", [
    "{not json", "[]", json.dumps({"format": "other/1"}),
    json.dumps({"format": "bridgenav.localizer/1", "map_from_odom": [0, 0],
                "travel": [0, 0], "prev_odom": None}),
    json.dumps({"format": "bridgenav.localizer/1", "map_from_odom": [0, 0, float("nan")],
                "travel": [0, 0], "prev_odom": None}),
    json.dumps({"format": "bridgenav.localizer/1", "map_from_odom": [0, 0, 0]}),
])
def test_a_state_that_cannot_be_read_names_its_file(corrected: Localizer, tmp_path: Path,
                                                    state: str) -> None:
    corrected.save(tmp_path)
    (tmp_path / STATE_FILE).write_text(state)
    with pytest.raises(LocalizerStateError, match=re.escape(STATE_FILE)):
        Localizer.restore(tmp_path)


def test_a_state_without_its_map(corrected: Localizer, tmp_path: Path) -> None:
    corrected.save(tmp_path)
    (tmp_path / MAP_FILE).unlink()
    with pytest.raises(LocalizerStateError, match=r"no steel_map\.npz"):
        Localizer.restore(tmp_path)
    (tmp_path / MAP_FILE).write_bytes(b"PK\x03\x04 torn")
    with pytest.raises(LocalizerStateError, match="corrupt"):
        Localizer.restore(tmp_path)
