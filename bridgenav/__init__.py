"""bridgenav: navigation for a magnetic steel-bridge inspection robot in mobile mode.

The package holds pure algorithms (no transport, no global state, no printing). The wire
contract lives in :mod:`bridgenav.msgs` and the processes in :mod:`bridgenav.services`.
"""

from bridgenav.errors import (
    BridgenavError,
    ConvergenceWarning,
    DegenerateInputWarning,
    InfeasibleError,
    InvalidInputError,
)

__all__ = [
    "BridgenavError",
    "ConvergenceWarning",
    "DegenerateInputWarning",
    "InfeasibleError",
    "InvalidInputError",
]
__version__ = "0.1.0"
