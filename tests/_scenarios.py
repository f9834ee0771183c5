"""Scenarios that more than one test drives."""

from __future__ import annotations

import math

#: A structure larger than one view: the I (seed 1) from one flange, facing its free end, so
#: that the first frame shows a bar and a half and the rest is behind the camera.
MULTI_FRAME_SHAPE, MULTI_FRAME_SEED = "I", 1
MULTI_FRAME_START = (1.06, -0.45, -math.pi / 2)
