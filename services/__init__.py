"""The bridgenav processes: each subscribes, calls the library, and publishes.

:data:`SERVICES` is the registry ``bridgenav run NAME`` reads: a name -> the ``run(settings)``
function and the settings class, both as ``"module:attribute"`` strings imported only when
that service starts (so importing this package stays light and transport-free).

Beside the processes: :mod:`~bridgenav.services.launcher` starts them (process handles,
ports, generated settings files), :mod:`~bridgenav.services.observer` watches a running
stack through its door, and :mod:`~bridgenav.services.demo` with
:mod:`~bridgenav.services.report` is the demo mission.
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["SERVICES", "ServiceEntry"]


class ServiceEntry(NamedTuple):
    """Where a service's ``run(settings)`` and its settings class live.

    ``daemon`` is False for the tools that run under the same runner but are started by hand
    for a while (``bridgenav record``, ``replay``, ``view``): they have no systemd unit.
    """

    target: str
    settings: str
    daemon: bool = True


SERVICES: dict[str, ServiceEntry] = {
    "hub": ServiceEntry("bridgenav.services.hub:run", "bridgenav.config:HubSettings"),
    "sim_robot": ServiceEntry("bridgenav.services.sim_robot:run",
                              "bridgenav.config:SimRobotSettings"),
    "perception": ServiceEntry("bridgenav.services.perception:run",
                               "bridgenav.config:PerceptionSettings"),
    "route_planner": ServiceEntry("bridgenav.services.route_planner:run",
                                  "bridgenav.config:RoutePlannerSettings"),
    "path_planner": ServiceEntry("bridgenav.services.path_planner:run",
                                 "bridgenav.config:PathPlannerSettings"),
    "motion_controller": ServiceEntry("bridgenav.services.motion_controller:run",
                                      "bridgenav.config:MotionControllerSettings"),
    "mission": ServiceEntry("bridgenav.services.mission:run", "bridgenav.config:MissionSettings"),
    "recorder": ServiceEntry("bridgenav.services.recorder:run",
                             "bridgenav.config:RecorderSettings", daemon=False),
    "replay": ServiceEntry("bridgenav.services.replay:run", "bridgenav.config:ReplaySettings",
                           daemon=False),
    "view": ServiceEntry("bridgenav.services.view:run", "bridgenav.config:ViewSettings",
                         daemon=False),
    "localizer": ServiceEntry("bridgenav.services.localizer:run",
                              "bridgenav.config:LocalizerSettings"),
}
