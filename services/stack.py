"""One machine's stack in the foreground (``bridgenav stack robot|base|all``), as its systemd
target would run it: the machine's hub and its services, each restarted a second after it
fails (``Restart=on-failure``, ``RestartSec=1``), until SIGTERM or SIGINT. No mission is
started (the mission service runs with ``autostart = false``).

- ``robot``: the hub (the door, and the link endpoint ``--link`` for the base station when
  given), sim_robot, localizer, perception, motion_controller, mission;
- ``base``: the base hub (``hub_base``, listening on ``--door``, joining the robot's door
  ``--link``), route_planner, path_planner;
- ``all``: everything behind one hub, as the demo runs it.

With ``--secure DIR`` (the output of ``bridgenav certs``) every process uses the deployed
``deploy/zenoh/*.secure.json5`` config of its side, with DIR's certificates, users files and
passwords filled in (written 0600 to the stack's work directory): the robot's hub opens the
TLS door ``--link`` (``tls/HOST:PORT``) with mutual TLS, logins and the access control by
identity, and the base hub joins it. Without it the hub refuses a ``--link`` beyond loopback
unless ``--insecure`` says so.
"""

from __future__ import annotations

import json
import os
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

from bridgenav.config import DOOR
from bridgenav.errors import InvalidInputError
from bridgenav.services.demo import DEMO_SERVICES
from bridgenav.services.launcher import Stack
from bridgenav.services.runner import StopOnSignals

__all__ = ["ROLES", "run_stack"]

Role = Literal["robot", "base", "all"]
#: The processes of each role, hub first.
ROLES: dict[str, tuple[str, ...]] = {
    "robot": ("hub", "sim_robot", "localizer", "perception", "motion_controller", "mission"),
    "base": ("hub_base", "route_planner", "path_planner"),
    "all": DEMO_SERVICES,
}
_DEPLOY_ZENOH = Path(__file__).resolve().parents[1] / "deploy" / "zenoh"
_DOC_ROBOT_ADDR = "192.0.2.10"
_USERS = {"robot-service": "robot", "base-hub": "base", "base-service": "base-service"}


def _secure_configs(secure_dir: Path, workdir: Path, robot_host: str) -> dict[str, Path]:
    """The deployed secure configs with ``secure_dir``'s files and passwords filled in."""
    passwords_file = secure_dir / "passwords.json"
    if not passwords_file.is_file():
        raise InvalidInputError(f"{secure_dir} holds no passwords.json: make it with "
                                "bridgenav certs DIR --robot-host HOST")
    passwords = json.loads(passwords_file.read_text())
    out = {}
    for role in ("robot-hub", "robot-service", "base-hub", "base-service"):
        src = _DEPLOY_ZENOH / f"{role}.secure.json5"
        if not src.is_file():
            raise InvalidInputError(f"the deployed config {src} is missing")
        side = role.split("-")[0]
        text = (src.read_text().replace(_DOC_ROBOT_ADDR, robot_host)
                .replace("/etc/bridgenav/tls/", f"{secure_dir}/")
                .replace("/etc/bridgenav/zenoh-users.txt", str(secure_dir / f"{side}-users.txt")))
        if role in _USERS:
            text = text.replace('"change-me"', json.dumps(passwords[_USERS[role]]))
        path = workdir / f"{role}.json5"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)  # holds passwords
        with os.fdopen(fd, "w") as f:
            f.write(text)
        out[role] = path
    return out


def _settings(role: Role, name: str, *, secure: dict[str, Path] | None, door: str,
              link: str | None, insecure: bool) -> dict[str, Any]:
    side = "base" if name in ROLES["base"] and role != "all" else "robot"
    values: dict[str, Any] = {}
    if name == "mission":
        values["autostart"] = False
    if secure is not None:
        conf = secure[f"{side}-hub" if name in ("hub", "hub_base") else f"{side}-service"]
        return values | {"zenoh": {"config_file": str(conf)}}
    if name == "hub":
        values["zenoh"] = {"listen": [door, *([link] if link else [])]}
        values["insecure"] = insecure
    elif name == "hub_base":
        if not link:
            raise InvalidInputError("stack base needs --link: the robot's door to join")
        values["zenoh"] = {"listen": [door], "connect": [link]}
    return values


def run_stack(role: Role, *, door: str = DOOR, link: str | None = None,
              secure_dir: Path | None = None, insecure: bool = False,
              workdir: Path | None = None, say: Callable[[str], None] = print,
              stop: threading.Event | None = None) -> int:
    """Run ``role``'s processes until ``stop`` is set (SIGTERM/SIGINT set it); exit code.

    Raises
    ------
    InvalidInputError
        An unknown role, ``base`` without ``--link``, or a ``--secure`` directory without
        the files of ``bridgenav certs``.
    """
    if role not in ROLES:
        raise InvalidInputError(f"unknown role {role!r}; expected one of {sorted(ROLES)}")
    wd = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix="bridgenav-stack-"))
    secure = None
    if secure_dir is not None:
        if not link:
            raise InvalidInputError("--secure needs --link (tls/ROBOT:7448): the TLS door")
        host = link.split("/", 1)[-1].rsplit(":", 1)[0].strip("[]")
        secure = _secure_configs(Path(secure_dir), wd, host)
    stop = stop or threading.Event()
    names = ROLES[role]
    settings = {n: _settings(role, n, secure=secure, door=door, link=link, insecure=insecure)
                for n in names}
    say(f"stack {role}: {', '.join(names)}; door {door}"
        + (f", link {link}" if link else "") + (", secure" if secure else "")
        + f"; logs in {wd}")
    # repeated signals only stop it: a second one must not cut its processes' stop short
    with StopOnSignals(stop, again_raises=False), Stack(wd, door=door) as stack:
        for name in names:
            service = "hub" if name == "hub_base" else name
            stack.start(service, instance="hub_base" if name == "hub_base" else None,
                        **settings[name])
        restarts = 0
        while not stop.wait(0.5):
            for name in names:
                proc = stack.procs[name]
                if proc.alive() or proc.popen.returncode == 0:
                    continue
                say(f"{name} exited with code {proc.popen.returncode}; restarting in 1 s")
                if stop.wait(1.0):
                    break
                service = "hub" if name == "hub_base" else name
                stack.start(service, instance="hub_base" if name == "hub_base" else None,
                            **settings[name])
                restarts += 1
        say(f"stack {role}: stopping ({restarts} restarts)")
        codes = stack.stop()
    say(f"stack {role}: stopped, exit codes {codes}")
    return 0 if all(c == 0 for c in codes.values()) else 1
