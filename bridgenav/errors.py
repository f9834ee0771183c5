"""The errors and warnings bridgenav raises on purpose.

The tree is sorted by what a caller can do about it:

- :class:`InvalidInputError` (also a :class:`ValueError`): the input is wrong; fix it.
  :class:`CloudFormatError` narrows it to a point-cloud file that does not parse.
- :class:`InfeasibleError`: the input is well formed but has no solution
  (:class:`NoPlaneError`, :class:`NoRouteError`, :class:`NoPathError`,
  :class:`TurnImpossibleError`, :class:`SegmentationError`, :class:`NoSteelInViewError`).

Every message names the bad value and what was expected.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # rrt imports this module
    from bridgenav.rrt import PartialPath

__all__ = [
    "BridgenavError",
    "CloudFormatError",
    "ConvergenceWarning",
    "DegenerateInputWarning",
    "InfeasibleError",
    "InvalidInputError",
    "MapContradictionError",
    "NoPathError",
    "NoPlaneError",
    "NoRouteError",
    "NoSteelInViewError",
    "SegmentationError",
    "TurnImpossibleError",
]


class BridgenavError(Exception):
    """Base of every error bridgenav raises on purpose."""


class InvalidInputError(BridgenavError, ValueError):
    """An argument has the wrong shape, type, range, or holds NaN/Inf where it must not."""


class MapContradictionError(InvalidInputError):
    """A frame contradicts the map: steel where the map says empty, or none where it had
    steel."""


class CloudFormatError(InvalidInputError):
    """A point-cloud file is truncated, corrupt, or of an unsupported format."""


class InfeasibleError(BridgenavError):
    """The input is valid but the requested result does not exist."""


class NoPlaneError(InfeasibleError):
    """No dominant plane (the steel surface) was found in a cloud."""


class NoSteelInViewError(InfeasibleError):
    """The simulated camera sees no steel from the given pose (an empty frame)."""


class SegmentationError(InfeasibleError):
    """A cloud cannot be segmented into bars and junctions (too sparse, degenerate)."""


class NoRouteError(InfeasibleError):
    """No walk covers the required edges from start to end (e.g. a disconnected graph)."""


class NoPathError(InfeasibleError):
    """No footprint-safe path joins two poses within the planner's budget.

    ``partial``: how far the plan got (:class:`bridgenav.rrt.PartialPath`, None when there
    is nothing to tell): the robot may drive that far and look again.
    """

    def __init__(self, message: str, *, partial: PartialPath | None = None) -> None:
        super().__init__(message)
        self.partial = partial


class TurnImpossibleError(NoPathError):
    """No mobile-mode turn keeps both feet on steel here (inch-worm mode would be needed)."""


class ConvergenceWarning(UserWarning):
    """An iterative fit (EM, RANSAC) stopped before it converged."""


class DegenerateInputWarning(UserWarning):
    """The input is valid but degenerate (sparse cluster, collinear points); results are weak."""
