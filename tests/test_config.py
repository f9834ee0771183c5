"""One source per default: every settings class, built from its defaults, gives the library's
defaults, and every group mirrors all the fields of the library type it builds.

A number written in two places drifts (issue 14 found the report's feet, the CLI's planner
margin and the mission's deadlines apart from the services'); these tests fail when a
settings default and the library default it stands for differ, or when a library option
gains a field the settings cannot set.
"""

from __future__ import annotations

import dataclasses
import inspect
from pathlib import Path
from typing import Any

import pytest
from pydantic import BaseModel

from bridgenav import config
from bridgenav.config import (
    MissionSettings,
    MotionControllerSettings,
    PathBoundsGroup,
    PathPlannerSettings,
    PerceptionSettings,
    Planner,
    Preprocess,
    Robot,
    RoutePlannerSettings,
    Segmentation,
    ServiceSettings,
    SimRobotSettings,
    StagesGroup,
)
from bridgenav.control import SupervisionLimits
from bridgenav.coverage import END_MARGIN_M, TOLERANCE_M, inspected_segments
from bridgenav.errors import InvalidInputError
from bridgenav.executive import Deadlines, MissionExecutive, Stages
from bridgenav.pipeline import PerceptionConfig
from bridgenav.planning import plan_frame
from bridgenav.postman import inspection_route
from bridgenav.progress import InspectionProgress, inspected_spans
from bridgenav.robot import RobotModel
from bridgenav.rrt import PlannerOptions
from bridgenav.safety import PathBounds
from bridgenav.services import SERVICES
from bridgenav.services.runner import _resolve
from bridgenav.trajectory import TRACKING_LIMIT_FRACTION


def _default(func: Any, name: str) -> Any:
    return inspect.signature(func).parameters[name].default


@pytest.fixture(autouse=True)
def _no_env(monkeypatch: pytest.MonkeyPatch) -> None:
    """Defaults only: no BRIDGENAV_* variable of the machine running the tests."""
    import os

    for name in list(os.environ):
        if name.startswith("BRIDGENAV_"):
            monkeypatch.delenv(name)


def _every_settings_class() -> list[type[ServiceSettings]]:
    return [_resolve(entry.settings) for entry in SERVICES.values()]


def _build(cls: type[ServiceSettings], where: Path) -> ServiceSettings:
    """``cls`` from its defaults; a file it requires (the recorder's output, the replay's
    input) is an empty file in ``where``."""
    required = {}
    for name, f in cls.model_fields.items():
        if f.is_required() and f.annotation in (Path, "Path"):
            required[name] = where / f"{name}.mcap"
            required[name].touch()
    return cls(**required)


def _groups(model: BaseModel) -> list[BaseModel]:
    """Every nested group of a settings object, depth first."""
    out = []
    for name in type(model).model_fields:
        value = getattr(model, name)
        if isinstance(value, BaseModel):
            out += [value, *_groups(value)]
    return out


#: group class -> (its builder, the library's default instance it must build)
_BUILDS: dict[type[BaseModel], tuple[str, Any]] = {
    Robot: ("model", RobotModel()),
    Planner: ("options", PlannerOptions()),
    StagesGroup: ("model", Stages()),
    Preprocess: ("config", PerceptionConfig().preprocess),
    Segmentation: ("config", PerceptionConfig().segmentation),
    PathBoundsGroup: ("bounds", PathBounds()),
}


class TestEverySettingsClass:
    @pytest.mark.parametrize("cls", _every_settings_class(), ids=lambda c: c.__name__)
    def test_its_groups_build_the_library_defaults(self, cls: type[ServiceSettings],
                                                   tmp_path: Path) -> None:
        settings = _build(cls, tmp_path)
        for group in _groups(settings):
            if type(group) in _BUILDS:
                builder, library = _BUILDS[type(group)]
                assert getattr(group, builder)() == library, type(group).__name__

    @pytest.mark.parametrize("cls", _every_settings_class(), ids=lambda c: c.__name__)
    def test_no_robot_number_outside_the_robot_group(self, cls: type[ServiceSettings],
                                                     tmp_path: Path) -> None:
        # feet and limits live in Robot only: a second copy is how they drifted before
        robot_fields = set(Robot.model_fields)
        settings = _build(cls, tmp_path)
        for model in (settings, *_groups(settings)):
            if not isinstance(model, Robot):
                assert not robot_fields & set(type(model).model_fields), type(model).__name__

    def test_the_robot_is_one_group_everywhere(self) -> None:
        for cls in (SimRobotSettings, PathPlannerSettings, MotionControllerSettings):
            assert cls.model_fields["robot"].annotation is Robot


class TestGroupsMirrorTheLibrary:
    @pytest.mark.parametrize(("group", "library"), [
        (Robot, RobotModel), (Planner, PlannerOptions), (StagesGroup, Stages),
        (Preprocess, type(PerceptionConfig().preprocess)),
        (Segmentation, type(PerceptionConfig().segmentation)),
        (PathBoundsGroup, PathBounds),
    ], ids=lambda x: x.__name__)
    def test_same_fields(self, group: type[BaseModel], library: type) -> None:
        assert set(group.model_fields) == {f.name for f in dataclasses.fields(library)}

    def test_perception_settings_cover_perception_config(self) -> None:
        own = set(PerceptionSettings.model_fields) - set(ServiceSettings.model_fields)
        assert own == {f.name for f in dataclasses.fields(PerceptionConfig)}
        assert PerceptionSettings().config() == PerceptionConfig()

    def test_a_setting_reaches_the_library(self) -> None:
        s = PerceptionSettings(segmentation={"cell_m": 0.03}, preprocess={"voxel_m": 0.025})
        assert s.config().segmentation.cell_m == 0.03
        assert s.config().preprocess.voxel_m == 0.025
        assert s.config().segmentation.seed == PerceptionConfig().segmentation.seed
        robot = Robot(max_yaw_accel_radps2=2.0, foot_width_m=0.2).model()
        assert (robot.max_yaw_accel_radps2, robot.foot_width_m) == (2.0, 0.2)
        assert Planner(margin_m=0.01).options().margin_m == 0.01

    def test_invalid_robot_is_a_settings_error(self) -> None:
        with pytest.raises(InvalidInputError, match="overlap"):
            config.load_settings(SimRobotSettings,
                                 robot={"foot_spacing_m": 0.1, "foot_length_m": 0.18})


class TestMissionDefaults:
    def test_deadlines_and_stages(self) -> None:
        s = MissionSettings()
        assert s.deadlines() == Deadlines()
        assert s.stages.model() == Stages()
        assert s.required_services == Stages().all
        assert s.max_replans == _default(MissionExecutive, "max_replans")
        assert s.end == _default(MissionExecutive, "end")

    def test_a_timeout_reaches_the_deadlines(self) -> None:
        d = MissionSettings(path_timeout_s=5.0, execution_factor=2.0).deadlines()
        assert (d.path_s, d.execution_factor) == (5.0, 2.0)

    def test_stage_names_must_differ(self) -> None:
        with pytest.raises(InvalidInputError, match="distinct"):
            config.load_settings(MissionSettings, stages={"perception": "sim_robot"})


class TestLibraryDefaultsAgree:
    """Defaults the library itself states twice."""

    def test_inspection_rule(self) -> None:
        assert _default(inspected_segments, "tolerance_m") == TOLERANCE_M
        assert _default(inspected_segments, "end_margin_m") == END_MARGIN_M
        assert _default(MissionExecutive, "tolerance_m") == TOLERANCE_M
        assert _default(MissionExecutive, "end_margin_m") == END_MARGIN_M
        assert _default(InspectionProgress.inspected_in, "tolerance_m") == TOLERANCE_M
        assert _default(inspected_spans, "tolerance_m") == TOLERANCE_M
        assert _default(inspected_spans, "end_margin_m") == END_MARGIN_M

    def test_planning_and_tracking(self) -> None:
        s = MotionControllerSettings()
        assert s.supervision() == SupervisionLimits()
        tight = MotionControllerSettings(max_tracking_error_m=0.05, settle_s=1.0)
        assert tight.supervision() == SupervisionLimits(max_error_m=0.05, settle_s=1.0)
        assert _default(plan_frame, "options") is None  # PlannerOptions(), as the stack
        assert MotionControllerSettings().limit_fraction == TRACKING_LIMIT_FRACTION
        assert RoutePlannerSettings().method == _default(inspection_route, "method")


def test_the_simulated_shapes_are_the_library_s() -> None:
    from typing import get_args

    from bridgenav.sim.structures import SHAPES

    assert get_args(config.Shape) == SHAPES
