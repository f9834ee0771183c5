"""The Zenoh configurations of the namespace tests: the deployed files, as a test uses them.

A robot and a base station on one machine (:mod:`_netns`) use the deployment's own Zenoh
configs (``deploy/zenoh/``): :func:`deploy_configs` (the plain ones) and
:func:`secure_configs` (mutual TLS, users, access control), with only what a deployment
replaces too replaced (the robot's address, certificate paths made by
:func:`make_certificates`, passwords). The two sides' addresses live here: the configs
name them.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

#: The robot's and the base station's ends of the link (a private /30).
ROBOT_ADDR = "10.213.0.1"
BASE_ADDR = "10.213.0.2"
PREFIX_LEN = 30
#: The door inside each namespace (its own private loopback), as deployed.
LOCAL_DOOR = "tcp/127.0.0.1:7447"
#: The robot hub's endpoint on the link, which the base station's hub connects to.
ROBOT_LINK_DOOR = f"tcp/{ROBOT_ADDR}:7447"

#: The deployed Zenoh configurations (``deploy/zenoh/``) and the documentation address
#: (RFC 5737) they use for the robot, replaced by :data:`ROBOT_ADDR` in the test copies.
DEPLOY_ZENOH = Path(__file__).resolve().parent.parent / "deploy" / "zenoh"
DOC_ROBOT_ADDR = "192.0.2.10"
Role = Literal["robot-hub", "robot-service", "base-service", "base-hub"]


def deploy_configs(workdir: Path, *, base_hub: bool = True) -> dict[Role, Path]:
    """The Zenoh configs of the deployment, as the test uses them.

    - ``robot-service`` is the deployed file as it is; ``robot-hub`` the deployed file with
      its loopback door opened on every address (``tcp/0.0.0.0:7447``: inside the robot
      namespace, its loopback and its end of the link), which the hub accepts only when told
      it is insecure on purpose.
    - ``base-hub`` is the deployed file with the robot's documentation address replaced by
      :data:`ROBOT_ADDR`: it listens on the base's own loopback and joins the robot's door.
    - ``base-service`` is the deployed file, a client of the base's loopback door (with
      ``base_hub=False``: of the robot's door across the link instead, the pattern the base
      hub replaced, kept to measure against).

    Every base-station file gets shared memory off: both namespaces share this machine's
    ``/dev/shm``, so Zenoh would otherwise negotiate shared memory across the "radio link",
    and large payloads would not travel over the veth as they must between two machines.

    Raises
    ------
    FileNotFoundError : a deployed config is missing.
    ValueError : ``base-hub.json5`` does not connect to the documentation address, or
        ``base-service.json5`` connects anywhere but the base's loopback door.
    """
    import zenoh

    paths: dict[Role, Path] = {r: DEPLOY_ZENOH / f"{r}.json5"
                               for r in ("robot-hub", "robot-service", "base-hub", "base-service")}
    for path in paths.values():
        if not path.is_file():
            raise FileNotFoundError(f"deployed Zenoh config {path} is missing")
    workdir = Path(workdir)
    hub_text = paths["base-hub"].read_text()
    if DOC_ROBOT_ADDR not in hub_text:
        raise ValueError(f"{paths['base-hub']} does not connect to {DOC_ROBOT_ADDR}")
    hub_file = workdir / "base-hub.addr.json5"
    hub_file.write_text(hub_text.replace(DOC_ROBOT_ADDR, ROBOT_ADDR))
    service = zenoh.Config.from_file(str(paths["base-service"]))
    if json.loads(service.get_json("connect/endpoints")) != [LOCAL_DOOR]:
        raise ValueError(f"{paths['base-service']} must connect to {LOCAL_DOOR} only")
    if not base_hub:
        service.insert_json5("connect/endpoints", json.dumps([ROBOT_LINK_DOOR]))
    # The deployed robot hub listens on loopback only (it has no TLS and no login); across
    # the test's link it opens the door on every address, as a lab bench would, explicitly
    # insecure (the hub refuses otherwise: start_hub sets BRIDGENAV_INSECURE).
    robot_hub = workdir / "robot-hub.lab.json5"
    robot_hub.write_text(paths["robot-hub"].read_text().replace(
        '"tcp/127.0.0.1:7447"', '"tcp/0.0.0.0:7447"'))
    out: dict[Role, Path] = {"robot-hub": robot_hub,
                             "robot-service": paths["robot-service"]}
    for role, conf in (("base-hub", zenoh.Config.from_file(str(hub_file))),
                       ("base-service", service)):
        conf.insert_json5("transport/shared_memory/enabled", "false")
        out[role] = workdir / f"{role}.json5"
        out[role].write_text(str(conf))  # the full configuration, as JSON
    return out


def make_certificates(tls_dir: Path) -> dict[str, str]:
    """A throw-away CA, the two certificates the secure configs name and both users files,
    in ``tls_dir``, by ``bridgenav certs`` (:func:`bridgenav.certs.write_certificates`):
    ``robot-cert.pem`` with the robot's link address as its subjectAltName (the base hub
    verifies it), ``base-cert.pem`` with common name ``bridgenav-base`` (the robot's access
    control matches it). Valid for a day. Returns user -> password."""
    from bridgenav.certs import write_certificates

    return write_certificates(tls_dir, ROBOT_ADDR, days=1).passwords


#: The user each secure config logs in as (its ``change-me`` is that user's password).
SECURE_USERS = {"robot-service": "robot", "base-hub": "base", "base-service": "base-service"}


def secure_configs(workdir: Path) -> dict[Role, Path]:
    """The deployed ``*.secure.json5`` configs, as the test uses them.

    The files as they are, except what a deployment replaces too: the robot's documentation
    address by :data:`ROBOT_ADDR`, ``/etc/bridgenav/tls/`` by certificates made here
    (:func:`make_certificates`), each machine's ``zenoh-users.txt`` by the users file made
    with them, and ``change-me`` by the password of the config's user (:data:`SECURE_USERS`).
    Base-station files get shared memory off, as in :func:`deploy_configs`.

    Raises
    ------
    FileNotFoundError : a deployed secure config is missing.
    """
    import zenoh

    workdir = Path(workdir)
    tls_dir = workdir / "tls"
    passwords = make_certificates(tls_dir)
    users = {"robot": tls_dir / "robot-users.txt", "base": tls_dir / "base-users.txt"}
    out: dict[Role, Path] = {}
    for role in ("robot-hub", "robot-service", "base-hub", "base-service"):
        path = DEPLOY_ZENOH / f"{role}.secure.json5"
        if not path.is_file():
            raise FileNotFoundError(f"deployed Zenoh config {path} is missing")
        side = role.split("-")[0]
        text = (path.read_text().replace(DOC_ROBOT_ADDR, ROBOT_ADDR)
                .replace("/etc/bridgenav/tls/", f"{tls_dir}/")
                .replace("/etc/bridgenav/zenoh-users.txt", str(users[side])))
        if role in SECURE_USERS:
            text = text.replace('"change-me"', json.dumps(passwords[SECURE_USERS[role]]))
        out[role] = workdir / f"{role}.secure.json5"
        out[role].write_text(text)
        if side == "base":
            conf = zenoh.Config.from_file(str(out[role]))
            conf.insert_json5("transport/shared_memory/enabled", "false")
            out[role].write_text(str(conf))
    return out
