"""The bridgenav processes: each subscribes, calls the library, and publishes.

:data:`SERVICES` is the registry ``bridgenav run NAME`` reads: a name -> the ``run(settings)``
function and the settings class, both as ``"module:attribute"`` strings imported only when
that service starts (so importing this package stays light and transport-free).
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["SERVICES", "ServiceEntry"]


class ServiceEntry(NamedTuple):
    """Where a service's ``run(settings)`` and its settings class live."""

    target: str
    settings: str


SERVICES: dict[str, ServiceEntry] = {
    "hub": ServiceEntry("bridgenav.services.hub:run", "bridgenav.config:HubSettings"),
}
