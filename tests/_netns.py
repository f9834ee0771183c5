"""Two network namespaces joined by a veth pair: a robot and a base station on one machine.

The multi-host integration tests (``test_netns_mission.py``, ``test_link_loss.py``,
``test_status_kill.py``) need two "machines" whose only connection is a network link the test
can cut. :class:`NetnsPair` makes one per test::

    with NetnsPair(tmp_path) as net:             # robot and base namespaces + veth, lo up
        net.start_hubs()                         # robot-hub.json5, base-hub.json5
        net.start_service("base", "route_planner")   # base-service.json5, the base's loopback
        poses = net.record("robot", ["pose", "cmd_vel"])
        net.link_down()                          # the radio link goes
    # every process killed, both namespaces deleted (also on a failure or Ctrl-C)

The processes use the deployed Zenoh configs (``deploy/zenoh/``; :func:`deploy_configs`):
the robot's hub listens, its services connect over loopback; the base station's hub joins the
robot's hub over the link, router to router, and the base station's services connect to it
over the base's loopback, so one Zenoh session crosses the link. ``base_hub=False`` builds the
pattern this replaced, kept to measure against: every base-station process its own client of
the robot's door across the link (``test_link_loss.local_flow_during_outage``).

What is made, and why it is safe on a shared machine:

- two namespaces ``bnav<pid>x<n>r`` (robot) and ``bnav<pid>x<n>b`` (base): the pid of the
  test run and a counter make them unique per run and per test;
- one veth pair created *directly inside* the two namespaces (never in the host's namespace),
  addressed from a private /30 (:data:`ROBOT_ADDR` / :data:`BASE_ADDR`); no route, bridge or
  NAT leads anywhere else, so traffic only ever crosses that pair;
- each namespace's loopback is up and private: every namespace can use the deployed door
  ``tcp/127.0.0.1:7447`` without clashing with the host or another test.

Processes run with ``ip netns exec NS argv…`` (which ``exec``s: the pid is the program's),
started by :func:`bridgenav.services.launcher.spawn` like every other child: in their own
session, output to files in the test's directory, with ``PR_SET_PDEATHSIG`` set so that they
get SIGTERM if the test process dies without cleaning up. :meth:`NetnsPair.close` sends
SIGTERM to every process group, SIGKILL after a grace period, then SIGKILL to any pid still
inside the namespaces (``ip netns pids``), then deletes the namespaces (which destroys the
veth). It runs from ``__exit__`` whatever ended the block (an assertion, KeyboardInterrupt,
SIGTERM, which is turned into KeyboardInterrupt while a pair is open) and from ``atexit`` as
a backstop; at the start, namespaces of this naming scheme left by a
run whose pid is dead are cleaned the same way.

What runs inside a namespace to watch or publish there is :mod:`_nstool`; its recordings
are read back with :mod:`_recording`; the Zenoh configs are :mod:`_zenoh_configs`'s and
the process handles :mod:`_procs`'s.

>>> ROBOT_ADDR, BASE_ADDR
('10.213.0.1', '10.213.0.2')
>>> ns_names(4242, 3)
('bnav4242x3r', 'bnav4242x3b')
"""

from __future__ import annotations

import atexit
import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from _procs import NsProc, Side, common_env
from _recording import Recording
from _zenoh_configs import (
    BASE_ADDR,
    LOCAL_DOOR,
    PREFIX_LEN,
    ROBOT_ADDR,
    ROBOT_LINK_DOOR,
    Role,
    deploy_configs,
    secure_configs,
)

from bridgenav.services.launcher import (
    ONE_THREAD_ENV,
    bridgenav_argv,
    child_env,
    spawn,
    stop_all,
    toml_text,
    wait_until,
)

__all__ = [
    "BASE_ADDR",
    "ROBOT_ADDR",
    "NetnsPair",
    "ns_names",
    "remove_stale",
    "require_netns",
    "unavailable_reason",
]

IP = shutil.which("ip") or "/usr/sbin/ip"
_NS_RX = re.compile(r"^bnav(\d+)x(\d+)[rb]$")
_NSTOOL = Path(__file__).resolve().with_name("_nstool.py")
_counter = 0
_counter_lock = threading.Lock()
_open_pairs: list[NetnsPair] = []


def ns_names(pid: int, n: int) -> tuple[str, str]:
    """The robot and base namespace names of pair ``n`` of test run ``pid``."""
    return f"bnav{pid}x{n}r", f"bnav{pid}x{n}b"


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    done = subprocess.run([IP, *args], capture_output=True, text=True, timeout=20)
    if check and done.returncode != 0:
        raise RuntimeError(f"'ip {' '.join(args)}' failed ({done.returncode}): "
                           f"{done.stderr.strip()}")
    return done


def unavailable_reason() -> str | None:
    """Why network namespaces cannot be made here, or None when they can.

    Tries for real: creates and deletes a throw-away namespace.
    """
    if os.geteuid() != 0:
        return f"not root (euid {os.geteuid()}): creating network namespaces needs root"
    if not Path(IP).is_file():
        return f"iproute2 'ip' not found (looked for {IP})"
    probe = f"bnav{os.getpid()}probe"
    try:
        made = _ip("netns", "add", probe, check=False)
        if made.returncode != 0:
            return f"'ip netns add' failed: {made.stderr.strip()}"
    finally:
        _ip("netns", "del", probe, check=False)
    return None


def require_netns() -> None:
    """Fail (not skip) the calling test when namespaces cannot be made, saying why."""
    import pytest

    reason = unavailable_reason()
    if reason is not None:
        pytest.fail(
            f"network-namespace test cannot run: {reason}. These tests are part of the suite "
            "(CI runs them as root); deselect them explicitly with -m 'not netns' on a "
            "machine without root.",
            pytrace=False,
        )


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _ns_pids(ns: str) -> list[int]:
    out = _ip("netns", "pids", ns, check=False)
    return [int(p) for p in out.stdout.split() if p.isdigit()]


def _kill_ns_and_delete(ns: str) -> None:
    for pid in _ns_pids(ns):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    wait_until(lambda: not _ns_pids(ns), 5.0, 0.02)
    _ip("netns", "del", ns, check=False)


def _existing_namespaces() -> list[str]:
    out = _ip("netns", "list", check=False)
    return [line.split()[0] for line in out.stdout.splitlines() if line.strip()]


def remove_stale(names: Sequence[str] = ()) -> list[str]:
    """Delete this scheme's namespaces left by dead runs, and any of ``names``; the removed.

    A namespace ``bnav<pid>x<n>[rb]`` whose ``pid`` is no longer alive was left by a test run
    that was killed before its cleanup ran; its processes are killed and it is deleted.
    """
    removed = []
    for ns in _existing_namespaces():
        m = _NS_RX.match(ns)
        if ns in names or (m is not None and not _pid_alive(int(m.group(1)))):
            _kill_ns_and_delete(ns)
            removed.append(ns)
    return removed


class NetnsPair:
    """A robot namespace and a base namespace joined by a veth pair (see the module doc).

    Parameters
    ----------
    workdir : where process output files go (a test's ``tmp_path``).
    base_hub : the base station has a hub of its own, which alone crosses the link, as
        deployed (see :func:`deploy_configs`); False: the base station's processes connect
        straight to the robot's door, each its own session across the link (the replaced
        pattern, which stalls the robot's hub when the link is cut).
    secure : use the deployed ``*.secure.json5`` configs (:func:`secure_configs`: mutual
        TLS across the link, user/password at both hubs, the robot's access control); needs
        ``base_hub``. ``bridgenav status`` has no credentials then: use :meth:`live`.
    """

    def __init__(self, workdir: Path, *, base_hub: bool = True, secure: bool = False) -> None:
        if secure and not base_hub:
            raise ValueError("the secure configs are those of the base hub pattern")
        global _counter
        with _counter_lock:
            _counter += 1
            n = _counter
        self.workdir = Path(workdir)
        self.pid = os.getpid()
        self.netns: dict[Side, str] = dict(zip(("robot", "base"), ns_names(self.pid, n),
                                               strict=True))
        self.dev: dict[Side, str] = {"robot": f"bn{self.pid}x{n}r", "base": f"bn{self.pid}x{n}b"}
        self.addr: dict[Side, str] = {"robot": ROBOT_ADDR, "base": BASE_ADDR}
        self.procs: list[NsProc] = []
        self.configs: dict[Role, Path] = {}
        self.base_hub = base_hub
        self.secure = secure
        self._closed = True

    # -- lifecycle ---------------------------------------------------------------------
    def __enter__(self) -> NetnsPair:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        """Create both namespaces, the veth pair, the addresses; bring every link up."""
        remove_stale(tuple(self.netns.values()))
        self.configs = (secure_configs(self.workdir) if self.secure
                        else deploy_configs(self.workdir, base_hub=self.base_hub))
        self._closed = False
        _open_pairs.append(self)
        _catch_sigterm()
        try:
            r, b = self.netns["robot"], self.netns["base"]
            _ip("netns", "add", r)
            _ip("netns", "add", b)
            # Created inside the namespaces at once: the pair never exists in the host's.
            _ip("link", "add", self.dev["robot"], "netns", r, "type", "veth",
                "peer", "name", self.dev["base"], "netns", b)
            for side in ("robot", "base"):
                ns, dev = self.netns[side], self.dev[side]
                _ip("-n", ns, "addr", "add", f"{self.addr[side]}/{PREFIX_LEN}", "dev", dev)
                _ip("-n", ns, "link", "set", "lo", "up")
                _ip("-n", ns, "link", "set", dev, "up")
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Stop every process (TERM, then KILL), kill stragglers, delete both namespaces."""
        if self._closed:
            return
        self._closed = True
        stop_all(self.procs)
        for ns in self.netns.values():
            _kill_ns_and_delete(ns)
        with contextlib.suppress(ValueError):
            _open_pairs.remove(self)
        if not _open_pairs:
            _release_sigterm()

    # -- the link ----------------------------------------------------------------------
    def ip(self, side: Side, *args: str) -> str:
        """Run ``ip -n <namespace of side> args…``; its stdout."""
        return _ip("-n", self.netns[side], *args).stdout

    def link_down(self, side: Side = "base") -> None:
        """Cut the link: set ``side``'s veth end down (the peer loses its carrier too)."""
        self.ip(side, "link", "set", self.dev[side], "down")

    def link_up(self, side: Side = "base") -> None:
        self.ip(side, "link", "set", self.dev[side], "up")

    def link_is_up(self, side: Side) -> bool:
        return "LOWER_UP" in self.ip(side, "link", "show", self.dev[side])

    # -- processes ---------------------------------------------------------------------
    def start(self, side: Side, argv: Sequence[str], *, env: dict[str, str] | None = None,
              name: str | None = None) -> NsProc:
        """Start ``argv`` inside ``side``'s namespace, in its own session, output to files.

        The environment is the test's, minus ``BRIDGENAV_*`` and systemd variables, plus
        ``env``.
        """
        if self._closed:
            raise RuntimeError("the namespace pair is closed")
        tag = f"{side}-{name or f'proc{len(self.procs)}'}"
        proc = spawn(argv, stdout_path=self.workdir / f"{tag}.stdout",
                     stderr_path=self.workdir / f"{tag}.stderr", env=env,
                     prefix=self.ip_exec_prefix(side), name=name or tag, handle=NsProc,
                     side=side)
        self.procs.append(proc)
        return proc

    def ip_exec_prefix(self, side: Side) -> list[str]:
        """``ip netns exec <namespace>``: put it before an argv to run that inside ``side``."""
        return [IP, "netns", "exec", self.netns[side]]

    def run(self, side: Side, argv: Sequence[str], *, timeout_s: float = 30.0,
            env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
        """Run ``argv`` to completion inside ``side``'s namespace (e.g. ``bridgenav status``)."""
        return subprocess.run([*self.ip_exec_prefix(side), *argv], capture_output=True,
                              text=True, timeout=timeout_s, env=child_env(env),
                              stdin=subprocess.DEVNULL)

    # -- the deployed pattern: a hub per side, joined over the link; services connect ------
    def door(self, side: Side) -> str:
        """The door ``side`` looks through: its loopback, or from the base (without a hub
        of its own) the robot's across the link."""
        return LOCAL_DOOR if side == "robot" or self.base_hub else ROBOT_LINK_DOOR

    @property
    def hub_names(self) -> list[str]:
        """The liveliness names of the hubs :meth:`start_hubs` starts."""
        return ["hub", "hub_base"] if self.base_hub else ["hub"]

    def start_hubs(self) -> dict[str, NsProc]:
        """The robot's hub and, with ``base_hub``, the base station's, each once ready."""
        hubs = {"hub": self.start_hub("robot")}
        if self.base_hub:
            hubs["hub_base"] = self.start_hub("base")
        return hubs

    def zenoh_env(self, role: Role, **extra: str) -> dict[str, str]:
        """Settings of a process in ``role``: its deployed Zenoh config file, plain logs."""
        return common_env(BRIDGENAV_ZENOH__CONFIG_FILE=str(self.configs[role]), **extra)

    def start_hub(self, side: Side = "robot") -> NsProc:
        """The robot's hub (``robot-hub.json5``), or the base's (``hub_base``), once ready."""
        if side == "robot":
            insecure = {} if self.secure else {"BRIDGENAV_INSECURE": "true"}
            env, name = self.zenoh_env("robot-hub", **insecure), "hub"
        else:
            env, name = self.zenoh_env("base-hub", BRIDGENAV_INSTANCE="hub_base"), "hub_base"
        hub = self.start(side, [*bridgenav_argv(), "run", "hub"], env=env, name=name)
        hub.wait_for_log(rf"ready: bridgenav/\w+/health/{name}")
        return hub

    def start_service(self, side: Side, name: str, *, argv: Sequence[str] | None = None,
                      env: dict[str, str] | None = None) -> NsProc:
        """``bridgenav run NAME`` (or ``argv``) on ``side`` with that side's deployed config."""
        role: Role = "robot-service" if side == "robot" else "base-service"
        return self.start(side, list(argv) if argv else [*bridgenav_argv(), "run", name],
                          env=self.zenoh_env(role, **(env or {})), name=name)

    def start_stack(self, placement: dict[str, Side], *, shape: str = "cross", seed: int = 0,
                    overrides: dict[str, dict[str, Any]] | None = None) -> dict[str, NsProc]:
        """Start bridgenav services where ``placement`` says, with the demo's settings.

        Each service gets a TOML settings file: the demo's settings for it
        (:func:`bridgenav.services.demo.demo_settings`), then ``overrides[name]``, and the
        deployed Zenoh config of its side (the hubs: ``robot-hub.json5``, ``base-hub.json5``).
        One BLAS thread each, as the demo does: many processes share few cores.

        Raises
        ------
        ValueError : a hub placed on the wrong side, or base-station services placed without
            ``hub_base`` while the pair has a base hub (they would wait for it for ever).
        """
        from bridgenav.services.demo import demo_settings

        on_base = [n for n, side in placement.items() if side == "base" and n != "hub_base"]
        if self.base_hub and on_base and "hub_base" not in placement:
            raise ValueError(f"{on_base} run on the base station: place 'hub_base' there too")
        demo = demo_settings(shape, seed)
        procs = {}
        hubs: dict[str, tuple[Side, Role]] = {"hub": ("robot", "robot-hub"),
                                              "hub_base": ("base", "base-hub")}
        for name, side in placement.items():
            if name in hubs and hubs[name][0] != side:
                raise ValueError(f"{name} runs on the {hubs[name][0]} side")
            role: Role = (hubs[name][1] if name in hubs else
                          "robot-service" if side == "robot" else "base-service")
            values = {"robot_id": "ara1", "log_format": "plain", **demo.get(name, {}),
                      **(overrides or {}).get(name, {}),
                      "zenoh": {"config_file": str(self.configs[role])}}
            service = "hub" if name in hubs else name
            if name == "hub_base":
                values["instance"] = name
            if name == "hub" and not self.secure:
                values["insecure"] = True  # the lab door of deploy_configs, on purpose
            toml = self.workdir / f"{side}-{name}.toml"
            toml.write_text(toml_text(values))
            procs[name] = self.start(side, [*bridgenav_argv(), "run", service, "--config",
                                            str(toml)], env=dict(ONE_THREAD_ENV), name=name)
        return procs

    def _tool(self, side: Side, args: Sequence[str], name: str) -> NsProc:
        role: Role = "robot-service" if side == "robot" else "base-service"
        return self.start(side, [sys.executable, str(_NSTOOL), *args,
                                 "--config", str(self.configs[role])], name=name)

    def record(self, side: Side, topics: Sequence[str], *, name: str = "recorder",
               robot_id: str = "ara1", raw_key: str = "bridgenav/**") -> Recording:
        """Start a recorder of ``topics`` (see :data:`RECORDABLE`, or ``raw``) inside ``side``."""
        out = self.workdir / f"{side}-{name}.jsonl"
        proc = self._tool(side, ["record", "--robot", robot_id, "--out", str(out),
                                 "--key", raw_key, *topics], name)
        proc.wait_for_log(r"recording ")
        return Recording(out, proc)

    def publish(self, side: Side, key: str, *, rate_hz: float = 20.0,
                name: str = "publisher") -> NsProc:
        """Start publishing ``'<n> <time_ns>'`` on ``key`` inside ``side``."""
        proc = self._tool(side, ["publish", "--key", key, "--rate-hz", str(rate_hz)], name)
        proc.wait_for_log(r"publishing ")
        return proc

    def send_goal(self, side: Side, goal_id: int, pose: Sequence[float], *,
                  timeout_s: float = 60.0) -> NsProc:
        """Publish a mission goal from ``side`` (an operator's re-issued goal)."""
        x, y, yaw = (str(float(v)) for v in pose)
        return self._tool(side, ["goal", "--goal-id", str(goal_id), "--x", x, "--y", y,
                                 "--yaw", yaw, "--timeout-s", str(timeout_s)], f"goal{goal_id}")

    def watch_status(self, side: Side, *, name: str = "status-watch") -> Recording:
        """Poll the door from ``side`` as ``bridgenav status`` does (rows of topic status)."""
        out = self.workdir / f"{side}-{name}.jsonl"
        proc = self.start(side, [sys.executable, str(_NSTOOL), "watch-status",
                                 "--connect", self.door(side), "--out", str(out)], name=name)
        proc.wait_for_log(r"watching status ")
        return Recording(out, proc)

    def live(self, side: Side) -> list[str]:
        """The live services' names, queried inside ``side`` with its service config (the
        secure configs' credentials included), through its door."""
        role: Role = "robot-service" if side == "robot" else "base-service"
        r = self.run(side, [sys.executable, str(_NSTOOL), "live",
                            "--config", str(self.configs[role])])
        if r.returncode != 0:
            raise AssertionError(f"liveliness query failed in {side}: {r.stderr}")
        return json.loads(r.stdout)

    def status(self, side: Side) -> list[str]:
        """The names ``bridgenav status --json`` lists, run inside ``side`` through its door."""
        r = self.run(side, [*bridgenav_argv(), "status", "--connect", self.door(side),
                            "--json", "--timeout-s", "3"])
        if r.returncode != 0:
            raise AssertionError(f"bridgenav status failed in {side}: {r.stderr}")
        return sorted(s["name"] for s in json.loads(r.stdout)["services"])


@atexit.register
def _close_leftovers() -> None:  # pragma: no cover - only when a test process dies oddly
    for pair in list(_open_pairs):
        pair.close()


_sigterm: dict[str, Any] = {}  # "previous": the handler replaced while pairs are open


def _on_sigterm(signum: int, frame: Any) -> None:
    # As Ctrl-C: the test ends through its ``with`` blocks, which stop the processes and
    # delete the namespaces (the default action would leave both behind).
    raise KeyboardInterrupt(f"signal {signum}")


def _catch_sigterm() -> None:
    if threading.current_thread() is not threading.main_thread() or "previous" in _sigterm:
        return
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        _sigterm["previous"] = signal.signal(signal.SIGTERM, _on_sigterm)


def _release_sigterm() -> None:
    if "previous" in _sigterm and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _sigterm.pop("previous"))
