"""bridgenav stack robot|base|all: one machine's hub and services in the foreground until
SIGTERM, restarting what fails, no mission started (real processes on loopback)."""

from __future__ import annotations

import signal
from collections.abc import Callable
from typing import Any

import pytest

from bridgenav.services.hub import live_services

pytestmark = pytest.mark.integration

ROBOT = {"hub", "sim_robot", "localizer", "perception", "motion_controller", "mission"}
BASE = {"hub_base", "route_planner", "path_planner"}


def _live(door: str) -> set[str]:
    try:
        return {s.name for s in live_services(door, timeout_s=2.0).services}
    except Exception:  # the door is not up yet
        return set()


def test_robot_and_base_stacks_meet_and_stop_on_sigterm(
        launch: Callable[..., Any], bridgenav_cmd: list[str], free_port: Callable[[], int],
        wait_until: Callable[..., Any]) -> None:
    robot_door = f"tcp/127.0.0.1:{free_port()}"
    base_door = f"tcp/127.0.0.1:{free_port()}"
    robot = launch([*bridgenav_cmd, "stack", "robot", "--door", robot_door], name="robot")
    base = launch([*bridgenav_cmd, "stack", "base", "--door", base_door, "--link", robot_door],
                  name="base")
    # the base hub joined the robot's: both machines' services seen through either door
    assert wait_until(lambda: _live(base_door) >= ROBOT | BASE, 90), (
        _live(base_door), robot.stderr()[-2000:], base.stderr()[-2000:])
    assert _live(robot_door) >= ROBOT | BASE
    # no mission was started: the mission is idle, and nothing asked for a frame
    assert "goal 0" not in (robot.stderr() + base.stderr())
    base.signal(signal.SIGTERM)
    assert base.wait(30) == 0, base.stderr()[-2000:]
    assert wait_until(lambda: not (_live(robot_door) & BASE), 20), _live(robot_door)
    robot.signal(signal.SIGTERM)
    assert robot.wait(30) == 0, robot.stderr()[-2000:]
    assert "stopped, exit codes" in robot.stderr()


def test_insecure_link_is_refused_unless_asked(
        launch: Callable[..., Any], bridgenav_cmd: list[str], free_port: Callable[[], int],
        wait_until: Callable[..., Any]) -> None:
    door = f"tcp/127.0.0.1:{free_port()}"
    link = f"tcp/0.0.0.0:{free_port()}"
    robot = launch([*bridgenav_cmd, "stack", "robot", "--door", door, "--link", link],
                   name="refused")
    robot.wait_for_log(r"hub exited with code 1; restarting", timeout_s=90)
    assert "refusing to listen on tcp/0.0.0.0" in "".join(
        p.read_text() for p in _logs(robot.stderr()))
    robot.signal(signal.SIGTERM)
    robot.wait(30)


def _logs(stderr: str) -> list:  # type: ignore[type-arg]
    import re
    from pathlib import Path

    m = re.search(r"logs in (\S+)", stderr)
    assert m, stderr
    return sorted(Path(m.group(1)).glob("hub.log"))


def test_secure_configs_are_filled_in_and_private(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import json
    import stat

    import zenoh

    from bridgenav.certs import write_certificates
    from bridgenav.services.stack import _secure_configs

    made = write_certificates(tmp_path / "certs", "10.9.0.1")
    out = _secure_configs(made.directory, tmp_path, "10.9.0.1")
    assert set(out) == {"robot-hub", "robot-service", "base-hub", "base-service"}
    for role, path in out.items():
        text = "\n".join(ln for ln in path.read_text().splitlines()
                         if not ln.lstrip().startswith("//"))
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        assert "change-me" not in text and "/etc/bridgenav" not in text, role
        zenoh.Config.from_file(str(path))  # loads
    base = zenoh.Config.from_file(str(out["base-hub"]))
    assert json.loads(base.get_json("connect/endpoints")) == ["tls/10.9.0.1:7448"]
    assert json.loads(base.get_json("transport/auth/usrpwd/password")) == made.passwords["base"]
