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
import dataclasses
import functools
import os
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from pydantic_settings import (
    BaseSettings,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    TomlConfigSettingsSource,
)

from bridgenav.control import SupervisionLimits
from bridgenav.errors import InvalidInputError
from bridgenav.executive import MAX_REPLANS, Deadlines, Stages
from bridgenav.goal import EndPolicy
from bridgenav.robot import RobotModel
from bridgenav.rrt import PlannerOptions
from bridgenav.safety import DEFAULT_LIFETIME_S, DEFAULT_TRAJECTORY_BUDGET_S, PathBounds
from bridgenav.sim.odometry import OdometryErrors
from bridgenav.trajectory import TRACKING_LIMIT_FRACTION

if TYPE_CHECKING:
    from bridgenav.pipeline import PerceptionConfig
    from bridgenav.preprocess import PreprocessConfig
    from bridgenav.segmentation import SegmentationConfig

__all__ = [
    "DOOR",
    "HubSettings",
    "HubZenoh",
    "LocalizerSettings",
    "MissionSettings",
    "MotionControllerSettings",
    "PathPlannerSettings",
    "PerceptionSettings",
    "Planner",
    "Preprocess",
    "RecorderSettings",
    "ReplaySettings",
    "Robot",
    "RoutePlannerSettings",
    "Segmentation",
    "ServiceSettings",
    "SimClock",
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
_ROBOT = RobotModel()
_SUPERVISION = SupervisionLimits()
_PLANNER = PlannerOptions()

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


class SimClock(_Group):
    """Simulated time, as ROS's ``use_sim_time`` but without a clock topic to lose: every
    process of a stack reads the time as ``epoch_ns + scale * (wall - epoch_ns)``.

    With ``scale`` 1 (the default) that is the wall clock. A faster clock runs a simulated
    mission in less wall time: the simulator integrates, the controller tracks, commands
    expire and timeouts run out in simulated seconds, so every safety check holds as on the
    robot. Computation still takes wall time, so at ``scale`` k it looks k times slower;
    budgets that bound computation must allow for it (``bridgenav demo`` scales them).
    Every process of one stack must have the same ``scale`` and ``epoch_ns``: a driver on a
    clock ahead of its controller's refuses every command as expired on receipt, and ages
    and timeouts judged across two clocks are wrong.
    """

    scale: Annotated[float, Field(ge=1, le=20)] = Field(
        1.0, description="simulated seconds per wall second (1: the wall clock)")
    epoch_ns: Annotated[int, Field(ge=0)] = Field(
        0, description="the wall instant (ns since the Unix epoch) at which simulated time "
        "starts running faster; required when scale > 1, the same in every process")

    @model_validator(mode="after")
    def _epoch_set(self) -> SimClock:
        if self.scale != 1.0 and self.epoch_ns == 0:
            raise ValueError("a simulated clock (scale > 1) needs epoch_ns, the same in "
                             "every process of the stack")
        return self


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
    clock: SimClock = SimClock()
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
    insecure: bool = Field(
        False, description="allow a listener beyond loopback with neither TLS nor "
        "authentication (the hub refuses one otherwise)")


class Robot(_Group):
    """The robot: its two magnetic feet and its six motion limits (DESIGN.md, "The robot").

    The defaults are the library's :class:`~bridgenav.robot.RobotModel`'s, and
    :meth:`model` builds one, so the simulator, the planners, the controller, the demo's
    report and the CLI all use the same robot.
    """

    foot_spacing_m: Annotated[float, Field(
        gt=0, le=5, description="distance between the foot centres")] = _ROBOT.foot_spacing_m
    foot_length_m: Annotated[float, Field(
        gt=0, le=2, description="foot size along the heading")] = _ROBOT.foot_length_m
    foot_width_m: Annotated[float, Field(
        gt=0, le=2, description="foot size across the heading")] = _ROBOT.foot_width_m
    max_speed_mps: Annotated[float, Field(
        gt=0, le=2, description="limit on |v|")] = _ROBOT.max_speed_mps
    max_yaw_rate_radps: Annotated[float, Field(
        gt=0, le=5, description="limit on |omega|")] = _ROBOT.max_yaw_rate_radps
    max_accel_mps2: Annotated[float, Field(
        gt=0, le=5, description="limit on |dv/dt|")] = _ROBOT.max_accel_mps2
    max_jerk_mps3: Annotated[float, Field(
        gt=0, le=50, description="limit on |d2v/dt2|")] = _ROBOT.max_jerk_mps3
    max_yaw_accel_radps2: Annotated[float, Field(
        gt=0, le=20, description="limit on |d omega/dt|")] = _ROBOT.max_yaw_accel_radps2
    max_yaw_jerk_radps3: Annotated[float, Field(
        gt=0, le=200, description="limit on |d2 omega/dt2|")] = _ROBOT.max_yaw_jerk_radps3

    @model_validator(mode="after")
    def _feet_apart(self) -> Robot:
        self.model()  # InvalidInputError is a ValueError: pydantic reports it as invalid
        return self

    def model(self) -> RobotModel:
        """The library's :class:`~bridgenav.robot.RobotModel`."""
        return RobotModel(**self.model_dump())


class Planner(_Group):
    """The path planner's margin and search (:class:`~bridgenav.rrt.PlannerOptions`, whose
    defaults these are); ``bridgenav plan`` and the ``path_planner`` service share it."""

    margin_m: Annotated[float, Field(ge=0, le=0.2)] = Field(
        _PLANNER.margin_m, description="feet stay this far inside the perceived steel "
        "(perception and tracking errors)"
    )
    time_budget_s: Annotated[float, Field(gt=0, le=60)] = Field(
        _PLANNER.time_budget_s, description="search time per leg"
    )
    max_iterations: Annotated[int, Field(ge=1, le=10_000_000)] = Field(
        _PLANNER.max_iterations, description="RRT-Connect iterations per leg at most"
    )
    step_m: Annotated[float, Field(gt=0, le=5)] = Field(
        _PLANNER.step_m, description="longest RRT-Connect extension"
    )
    shortcut_rounds: Annotated[int, Field(ge=0, le=100_000)] = Field(
        _PLANNER.shortcut_rounds, description="random shortcut attempts per searched leg"
    )
    goal_tolerance_m: Annotated[float, Field(gt=0, le=2)] = Field(
        _PLANNER.goal_tolerance_m,
        description="a leg stops this close to a waypoint with no safe heading (a free end)"
    )
    via_radius_m: Annotated[float, Field(ge=0, le=0.1)] = Field(
        _PLANNER.via_radius_m, description="a leg may stop this short of its waypoint to "
        "arrive straight and turn in place (keep under the 0.1 m inspection tolerance)"
    )

    def options(self) -> PlannerOptions:
        """The library's :class:`~bridgenav.rrt.PlannerOptions`."""
        return PlannerOptions(**self.model_dump())


Shape = Literal["L", "T", "cross", "K", "I", "truss", "grid", "girders"]
_ODOMETRY = OdometryErrors()


class SimRobotSettings(ServiceSettings):
    """The simulated robot: structure, camera and kinematics."""

    service_name: ClassVar[str] = "sim_robot"
    shape: Shape = Field("cross", description="simulated structure (bridgenav.sim.structures)")
    structure_seed: Annotated[int, Field(ge=0)] = Field(
        0, description="structure seed: 0 the nominal shape, others draw widths and angles"
    )
    layout: Path | None = Field(
        None, description="a structure of the user's own instead of shape: a GeoJSON layout "
        "file (bridgenav.layout); its start pose is the default start pose"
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
    robot: Robot = Robot()
    command_lifetime_s: Annotated[float, Field(gt=0, le=5)] = Field(
        DEFAULT_LIFETIME_S, description="the driver's gate applies a command at most this "
        "long after receipt, whatever its expiry says (bridgenav.safety)"
    )
    odometry_drift: bool = Field(
        True, description="odometry drifts (scale error, heading drift, noise); False: "
        "state/odom is the true motion"
    )
    odometry_scale_error: Annotated[float, Field(ge=0, lt=0.5)] = Field(
        _ODOMETRY.scale_error, description="relative distance error of the wheel odometry"
    )
    odometry_heading_drift_deg_per_m: Annotated[float, Field(ge=0, le=30)] = Field(
        _ODOMETRY.heading_drift_deg_per_m, description="odometry heading error per metre"
    )

    def odometry_errors(self) -> OdometryErrors:
        """The odometry error model these settings describe."""
        if not self.odometry_drift:
            return OdometryErrors.none()
        return OdometryErrors(scale_error=self.odometry_scale_error,
                              heading_drift_deg_per_m=self.odometry_heading_drift_deg_per_m)


@functools.cache
def _perception_defaults() -> PerceptionConfig:
    # Imported here, not at the top: perception pulls in scikit-learn, which only the
    # perception process (and the CLI's perceive) should pay for at start-up.
    from bridgenav.pipeline import PerceptionConfig

    return PerceptionConfig()


class _LibraryDefaults(_Group):
    """A group whose missing fields take the values of a library config (read when the
    group is built), so the library stays the one place the numbers are written."""

    @classmethod
    def _library(cls) -> Any:
        raise NotImplementedError

    @model_validator(mode="before")
    @classmethod
    def _fill_defaults(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        lib = cls._library()
        return {f.name: getattr(lib, f.name) for f in dataclasses.fields(lib)
                if f.name in cls.model_fields} | data


class Preprocess(_LibraryDefaults):
    """Crop, voxel grid, outlier filter and plane fit
    (:class:`~bridgenav.preprocess.PreprocessConfig`, whose defaults these are)."""

    @classmethod
    def _library(cls) -> PreprocessConfig:
        return _perception_defaults().preprocess

    crop_min_m: tuple[float, float, float] = Field(
        description="crop box lower corner x, y, z (-inf: no bound)")
    crop_max_m: tuple[float, float, float] = Field(
        description="crop box upper corner x, y, z (inf: no bound)")
    voxel_m: Annotated[float, Field(gt=0, le=1, description="voxel edge")]
    outlier_neighbours: Annotated[int, Field(
        ge=1, le=1000, description="k of the statistical outlier filter")]
    outlier_std_ratio: Annotated[float, Field(
        gt=0, le=100, description="outlier: mean k-NN distance > mean + ratio x std")]
    plane_distance_m: Annotated[float, Field(gt=0, le=1, description="RANSAC inlier distance")]
    plane_hypotheses: Annotated[int, Field(
        ge=1, le=1_000_000, description="RANSAC hypotheses, scored at once")]
    plane_score_points: Annotated[int, Field(
        ge=3, le=1_000_000, description="subsample the best hypotheses are scored again on")]
    plane_refine_iterations: Annotated[int, Field(
        ge=0, le=100, description="least-squares refits after RANSAC")]
    min_plane_fraction: Annotated[float, Field(
        gt=0, le=1, description="the plane holds at least this share of the points")]
    min_plane_points: Annotated[int, Field(
        ge=3, le=10_000_000, description="...and at least this many")]
    level_tolerance_deg: Annotated[float, Field(
        ge=0, le=90, description="a plane this close to z = 0 is level (tilt)")]
    level_offset_m: Annotated[float, Field(
        ge=0, le=10, description="a plane this close to z = 0 is level (height)")]
    seed: Annotated[int, Field(ge=0, description="seed of the RANSAC sampling")]

    def config(self) -> PreprocessConfig:
        """The library's :class:`~bridgenav.preprocess.PreprocessConfig`."""
        return dataclasses.replace(self._library(), **self.model_dump())


class Segmentation(_LibraryDefaults):
    """Steel -> clusters (:class:`~bridgenav.segmentation.SegmentationConfig`, whose
    defaults these are)."""

    @classmethod
    def _library(cls) -> SegmentationConfig:
        return _perception_defaults().segmentation

    selection: Literal["geometric", "paper", "paper-sqrt"] = Field(
        description="how clusters and their count are chosen")
    cell_m: Annotated[float, Field(gt=0, le=1)] | None = Field(
        description="occupancy-grid cell; None chooses it from the point spacing")
    close_radius_cells: Annotated[int, Field(
        ge=0, le=100, description="closing radius of the grid")]
    seed: Annotated[int, Field(ge=0, description="seed of the EM-GMM")]
    count_range: tuple[int, int] | None = Field(
        description="cluster counts the paper's rule tries; None derives them")
    max_count: Annotated[int, Field(
        ge=1, le=1000, description="upper bound on the derived count range")]
    border_min_length_m: Annotated[float, Field(
        gt=0, le=10, description="neighbours share a border at least this long")]
    gmm_max_cells: Annotated[int, Field(
        ge=1, le=10_000_000, description="the GMM is fitted on at most this many cells")]
    min_piece_length_m: Annotated[float, Field(
        ge=0, le=10, description="shorter bar pieces belong to the junction they touch")]
    min_width_m: Annotated[float, Field(gt=0, le=10, description="narrower strips are not bars")]
    max_width_m: Annotated[float, Field(gt=0, le=10, description="wider strips are not bars")]

    def config(self) -> SegmentationConfig:
        """The library's :class:`~bridgenav.segmentation.SegmentationConfig`."""
        return dataclasses.replace(self._library(), **self.model_dump())


def _systemd_state_directory() -> Path | None:
    """``$STATE_DIRECTORY`` (set by systemd's ``StateDirectory=``; the first of several), or
    None."""
    first = os.environ.get("STATE_DIRECTORY", "").split(":", 1)[0]
    return Path(first) if first else None


class LocalizerSettings(ServiceSettings):
    """The localizer: odometry + frames -> the pose in map and the steel map.

    The registration and map options left at None take the library's defaults
    (:class:`bridgenav.localization.LocalizerConfig`), which keeps this module light.
    """

    service_name: ClassVar[str] = "localizer"
    resolution_m: Annotated[float, Field(ge=0.005, le=0.2)] | None = Field(
        None, description="steel-map cell size (None: the library's, 2 cm)"
    )
    method: Literal["field", "icp"] | None = Field(
        None, description="registration: distance field (None: the default) or the ICP "
        "baseline"
    )
    min_information: Annotated[float, Field(ge=0)] | None = Field(
        None, description="a direction pinned by fewer outline points' worth keeps odometry "
        "(None: the library's)"
    )
    map_period_s: Annotated[float, Field(ge=0, le=600)] = Field(
        1.0, description="map/steel is published on change at most this often"
    )
    map_refresh_s: Annotated[float, Field(gt=0, le=3600)] = Field(
        5.0, description="an unchanged map/steel is published again this long after the "
        "last one (a mission that stopped to look again waits for a map after it stopped)"
    )
    dead_reckoning_after_s: Annotated[float, Field(gt=0, le=600)] = Field(
        5.0, description="with no frame for this long the status says dead_reckoning"
    )
    status_rate_hz: Annotated[float, Field(gt=0, le=50)] = Field(
        1.0, description="state/localization messages per second besides one per frame"
    )
    blend_s: Annotated[float, Field(ge=0, le=10)] = Field(
        0.5, description="a frame's correction of T_map_odom is blended in over this long "
        "(0: at once)"
    )
    state_dir: Path | None = Field(
        default_factory=_systemd_state_directory,
        description="directory of the saved map and T_map_odom, so a restarted localizer "
        "continues; default $STATE_DIRECTORY (systemd StateDirectory=); None: nothing kept"
    )
    save_period_s: Annotated[float, Field(ge=0, le=600)] = Field(
        2.0, description="a changed map is saved at most this often (T_map_odom every frame)"
    )


class PerceptionSettings(ServiceSettings):
    """Perception: cloud -> structure (the fields of
    :class:`~bridgenav.pipeline.PerceptionConfig`, whose defaults these are)."""

    service_name: ClassVar[str] = "perception"
    preprocess: Preprocess = Field(default_factory=Preprocess)
    segmentation: Segmentation = Field(default_factory=Segmentation)
    simplify_m: Annotated[float, Field(
        ge=0, le=1, description="polygon simplification tolerance (shared borders kept)")]
    d_min_m: Annotated[float, Field(
        ge=0, le=10, description="Algorithm 2's threshold for adding a bar end")]
    edge_margin_m: Annotated[float, Field(
        ge=0, le=0.1, description="steel polygons pulled in this much beyond the edge bias")]
    max_tilt_deg: Annotated[float, Field(
        ge=0, le=90, description="a steel plane tilted more from the map's up axis is refused")]
    any_plane: bool = Field(description="segment the dominant plane whatever its tilt")
    robot_length_m: Annotated[float, Field(
        gt=0, le=10, description="when every bar is shorter than this, a warning")]

    @model_validator(mode="before")
    @classmethod
    def _fill_defaults(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        lib = _perception_defaults()
        return {"simplify_m": lib.simplify_m, "d_min_m": lib.d_min_m,
                "edge_margin_m": lib.edge_margin_m, "max_tilt_deg": lib.max_tilt_deg,
                "any_plane": lib.any_plane, "robot_length_m": lib.robot_length_m} | data

    def config(self) -> PerceptionConfig:
        """The library's :class:`~bridgenav.pipeline.PerceptionConfig`."""
        return dataclasses.replace(
            _perception_defaults(), preprocess=self.preprocess.config(),
            segmentation=self.segmentation.config(), simplify_m=self.simplify_m,
            d_min_m=self.d_min_m, edge_margin_m=self.edge_margin_m,
            max_tilt_deg=self.max_tilt_deg, any_plane=self.any_plane,
            robot_length_m=self.robot_length_m)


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
    planner: Planner = Planner()
    seed: Annotated[int, Field(ge=0, description="seed of RRT-Connect and the smoother")] = 0
    structure_wait_s: Annotated[float, Field(gt=0, le=600)] = Field(
        10.0, description="how long a route waits for the structure it was planned on"
    )
    robot: Robot = Robot()


_BOUNDS = PathBounds()


class PathBoundsGroup(_Group):
    """The controller's bounds on a path (:class:`bridgenav.safety.PathBounds`, whose
    defaults these are)."""

    max_poses: Annotated[int, Field(ge=2, le=200_000)] = _BOUNDS.max_poses
    max_segment_m: Annotated[float, Field(gt=0, le=1000)] = _BOUNDS.max_segment_m
    max_length_m: Annotated[float, Field(gt=0, le=10_000)] = _BOUNDS.max_length_m
    max_abs_yaw_rad: Annotated[float, Field(gt=0, le=10_000)] = _BOUNDS.max_abs_yaw_rad
    max_turning_rad: Annotated[float, Field(gt=0, le=10_000)] = _BOUNDS.max_turning_rad
    max_duration_s: Annotated[float, Field(gt=0, le=86_400)] = _BOUNDS.max_duration_s
    start_tolerance_m: Annotated[float, Field(gt=0, le=10)] = _BOUNDS.start_tolerance_m

    def bounds(self) -> PathBounds:
        return PathBounds(**self.model_dump())


class MotionControllerSettings(ServiceSettings):
    """Motion controller: path + pose -> trajectory and velocity commands."""

    service_name: ClassVar[str] = "motion_controller"
    control_rate_hz: Annotated[float, Field(gt=0, le=500, description="command rate")] = 50.0
    command_ttl_s: Annotated[
        float, Field(gt=0, le=5, description="a command expires this long after it is sent")
    ] = 0.2
    pose_timeout_s: Annotated[float, Field(gt=0, le=10)] = Field(
        _SUPERVISION.pose_timeout_s,
        description="tracking aborts (zero command) when the pose is older than this"
    )
    settle_s: Annotated[float, Field(ge=0, le=60)] = Field(
        _SUPERVISION.settle_s,
        description="time allowed after the trajectory's end to reach its last pose"
    )
    goal_tolerance_m: Annotated[float, Field(gt=0, le=1)] = Field(
        _SUPERVISION.goal_tolerance_m,
        description="the end is reached within this distance of the last pose"
    )
    max_tracking_error_m: Annotated[float, Field(gt=0, le=1)] = Field(
        _SUPERVISION.max_error_m,
        description="tracking aborts when the robot is farther than this from the reference"
    )

    def supervision(self) -> SupervisionLimits:
        """The library's :class:`~bridgenav.control.SupervisionLimits` of these settings."""
        return SupervisionLimits(pose_timeout_s=self.pose_timeout_s,
                                 goal_tolerance_m=self.goal_tolerance_m,
                                 settle_s=self.settle_s, max_error_m=self.max_tracking_error_m)
    progress_rate_hz: Annotated[float, Field(gt=0, le=50)] = Field(
        2.0, description="control/progress messages per second while tracking"
    )
    limit_fraction: Annotated[float, Field(gt=0, le=1)] = Field(
        TRACKING_LIMIT_FRACTION, description="trajectories use this fraction of every limit, "
        "so the tracker keeps authority to catch up (wheel slip)"
    )
    robot: Robot = Robot()
    trajectory_budget_s: Annotated[float, Field(gt=0, le=60)] = Field(
        DEFAULT_TRAJECTORY_BUDGET_S, description="a path whose trajectory takes longer to "
        "compute (off the control loop) is refused"
    )
    path_bounds: PathBoundsGroup = PathBoundsGroup()


class StagesGroup(_Group):
    """The process (health/events name) serving each stage of a frame
    (:class:`bridgenav.executive.Stages`, whose defaults these are)."""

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
        """The library's :class:`~bridgenav.executive.Stages`."""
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
    adopt_timeout_s: Annotated[float, Field(gt=0, le=3600)] = Field(
        _DEADLINES.adopt_s, description="after a restart, how long without any sign of the "
        "previous life's plan before it is taken as no longer in flight"
    )
    mode: Literal["frame", "bridge"] = Field(
        "frame", description="frame: inspect what one frame shows; bridge: frame after frame "
        "over the localiser's steel map until no frontier is left (bridgenav.whole_bridge)"
    )
    frontier_policy: Literal["nearest", "cheapest", "lookahead"] = Field(
        "cheapest", description="bridge mode: how the next frame's frontier is chosen "
        "(bridgenav.frontier; the default from bench/mission.py)"
    )
    bridge_margin_m: Annotated[float, Field(ge=0, le=0.2)] = Field(
        0.03, description="bridge mode: feet this far inside the known steel where the next "
        "frame is taken (at least the path planner's margin)"
    )
    bridge_tolerance_m: Annotated[float, Field(gt=0, le=0.1)] = Field(
        0.08, description="bridge mode: the inspection tolerance the mission plans with, "
        "tighter than the rule's 0.1 m by what perception may be off"
    )
    bridge_max_replans: Annotated[int, Field(ge=0, le=100)] = Field(
        8, description="bridge mode: re-plans of one frame after legs with no safe path, "
        "and paths the controller may refuse in a row"
    )
    bridge_settle_s: Annotated[float, Field(ge=0, le=60)] = Field(
        1.5, description="bridge mode: the next frame is planned from a map stamped this long "
        "after the route ended (the camera streams at sim_robot.cloud_rate_hz)"
    )
    robot: Robot = Robot()
    state_dir: Path | None = Field(
        default_factory=_systemd_state_directory,
        description="directory of the mission's stored state (mission.sqlite3), so a "
        "restarted mission continues; default $STATE_DIRECTORY (systemd StateDirectory=); "
        "None: a temporary directory, removed at exit (nothing survives a restart)"
    )

    @property
    def required_services(self) -> tuple[str, ...]:
        """The services that must be live before a mission (:attr:`services`, default every
        stage's service)."""
        return self.services if self.services is not None else self.stages.model().all

    def deadlines(self) -> Deadlines:
        """The executive's :class:`~bridgenav.executive.Deadlines` from these timeouts."""
        return Deadlines(
            frame_s=self.frame_timeout_s, route_s=self.route_timeout_s,
            path_s=self.path_timeout_s, trajectory_s=self.trajectory_timeout_s,
            execution_factor=self.execution_factor, execution_slack_s=self.execution_slack_s,
            services_back_s=self.services_back_timeout_s, adopt_s=self.adopt_timeout_s,
        )



class RecorderSettings(ServiceSettings):
    """The recorder: everything seen through the door into an MCAP file (``bridgenav record``)."""

    service_name: ClassVar[str] = "recorder"
    out: Path = Field(description="the MCAP file to write (replaced if it exists)")
    keys: str = Field("bridgenav/**", min_length=1,
                      description="key expression to record (messages and liveliness tokens)")
    duration_s: Annotated[float, Field(gt=0, le=7 * 86400)] | None = Field(
        None, description="stop after this long (on the service's clock); None records until "
        "SIGINT/SIGTERM"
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
