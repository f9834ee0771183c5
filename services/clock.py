"""The time a service reads: the wall clock, or the stack's simulated clock.

Every duration a service works with (rates, timeouts, ages, a command's expiry, a
trajectory's time) is in the time of its :class:`Clock`, which
:class:`~bridgenav.config.SimClock` configures: the wall clock by default, or a clock that
runs ``scale`` times faster from a shared epoch, so that a simulated mission finishes in a
fraction of its driving time. Process health (the systemd watchdog, the runner's heartbeat)
and measured computation stay on the wall clock.
"""

from __future__ import annotations

import time

from bridgenav.config import SimClock

__all__ = ["Clock"]


class Clock:
    """Time on the stack's clock: ``epoch_ns + scale * (wall - epoch_ns)``; every method is
    O(1).

    Parameters
    ----------
    settings : the scale and epoch (default: the wall clock).
    """

    def __init__(self, settings: SimClock | None = None) -> None:
        settings = settings or SimClock()
        self.scale = settings.scale
        self.epoch_ns = settings.epoch_ns

    @property
    def simulated(self) -> bool:
        """True when this clock runs faster than the wall clock."""
        return self.scale != 1.0

    def now_ns(self) -> int:
        """Now, in ns since the Unix epoch: message stamps and expiries."""
        wall = time.time_ns()
        if not self.simulated:
            return wall
        return self.epoch_ns + int((wall - self.epoch_ns) * self.scale)

    def monotonic(self) -> float:
        """A monotonic time in seconds, for intervals within one process."""
        return time.monotonic() * self.scale

    def wall_s(self, duration_s: float) -> float:
        """The wall seconds that ``duration_s`` of this clock's seconds take."""
        return duration_s / self.scale
