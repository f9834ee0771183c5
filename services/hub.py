"""The hub: a machine's one door in, and the client that looks through it.

Zenoh peers do not relay for other peers (measured with eclipse-zenoh 1.10: two peers that
are both connected to a router, but not to each other, exchange nothing; the router's peer
brokering was removed in Zenoh 1.9). So the stack has a star topology per machine:

- the hub is one Zenoh session in ``router`` mode listening on the door (by default
  ``tcp/127.0.0.1:7447``; on a robot also on its network address);
- every service is a Zenoh ``client`` of that door (``ZenohSettings`` defaults), so the hub
  routes every key and every liveliness token between them;
- a tool on the same machine - ``bridgenav status``, a recorder - connects to the same door
  and sees everything, late joiners included (the router answers liveliness queries and
  history subscriptions for tokens declared before it joined);
- across the link, the base station runs its own hub (``HubSettings`` with a config that
  connects router to router, ``BRIDGENAV_INSTANCE=hub_base``) and its processes are clients
  of that one: nothing on the base station connects to the robot's door directly, since
  several sessions across the link stall the robot's hub when the link drops (see
  ``deploy/README.md``).

Between local processes Zenoh's shared memory carries large payloads through the router, so
the extra hop is cheap (``bench/transport.py`` measures it).

A hub refuses to open a door that anyone on a network could walk through: a listener on an
address other than loopback must be TLS (``tls/``, ``quic/``) or the session must require a
user name and password (``transport/auth/usrpwd``), unless ``HubSettings.insecure`` says
otherwise explicitly (``BRIDGENAV_INSECURE=true``, or ``bridgenav stack --insecure``).
"""

from __future__ import annotations

import ipaddress
import json
import logging
import time
from dataclasses import dataclass

import zenoh

from bridgenav.config import DOOR, HubSettings, ZenohSettings
from bridgenav.errors import InvalidInputError
from bridgenav.msgs import keys
from bridgenav.services import runner

__all__ = ["InsecureDoorError", "LiveService", "StatusReport", "exposed_listeners",
           "live_services", "run"]


class InsecureDoorError(InvalidInputError):
    """A hub would listen beyond loopback with neither TLS nor authentication."""


def exposed_listeners(conf: zenoh.Config) -> list[str]:
    """The listen endpoints of ``conf`` that anyone on a network could use unauthenticated:
    not on a loopback address, not TLS/QUIC, while no user/password login is required.

    Raises
    ------
    InvalidInputError : an endpoint that does not parse.
    """
    mode = json.loads(conf.get_json("mode")) or "peer"
    listen = json.loads(conf.get_json("listen/endpoints"))
    if isinstance(listen, dict):  # a mode-dependent value
        listen = listen.get(mode) or []
    usrpwd = json.loads(conf.get_json("transport/auth/usrpwd"))
    if isinstance(usrpwd, dict) and usrpwd.get("dictionary_file"):
        return []
    exposed = []
    for endpoint in listen:
        proto, sep, rest = str(endpoint).partition("/")
        if not sep:
            raise InvalidInputError(f"cannot read the listen endpoint {endpoint!r}")
        if proto in ("tls", "quic", "unixsock-stream"):
            continue
        host = rest.split("#")[0].rsplit(":", 1)[0].strip("[]")
        if host == "localhost" or _is_loopback(host):
            continue
        exposed.append(str(endpoint))
    return exposed


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name other than localhost: it may resolve anywhere


def run(settings: HubSettings) -> None:
    """Serve as the door until SIGTERM/SIGINT.

    Raises
    ------
    InsecureDoorError : a listener beyond loopback with neither TLS nor authentication, and
        ``settings.insecure`` is not set.
    """
    exposed = exposed_listeners(runner.zenoh_config(settings.zenoh))
    if exposed and not settings.insecure:
        raise InsecureDoorError(
            f"refusing to listen on {', '.join(exposed)} with neither TLS nor authentication: "
            "anyone on that network could command the robot. Listen on loopback, use the "
            "secure configuration (deploy/zenoh/*.secure.json5), or set "
            "BRIDGENAV_INSECURE=true to accept the risk explicitly")
    if exposed:
        logging.getLogger("bridgenav.hub").warning(
            "INSECURE: listening on %s with neither TLS nor authentication", ", ".join(exposed))
    with runner.service(settings) as svc:
        z = settings.zenoh
        where = (f"config {z.config_file}" if z.config_file
                 else f"listening on {', '.join(z.listen) or '(nothing)'}"
                 + (f", joined to {', '.join(z.connect)}" if z.connect else ""))
        svc.log.info("door open (%s mode, %s)", z.mode if not z.config_file else "file", where)
        svc.ready()
        svc.wait()


@dataclass(frozen=True, slots=True)
class LiveService:
    """One live liveliness token ``bridgenav/<robot_id>/health/<name>``."""

    robot_id: str
    name: str


@dataclass(frozen=True, slots=True)
class StatusReport:
    """What :func:`live_services` saw through the door.

    Attributes
    ----------
    door : the endpoint queried.
    services : the live services, sorted by robot id then name (duplicates kept once).
    errors : payloads of ``ReplyError`` replies (a timeout arrives as one); empty when the
        query completed.
    elapsed_s : how long the query took.
    """

    door: str
    services: tuple[LiveService, ...]
    errors: tuple[str, ...]
    elapsed_s: float

    @property
    def complete(self) -> bool:
        return not self.errors


def live_services(
    door: str = DOOR, *, robot_id: str | None = None, timeout_s: float = 2.0
) -> StatusReport:
    """List live services through the door from their liveliness tokens.

    Zero replies means nothing is alive (the hub itself holds ``health/hub``, so zero replies
    through a working door means the door is served by something that is not a bridgenav
    hub); a timeout arrives as a ``ReplyError`` and lands in :attr:`StatusReport.errors`.

    Raises
    ------
    runner.TransportError : the door cannot be reached within ``timeout_s``.
    InvalidInputError : a malformed endpoint, robot id or timeout.
    """
    if not timeout_s > 0:
        raise InvalidInputError(f"timeout_s must be > 0, got {timeout_s!r}")
    try:
        z = ZenohSettings(mode="client", connect=(door,), connect_timeout_s=timeout_s)
    except ValueError as err:
        raise InvalidInputError(f"invalid door endpoint {door!r}: {err}") from err
    selector = keys.health_all(robot_id)
    t0 = time.monotonic()
    try:
        session = zenoh.open(runner.zenoh_config(z))
    except zenoh.ZError as err:
        raise runner.TransportError(
            f"cannot reach the door {door} within {timeout_s:g} s: {err}"
        ) from err
    found: set[LiveService] = set()
    errors: list[str] = []
    with session:
        for reply in session.liveliness().get(selector, timeout=timeout_s):
            if reply.ok is not None:
                try:
                    rid, name = keys.parse_health(str(reply.ok.key_expr))
                except InvalidInputError:
                    continue  # a foreign token under the health prefix
                found.add(LiveService(rid, name))
            else:
                err = reply.err
                errors.append(err.payload.to_string() if err is not None else "error reply")
    return StatusReport(
        door=door,
        services=tuple(sorted(found, key=lambda s: (s.robot_id, s.name))),
        errors=tuple(errors),
        elapsed_s=time.monotonic() - t0,
    )
