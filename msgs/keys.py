"""Key expressions of bridgenav, built in one place (DESIGN.md, "Processes and key expressions").

Every key lives under ``bridgenav/<robot_id>/``::

    sensor/cloud          PointCloudMsg      sim_robot (or the driver) -> localizer, perception
                                             (robot_pose in odom, view_xy in base_link)
    state/odom            RobotPoseMsg       sim_robot (or the driver) -> localizer (in odom)
    state/pose            RobotPoseMsg       localizer -> perception, motion_controller, mission
                                             (in map: T_map_odom o odom, at the odom rate)
    state/localization    LocalizationStatusMsg localizer -> anyone (registered or
                                             dead-reckoning, T_map_odom)
    map/steel             SteelMapMsg        localizer -> anyone (on change; also a queryable)
    sim/truth_pose        RobotPoseMsg       sim_robot -> tests and observers only (in map);
                                             no service may read it
    perception/structure  StructureMsg       perception -> planners, mission
    plan/route            RouteMsg           route_planner -> path_planner, mission
    plan/path             PathMsg            path_planner -> motion_controller, mission
    control/trajectory    TrajectoryMsg      motion_controller -> mission
    control/cmd_vel       VelocityCommandMsg motion_controller -> sim_robot
    control/progress      ControlProgressMsg motion_controller -> mission
    mission/goal          MissionGoalMsg     mission -> route_planner
    mission/status        MissionStatusMsg   mission -> anyone
    mission/bridge        StructureMsg       mission -> route_planner, path_planner, observers
                                             (bridge mode: the bridge graph of the route to
                                             the next frame, stable cluster ids)
    health/<process>      liveliness token   each process
    events/<process>      ErrorEventMsg      each process

Robot ids and process names are validated: 1-64 characters of ``[A-Za-z0-9_-]``, starting
with a letter or digit, so they can never inject ``/``, ``*``, ``$`` or ``?`` into a key.

>>> cloud("ara1")
'bridgenav/ara1/sensor/cloud'
>>> health_all()
'bridgenav/*/health/*'
"""

from __future__ import annotations

import re

from bridgenav.errors import InvalidInputError

__all__ = [
    "DEFAULT_ROBOT_ID",
    "ROOT",
    "TOPICS",
    "bridge",
    "cloud",
    "cmd_vel",
    "events",
    "events_all",
    "everything",
    "goal",
    "health",
    "health_all",
    "localization",
    "odom",
    "parse_health",
    "path",
    "pose",
    "progress",
    "robot_root",
    "route",
    "status",
    "steel_map",
    "structure",
    "trajectory",
    "truth_pose",
    "validate_name",
]

ROOT = "bridgenav"
DEFAULT_ROBOT_ID = "ara1"
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")

#: topic suffix -> message kind carried there (``health/*`` carries liveliness tokens only).
TOPICS: dict[str, str] = {
    "sensor/cloud": "point_cloud",
    "state/pose": "robot_pose",
    "state/odom": "robot_pose",
    "state/localization": "localization_status",
    "map/steel": "steel_map",
    "sim/truth_pose": "robot_pose",
    "perception/structure": "structure",
    "plan/route": "route",
    "plan/path": "path",
    "control/trajectory": "trajectory",
    "control/cmd_vel": "velocity_command",
    "control/progress": "control_progress",
    "mission/goal": "mission_goal",
    "mission/status": "mission_status",
    "mission/bridge": "structure",
}


def validate_name(name: str, what: str = "robot id") -> str:
    """Return ``name`` if it is a valid robot id or process name, else raise.

    Raises
    ------
    InvalidInputError : ``name`` is not 1-64 characters of ``[A-Za-z0-9_-]`` starting with a
        letter or digit.
    """
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise InvalidInputError(
            f"{what} {name!r} is invalid; expected 1-64 characters of [A-Za-z0-9_-] "
            "starting with a letter or digit"
        )
    return name


def robot_root(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """``bridgenav/<robot_id>``."""
    return f"{ROOT}/{validate_name(robot_id)}"


def _topic(robot_id: str, suffix: str) -> str:
    return f"{robot_root(robot_id)}/{suffix}"


def cloud(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """Point clouds from the depth camera (:class:`~bridgenav.msgs.PointCloudMsg`)."""
    return _topic(robot_id, "sensor/cloud")


def pose(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """The localised robot pose in ``map`` (:class:`~bridgenav.msgs.RobotPoseMsg`)."""
    return _topic(robot_id, "state/pose")


def odom(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """The odometry pose in ``odom`` (:class:`~bridgenav.msgs.RobotPoseMsg`)."""
    return _topic(robot_id, "state/odom")


def localization(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """The localizer's status (:class:`~bridgenav.msgs.LocalizationStatusMsg`)."""
    return _topic(robot_id, "state/localization")


def steel_map(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """The fused steel map in ``map`` (:class:`~bridgenav.msgs.SteelMapMsg`); published on
    change and served by a queryable on the same key."""
    return _topic(robot_id, "map/steel")


def truth_pose(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """The simulator's true pose in ``map`` (:class:`~bridgenav.msgs.RobotPoseMsg`), for
    scoring only: no service reads it."""
    return _topic(robot_id, "sim/truth_pose")


def structure(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """Perceived structure (:class:`~bridgenav.msgs.StructureMsg`)."""
    return _topic(robot_id, "perception/structure")


def route(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """The inspection route (:class:`~bridgenav.msgs.RouteMsg`)."""
    return _topic(robot_id, "plan/route")


def path(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """The footprint-safe path (:class:`~bridgenav.msgs.PathMsg`)."""
    return _topic(robot_id, "plan/path")


def trajectory(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """The trajectory being tracked (:class:`~bridgenav.msgs.TrajectoryMsg`)."""
    return _topic(robot_id, "control/trajectory")


def cmd_vel(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """Velocity commands (:class:`~bridgenav.msgs.VelocityCommandMsg`)."""
    return _topic(robot_id, "control/cmd_vel")


def progress(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """Tracking progress of the motion controller (:class:`~bridgenav.msgs.ControlProgressMsg`)."""
    return _topic(robot_id, "control/progress")


def goal(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """Mission goals (:class:`~bridgenav.msgs.MissionGoalMsg`)."""
    return _topic(robot_id, "mission/goal")


def status(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """Mission status (:class:`~bridgenav.msgs.MissionStatusMsg`)."""
    return _topic(robot_id, "mission/status")


def bridge(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """The bridge graph a whole-bridge mission plans on (:class:`~bridgenav.msgs.StructureMsg`)."""
    return _topic(robot_id, "mission/bridge")


def health(robot_id: str, process: str) -> str:
    """The liveliness token of one process."""
    return _topic(robot_id, f"health/{validate_name(process, 'process name')}")


def events(robot_id: str, process: str) -> str:
    """The error events of one process (:class:`~bridgenav.msgs.ErrorEventMsg`)."""
    return _topic(robot_id, f"events/{validate_name(process, 'process name')}")


def health_all(robot_id: str | None = None) -> str:
    """Every liveliness token of one robot, or of every robot when ``robot_id`` is None."""
    return f"{ROOT}/{'*' if robot_id is None else validate_name(robot_id)}/health/*"


def events_all(robot_id: str | None = None) -> str:
    """Every error-event key of one robot, or of every robot."""
    return f"{ROOT}/{'*' if robot_id is None else validate_name(robot_id)}/events/*"


def everything(robot_id: str | None = None) -> str:
    """Every key of one robot, or of every robot."""
    return f"{ROOT}/{'*' if robot_id is None else validate_name(robot_id)}/**"


def parse_health(key: str) -> tuple[str, str]:
    """``(robot_id, process)`` of a health key.

    Raises
    ------
    InvalidInputError : ``key`` is not ``bridgenav/<robot_id>/health/<process>``.

    >>> parse_health("bridgenav/ara1/health/perception")
    ('ara1', 'perception')
    """
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != ROOT or parts[2] != "health":
        raise InvalidInputError(f"{key!r} is not a bridgenav health key")
    return validate_name(parts[1]), validate_name(parts[3], "process name")
