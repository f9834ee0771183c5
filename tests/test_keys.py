"""Key expressions: one place, valid for Zenoh, under ``bridgenav/<robot_id>/``."""

from __future__ import annotations

import pytest
import zenoh

from bridgenav.errors import InvalidInputError
from bridgenav.msgs import KINDS, keys

TOPIC_FUNCS = {
    "sensor/cloud": keys.cloud, "state/pose": keys.pose,
    "perception/structure": keys.structure, "plan/route": keys.route, "plan/path": keys.path,
    "control/trajectory": keys.trajectory, "control/cmd_vel": keys.cmd_vel,
    "control/progress": keys.progress,
    "mission/goal": keys.goal, "mission/status": keys.status, "mission/bridge": keys.bridge,
    "state/odom": keys.odom, "state/localization": keys.localization,
    "map/steel": keys.steel_map, "sim/truth_pose": keys.truth_pose,
}
PROCESSES = ["hub", "sim_robot", "perception", "route_planner", "path_planner",
             "motion_controller", "mission", "localizer"]


class TestKeys:
    @pytest.mark.parametrize("robot_id", ["ara1", "ARA-2", "r_3", "7"])
    @pytest.mark.parametrize(("suffix", "func"), TOPIC_FUNCS.items())
    def test_topic_keys_are_canonical_zenoh_keys(self, robot_id: str, suffix: str,
                                                 func) -> None:
        key = func(robot_id)
        assert key == f"bridgenav/{robot_id}/{suffix}"
        assert str(zenoh.KeyExpr(key)) == key  # canonical: KeyExpr accepts it unchanged
        assert zenoh.KeyExpr(keys.everything(robot_id)).includes(key)
        assert not zenoh.KeyExpr(keys.everything("other")).intersects(key)

    def test_defaults_to_the_default_robot(self) -> None:
        assert keys.cloud() == "bridgenav/ara1/sensor/cloud"

    def test_every_topic_has_a_function_and_a_kind(self) -> None:
        assert set(TOPIC_FUNCS) == set(keys.TOPICS)
        assert set(keys.TOPICS.values()) <= set(KINDS)

    def test_keys_are_distinct_and_disjoint(self) -> None:
        all_keys = [f("ara1") for f in TOPIC_FUNCS.values()]
        all_keys += [keys.health("ara1", p) for p in PROCESSES]
        all_keys += [keys.events("ara1", p) for p in PROCESSES]
        assert len(set(all_keys)) == len(all_keys)
        for i, a in enumerate(all_keys):
            for b in all_keys[i + 1:]:
                assert not zenoh.KeyExpr(a).intersects(b), (a, b)

    @pytest.mark.parametrize("process", PROCESSES)
    def test_health_and_events(self, process: str) -> None:
        h, e = keys.health("ara1", process), keys.events("ara1", process)
        assert h == f"bridgenav/ara1/health/{process}"
        assert e == f"bridgenav/ara1/events/{process}"
        for selector in (keys.health_all("ara1"), keys.health_all()):
            assert zenoh.KeyExpr(selector).includes(h)
            assert not zenoh.KeyExpr(selector).intersects(e)
        assert zenoh.KeyExpr(keys.events_all()).includes(e)
        assert keys.parse_health(h) == ("ara1", process)

    @pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "$*", "a b", "ara1?", "a#b", "é",
                                     "-lead", "_lead", "x" * 65, "a\n"])
    def test_invalid_robot_id(self, bad: str) -> None:
        with pytest.raises(InvalidInputError, match="robot id"):
            keys.cloud(bad)
        with pytest.raises(InvalidInputError, match="robot id"):
            keys.health_all(bad)

    @pytest.mark.parametrize("bad", ["", "a/b", "*", "x y"])
    def test_invalid_process_name(self, bad: str) -> None:
        with pytest.raises(InvalidInputError, match="process name"):
            keys.health("ara1", bad)
        with pytest.raises(InvalidInputError, match="process name"):
            keys.events("ara1", bad)

    @pytest.mark.parametrize("key", ["bridgenav/ara1/events/x", "bridgenav/ara1/health",
                                     "other/ara1/health/x", "bridgenav/ara1/health/a/b",
                                     "bridgenav/a b/health/x"])
    def test_parse_health_rejects(self, key: str) -> None:
        with pytest.raises(InvalidInputError):
            keys.parse_health(key)
