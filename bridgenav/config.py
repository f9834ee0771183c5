"""Settings of the bridgenav processes (pydantic-settings), one class per process.

Sources, highest priority first:

1. keyword arguments (tests, the demo);
2. environment variables ``BRIDGENAV_<FIELD>``, ``__`` between nesting levels
   (``BRIDGENAV_ROBOT_ID=ara2``, ``BRIDGENAV_ZENOH__CONNECT='["tcp/10.0.0.2:7447"]'``), as
   systemd's ``EnvironmentFile=`` sets them;
3. a TOML file named explicitly (``bridgenav run SERVICE --config FILE``); a named file that
   does not exist is an error, never a silent fall-back to defaults;
4. the defaults below.

Unknown keys are errors and defaults are validated. ``PYDANTIC_SETTINGS_DEBUG=1`` shows which
source won. Only the services and the CLI import this module; the algorithms never do.

The Zenoh part is either a JSON5 file (``zenoh.config_file``, the deployed case: the file is
used as it is) or built from explicit endpoints (tests, the demo): multicast scouting off,
``transport/link/tx/lease`` about 1 s, a client that keeps retrying its ``connect`` endpoints.
"""

from __future__ import annotations

import contextvars
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from pydantic_settings import (
    BaseSettings,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    TomlConfigSettingsSource,
)

from bridgenav.errors import InvalidInputError
from bridgenav.goal import EndPolicy
from bridgenav.mission import MAX_REPLANS, Deadlines, Stages

__all__ = [
    "DOOR",
    "Feet",
    "HubSettings",
    "HubZenoh",
    "MissionSettings",
    "MotionControllerSettings",
    "PathPlannerSettings",
    "PerceptionSettings",
    "RecorderSettings",
    "ReplaySettings",
    "RoutePlannerSettings",
    "ServiceSettings",
    "SimRobotSettings",
    "StagesGroup",
    "ViewSettings",
    "ZenohSettings",
    "load_settings",
]

#: The robot's one documented way in: the hub listens here; every service and outside
#: client (``bridgenav status``, a base-station laptop) connects here.
DOOR = "tcp/127.0.0.1:7447"

_ENDPOINT = r"^(tcp|udp|tls|quic|ws|unixsock-stream|unixpipe)/\S+$"
Endpoint = Annotated[str, Field(pattern=_ENDPOINT, description="a Zenoh locator, e.g. tcp/H:P")]
_NAME = r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$"

# Library defaults, the one place each number is written: the settings take theirs from here.
_DEADLINES = Deadlines()
_STAGES = Stages()

_TOML_FILE: contextvars.ContextVar[Path | None] = contextvars.ContextVar(
    "bridgenav_toml_file", default=None
)


class _Group(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True)


class ZenohSettings(_Group):
    """How a process joins Zenoh: a JSON5 file, or explicit endpoints.

    With ``config_file`` set, that file is the whole Zenoh configuration and the other fields
    are ignored (the deployed case; see ``deploy/zenoh/``). Without it, a configuration is
    built from the fields below.
    """

    config_file: Path | None = Field(
        None, description="Zenoh JSON5 configuration file; when set, used as it is"
    )
    mode: Literal["client", "peer", "router"] = Field(
        "client", description="client of the machine's hub (router) by default"
    )
    connect: tuple[Endpoint, ...] = Field((DOOR,), description="endpoints to connect to")
    listen: tuple[Endpoint, ...] = Field((), description="endpoints to listen on")
    lease_ms: Annotated[int, Field(ge=200, le=60_000)] = Field(
        1000, description="transport/link/tx/lease: how fast a frozen process is noticed"
    )
    multicast_scouting: bool = Field(False, description="scouting/multicast/enabled")
    gossip_scouting: bool = Field(False, description="scouting/gossip/enabled")
    connect_timeout_s: Annotated[float, Field(ge=0, le=3600)] | None = Field(
        None, description="give up connecting after this long; None retries for ever"
    )
    retry_max_s: Annotated[float, Field(gt=0, le=60)] = Field(
        1.0, description="longest wait between two connection attempts"
    )
    shared_memory: bool = Field(True, description="transport/shared_memory/enabled")

    @field_validator("config_file")
    @classmethod
    def _file_exists(cls, v: Path | None) -> Path | None:
        if v is not None and not v.is_file():
            raise ValueError(f"Zenoh config file {str(v)!r} does not exist")
        return v

    def overrides(self) -> dict[str, Any]:
        """The configuration built from the fields, as ``{json5 path: value}`` insertions.

        Empty when :attr:`config_file` is set.
        """
        if self.config_file is not None:
            return {}
        out: dict[str, Any] = {
            "mode": self.mode,
            "connect/endpoints": list(self.connect),
            "listen/endpoints": list(self.listen),
            "scouting/multicast/enabled": self.multicast_scouting,
            "scouting/gossip/enabled": self.gossip_scouting,
            "transport/link/tx/lease": self.lease_ms,
            "transport/shared_memory/enabled": self.shared_memory,
        }
        if self.connect:
            timeout = -1 if self.connect_timeout_s is None else int(self.connect_timeout_s * 1e3)
            out["connect/timeout_ms"] = timeout
            out["connect/exit_on_failure"] = self.connect_timeout_s is not None
            out["connect/retry"] = {
                "period_init_ms": min(100, int(self.retry_max_s * 1e3)),
                "period_max_ms": int(self.retry_max_s * 1e3),
                "period_increase_factor": 2,
            }
        return out


class HubZenoh(ZenohSettings):
    """The hub's Zenoh group: a router listening on the door, connecting nowhere."""

    mode: Literal["client", "peer", "router"] = Field("router", description="the hub routes")
    connect: tuple[Endpoint, ...] = Field((), description="other routers to join, if any")
    listen: tuple[Endpoint, ...] = Field((DOOR,), description="the door")


class ServiceSettings(BaseSettings):
    """What every bridgenav process shares: who it is, how it joins Zenoh, how it logs."""

    model_config = SettingsConfigDict(
        env_prefix="BRIDGENAV_",
        env_nested_delimiter="__",
        extra="forbid",
        validate_default=True,
        frozen=True,
    )
    #: The process name: the default of :attr:`instance`, used in keys and logs.
    service_name: ClassVar[str] = "service"

    robot_id: str = Field("ara1", pattern=_NAME, description="the robot this stack drives")
    instance: str | None = Field(
        None, pattern=_NAME,
        description="name in health/events keys; defaults to the service name",
    )
    zenoh: ZenohSettings = ZenohSettings()
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"
    log_format: Literal["auto", "journal", "plain"] = Field(
        "auto", description="journal: <N> priority prefixes, no timestamps (auto under systemd)"
    )

    @property
    def name(self) -> str:
        """The name this process uses in its health and events keys."""
        return self.instance or self.service_name

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        sources: list[PydanticBaseSettingsSource] = [init_settings, env_settings]
        toml_file = _TOML_FILE.get()
        if toml_file is not None:
            sources.append(TomlConfigSettingsSource(settings_cls, toml_file=toml_file))
        return tuple(sources)


class HubSettings(ServiceSettings):
    """The hub: a Zenoh router session, its machine's one door (``bridgenav run hub``)."""

    service_name: ClassVar[str] = "hub"
    zenoh: HubZenoh = HubZenoh()


class Limits(_Group):
    """Motion limits (DESIGN.md, "The robot")."""

    max_speed_mps: Annotated[float, Field(gt=0, le=2, description="limit on |v|")] = 0.2
    max_yaw_rate_radps: Annotated[float, Field(gt=0, le=5, description="limit on |omega|")] = 0.6
    max_accel_mps2: Annotated[float, Field(gt=0, le=5, description="limit on |a|")] = 0.3
    max_jerk_mps3: Annotated[float, Field(gt=0, le=50, description="limit on |jerk|")] = 1.5


class Feet(_Group):
    """The two magnetic feet (DESIGN.md, "The robot")."""

    foot_spacing_m: Annotated[
        float, Field(gt=0, le=5, description="distance between the foot centres")
    ] = 0.40
    foot_length_m: Annotated[float, Field(gt=0, le=2, description="foot size along x")] = 0.18
    foot_width_m: Annotated[float, Field(gt=0, le=2, description="foot size across")] = 0.22


Shape = Literal["L", "T", "cross", "K", "I", "truss", "grid"]


class SimRobotSettings(ServiceSettings):
    """The simulated robot: structure, camera and kinematics."""

    service_name: ClassVar[str] = "sim_robot"
    shape: Shape = Field("cross", description="simulated structure (bridgenav.sim.structures)")
    structure_seed: Annotated[int, Field(ge=0)] = Field(
        0, description="structure seed: 0 the nominal shape, others draw widths and angles"
    )
    start_pose: tuple[float, float, float] | None = Field(
        None, description="initial pose x_m, y_m, yaw_rad in map; default the view pose"
    )
    cloud_rate_hz: Annotated[float, Field(ge=0, le=30)] = Field(
        0.0, description="clouds per second; 0: only on request (a goal with request_frame)"
    )
    pose_rate_hz: Annotated[float, Field(gt=0, le=500, description="poses per second")] = 50.0
    step_rate_hz: Annotated[float, Field(ge=100, le=2000)] = Field(
        200.0, description="kinematics steps per second; command expiry is checked each step"
    )
    camera_mount: Literal["mast", "paper"] = Field("mast", description="camera extrinsic")
    slip_v: Annotated[float, Field(gt=0.5, le=1.5)] = Field(
        0.97, description="achieved / commanded linear velocity (wheel slip)"
    )
    slip_omega: Annotated[float, Field(gt=0.5, le=1.5)] = Field(
        0.97, description="achieved / commanded yaw rate"
    )
    noise_v_mps: Annotated[float, Field(ge=0, le=0.5)] = Field(
        0.005, description="standard deviation of the achieved linear velocity per step"
    )
    noise_omega_radps: Annotated[float, Field(ge=0, le=1)] = Field(
        0.01, description="standard deviation of the achieved yaw rate per step"
    )
    seed: Annotated[int, Field(ge=0, description="seed of the simulated sensor noise")] = 0
    feet: Feet = Feet()


class PerceptionSettings(ServiceSettings):
    """Perception: cloud -> structure."""

    service_name: ClassVar[str] = "perception"


class RoutePlannerSettings(ServiceSettings):
    """Route planner: structure + goal -> route."""

    service_name: ClassVar[str] = "route_planner"
    method: Literal["exact", "paper"] = Field("exact", description="postman solver")
    structure_wait_s: Annotated[float, Field(gt=0, le=600)] = Field(
        60.0, description="how long a goal waits for its structure before it is an error"
    )


class PathPlannerSettings(ServiceSettings):
    """Path planner: route + structure -> path."""

    service_name: ClassVar[str] = "path_planner"
    margin_m: Annotated[float, Field(ge=0, le=0.2)] = Field(
        0.02, description="feet stay this far inside the perceived steel (perception and "
        "tracking errors)"
    )
    time_budget_s: Annotated[float, Field(gt=0, le=60)] = Field(
        2.0, description="search time per leg"
    )
    seed: Annotated[int, Field(ge=0, description="seed of RRT-Connect and the smoother")] = 0
    structure_wait_s: Annotated[float, Field(gt=0, le=600)] = Field(
        10.0, description="how long a route waits for the structure it was planned on"
    )
    feet: Feet = Feet()


class MotionControllerSettings(ServiceSettings):
    """Motion controller: path + pose -> trajectory and velocity commands."""

    service_name: ClassVar[str] = "motion_controller"
    control_rate_hz: Annotated[float, Field(gt=0, le=500, description="command rate")] = 50.0
    command_ttl_s: Annotated[
        float, Field(gt=0, le=5, description="a command expires this long after it is sent")
    ] = 0.2
    pose_timeout_s: Annotated[float, Field(gt=0, le=10)] = Field(
        0.5, description="tracking aborts (zero command) when the pose is older than this"
    )
    settle_s: Annotated[float, Field(ge=0, le=60)] = Field(
        3.0, description="time allowed after the trajectory's end to reach its last pose"
    )
    goal_tolerance_m: Annotated[float, Field(gt=0, le=1)] = Field(
        0.03, description="the end is reached within this distance of the last pose"
    )
    progress_rate_hz: Annotated[float, Field(gt=0, le=50)] = Field(
        2.0, description="control/progress messages per second while tracking"
    )
    limit_fraction: Annotated[float, Field(gt=0, le=1)] = Field(
        0.9, description="trajectories use this fraction of every limit, so the tracker "
        "keeps authority to catch up (wheel slip)"
    )
    limits: Limits = Limits()
    feet: Feet = Feet()


class StagesGroup(_Group):
    """The process (health/events name) serving each stage of a frame
    (:class:`bridgenav.mission.Stages`, whose defaults these are)."""

    robot: str = Field(_STAGES.robot, pattern=_NAME,
                       description="publishes clouds and poses: the simulator or the driver")
    perception: str = Field(_STAGES.perception, pattern=_NAME, description="cloud -> structure")
    route_planner: str = Field(_STAGES.route_planner, pattern=_NAME,
                               description="structure + goal -> route")
    path_planner: str = Field(_STAGES.path_planner, pattern=_NAME, description="route -> path")
    motion_controller: str = Field(_STAGES.motion_controller, pattern=_NAME,
                                   description="path -> trajectory and tracking")

    @model_validator(mode="after")
    def _distinct(self) -> StagesGroup:
        self.model()  # InvalidInputError is a ValueError: pydantic reports it as invalid
        return self

    def model(self) -> Stages:
        """The library's :class:`~bridgenav.mission.Stages`."""
        return Stages(**self.model_dump())


class MissionSettings(ServiceSettings):
    """The mission executive."""

    service_name: ClassVar[str] = "mission"
    stages: StagesGroup = StagesGroup()
    services: tuple[Annotated[str, Field(pattern=_NAME)], ...] | None = Field(
        None, description="services whose liveliness tokens must be present before a "
        "mission; default every stage's service"
    )
    autostart: bool = Field(True, description="start a mission once every service is live")
    end: EndPolicy = Field("farthest", description="where a route ends")
    services_timeout_s: Annotated[float, Field(gt=0, le=3600)] = Field(
        30.0, description="how long to wait for every service's liveliness token"
    )
    frame_timeout_s: Annotated[float, Field(gt=0, le=3600)] = Field(
        _DEADLINES.frame_s, description="from the goal to the structure of the requested frame"
    )
    route_timeout_s: Annotated[float, Field(gt=0, le=3600)] = Field(
        _DEADLINES.route_s, description="from the structure to the route"
    )
    path_timeout_s: Annotated[float, Field(gt=0, le=3600)] = Field(
        _DEADLINES.path_s,
        description="from the route to the path (the planner searches leg by leg)"
    )
    trajectory_timeout_s: Annotated[float, Field(gt=0, le=3600)] = Field(
        _DEADLINES.trajectory_s, description="from the path to the controller's trajectory"
    )
    execution_factor: Annotated[float, Field(gt=0, le=100)] = Field(
        _DEADLINES.execution_factor,
        description="execution may take the trajectory's duration times this plus the slack"
    )
    execution_slack_s: Annotated[float, Field(ge=0, le=3600)] = Field(
        _DEADLINES.execution_slack_s,
        description="execution may take the trajectory's duration times the factor plus this"
    )
    services_back_timeout_s: Annotated[float, Field(gt=0, le=3600)] = Field(
        _DEADLINES.services_back_s,
        description="how long a frame stays paused for a lost service to come back"
    )
    max_replans: Annotated[int, Field(ge=0, le=100)] = Field(
        MAX_REPLANS, description="re-plans of one frame after lost services before it fails"
    )
    status_rate_hz: Annotated[float, Field(gt=0, le=50)] = Field(
        2.0, description="mission/status messages per second"
    )

    @property
    def required_services(self) -> tuple[str, ...]:
        """The services that must be live before a mission (:attr:`services`, default every
        stage's service)."""
        return self.services if self.services is not None else self.stages.model().all

    def deadlines(self) -> Deadlines:
        """The executive's :class:`~bridgenav.mission.Deadlines` from these timeouts."""
        return Deadlines(
            frame_s=self.frame_timeout_s, route_s=self.route_timeout_s,
            path_s=self.path_timeout_s, trajectory_s=self.trajectory_timeout_s,
            execution_factor=self.execution_factor, execution_slack_s=self.execution_slack_s,
            services_back_s=self.services_back_timeout_s,
        )



class RecorderSettings(ServiceSettings):
    """The recorder: everything seen through the door into an MCAP file (``bridgenav record``)."""

    service_name: ClassVar[str] = "recorder"
    out: Path = Field(description="the MCAP file to write (replaced if it exists)")
    keys: str = Field("bridgenav/**", min_length=1,
                      description="key expression to record (messages and liveliness tokens)")
    duration_s: Annotated[float, Field(gt=0, le=7 * 86400)] | None = Field(
        None, description="stop after this long; None records until SIGINT/SIGTERM"
    )
    flush_s: Annotated[float, Field(gt=0, le=60)] = Field(
        1.0, description="finish a chunk and flush at least this often: what a hard kill "
        "can lose"
    )
    chunk_size_bytes: Annotated[int, Field(ge=4096, le=1 << 28)] = Field(
        1 << 20, description="uncompressed bytes per MCAP chunk"
    )
    compression: Literal["zstd", "lz4", "none"] = Field("zstd", description="chunk compression")
    foxglove: bool = Field(True, description="also write the Foxglove-schema channels")
    foxglove_cloud_points: Annotated[int, Field(ge=0)] = Field(
        100_000, description="the Foxglove view of a cloud keeps at most this many points "
        "(every k-th; 0: all); the bridgenav channel always keeps the whole cloud"
    )


class ReplaySettings(ServiceSettings):
    """Replay: a recording's bridgenav messages back on Zenoh (``bridgenav replay``)."""

    service_name: ClassVar[str] = "replay"
    input: Path = Field(description="the MCAP recording to replay")
    rate: Annotated[float, Field(gt=0, le=1000)] = Field(
        1.0, description="speed: 2 replays twice as fast as recorded"
    )
    keys: tuple[Annotated[str, Field(min_length=1)], ...] = Field(
        ("bridgenav/**",), min_length=1, description="key expressions to replay (any of them)"
    )
    wait_for: tuple[Annotated[str, Field(pattern=_NAME)], ...] = Field(
        (), description="processes whose liveliness tokens must be present before replaying"
    )
    wait_timeout_s: Annotated[float, Field(gt=0, le=3600)] = Field(
        60.0, description="how long to wait for them"
    )

    @field_validator("input")
    @classmethod
    def _input_exists(cls, v: Path) -> Path:
        if not v.is_file():
            raise ValueError(f"recording {str(v)!r} does not exist")
        return v


class ViewSettings(ServiceSettings):
    """The live view: Zenoh -> a Foxglove WebSocket server (``bridgenav view``)."""

    service_name: ClassVar[str] = "view"
    host: str = Field("127.0.0.1", min_length=1,
                      description="address the WebSocket server binds (loopback by default)")
    port: Annotated[int, Field(ge=0, le=65535)] = Field(
        8765, description="WebSocket port (Foxglove's default); 0 picks a free one"
    )
    keys: str = Field("bridgenav/**", min_length=1, description="key expression to view")
    foxglove_cloud_points: Annotated[int, Field(ge=0)] = Field(
        100_000, description="clouds are shown with at most this many points (every k-th; "
        "0: all)"
    )

S = TypeVar("S", bound=ServiceSettings)


def load_settings(cls: type[S], config_file: Path | str | None = None, **overrides: Any) -> S:
    """Build the settings of one process from all sources (see the module docstring).

    Parameters
    ----------
    cls : the process's settings class.
    config_file : a TOML file; it must exist.
    **overrides : keyword values, the highest priority.

    Raises
    ------
    InvalidInputError : the file does not exist or does not parse, or a value is invalid
        (the message names the field and the source value).
    """
    from pydantic import ValidationError

    path = None
    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise InvalidInputError(f"settings file {str(path)!r} does not exist")
    token = _TOML_FILE.set(path)
    try:
        return cls(**overrides)
    except ValidationError as err:
        where = f" (file {str(path)!r}, env BRIDGENAV_*)" if path else " (env BRIDGENAV_*)"
        raise InvalidInputError(f"invalid {cls.__name__}{where}: {err}") from err
    except ValueError as err:  # TOML syntax errors surface as ValueError subclasses
        raise InvalidInputError(f"cannot read settings file {str(path)!r}: {err}") from err
    finally:
        _TOML_FILE.reset(token)


def environment_names(cls: type[ServiceSettings]) -> list[str]:
    """The top-level environment variable names of a settings class (for docs and checks)."""
    prefix = cls.model_config.get("env_prefix", "")
    return sorted(f"{prefix}{name}".upper() for name in cls.model_fields)

