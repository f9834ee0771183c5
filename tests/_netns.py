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

Processes run with ``ip netns exec NS argv…`` (which ``exec``s: the pid is the program's), in
their own session, output to files in the test's directory, with ``PR_SET_PDEATHSIG`` set so
that they get SIGTERM if the test process dies without cleaning up. :meth:`NetnsPair.close` sends
SIGTERM to every process group, SIGKILL after a grace period, then SIGKILL to any pid still
inside the namespaces (``ip netns pids``), then deletes the namespaces (which destroys the
veth). It runs from ``__exit__`` whatever ended the block (an assertion, KeyboardInterrupt,
SIGTERM, which is turned into KeyboardInterrupt while a pair is open) and from ``atexit`` as
a backstop; at the start, namespaces of this naming scheme left by a
run whose pid is dead are cleaned the same way.

The same file is also a small command-line tool run *inside* a namespace (the test process
itself lives in the host's namespace and cannot reach the namespaces' loopback doors)::

    python tests/_netns.py record --config Z.json5 --out rec.jsonl pose cmd_vel
    python tests/_netns.py publish --config Z.json5 --key bridgenav/ara1/x
    python tests/_netns.py watch-status --connect tcp/10.213.0.1:7447 --out status.jsonl
    python tests/_netns.py live --config Z.json5

``record`` writes one JSON line per sample (receive time, key, the decoded fields that the
tests measure), ``watch-status`` one per ``hub.live_services`` query (what ``bridgenav
status`` calls); :class:`Recording` reads such a file back as it grows. ``live`` prints who
is alive once, asking with a config file (credentials included, for the secure configs).

>>> ROBOT_ADDR, BASE_ADDR
('10.213.0.1', '10.213.0.2')
>>> ns_names(4242, 3)
('bnav4242x3r', 'bnav4242x3b')
"""

from __future__ import annotations

import argparse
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
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

IP = shutil.which("ip") or "/usr/sbin/ip"
ROBOT_ADDR = "10.213.0.1"
BASE_ADDR = "10.213.0.2"
PREFIX_LEN = 30
#: The door inside each namespace (its own private loopback), as deployed.
LOCAL_DOOR = "tcp/127.0.0.1:7447"
#: The robot hub's endpoint on the link, which the base station's hub connects to.
ROBOT_LINK_DOOR = f"tcp/{ROBOT_ADDR}:7447"

Side = Literal["robot", "base"]
_NS_RX = re.compile(r"^bnav(\d+)x(\d+)[rb]$")
_CLEAN_ENV_PREFIXES = ("BRIDGENAV_", "NOTIFY_SOCKET", "WATCHDOG_", "JOURNAL_STREAM")
_counter = 0
_counter_lock = threading.Lock()
_open_pairs: list[NetnsPair] = []


def ns_names(pid: int, n: int) -> tuple[str, str]:
    """The robot and base namespace names of pair ``n`` of test run ``pid``."""
    return f"bnav{pid}x{n}r", f"bnav{pid}x{n}b"


def wait_until(predicate: Callable[[], Any], timeout_s: float, interval_s: float = 0.01) -> Any:
    """Poll ``predicate`` until it returns something truthy; that value, or None on timeout."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            return None
        time.sleep(interval_s)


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


@dataclass
class LoggedProc:
    """A launched process, its output in files: the handle of :meth:`NetnsPair.start`
    (:class:`NsProc`) and of ``conftest.py``'s ``launch`` fixture."""

    argv: list[str]
    popen: subprocess.Popen[bytes]
    stdout_path: Path
    stderr_path: Path
    started: float = field(default_factory=time.monotonic)
    default_log_timeout_s: ClassVar[float] = 15.0

    @property
    def label(self) -> str:
        """How a failure message names the process."""
        return repr(self.argv[:3])

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def stdout(self) -> str:
        return self.stdout_path.read_text(errors="replace")

    def wait_for_log(self, pattern: str, timeout_s: float | None = None) -> re.Match[str]:
        """Wait for ``pattern`` in stderr; fail with the output when it never comes."""
        import pytest

        rx = re.compile(pattern)
        timeout = self.default_log_timeout_s if timeout_s is None else timeout_s
        wait_until(lambda: rx.search(self.stderr()) or not self.alive(), timeout, 0.02)
        m = rx.search(self.stderr())
        if m is None:
            state = f"exited {self.popen.returncode}" if not self.alive() else "timed out"
            pytest.fail(f"{self.label} {state} waiting for {pattern!r}\n"
                        f"--- stderr ---\n{self.stderr()[-4000:]}")
        return m

    def signal(self, sig: int) -> None:
        if self.alive():
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.popen.pid, sig)

    def wait(self, timeout_s: float = 10.0) -> int:
        return self.popen.wait(timeout=timeout_s)


@dataclass(kw_only=True)
class NsProc(LoggedProc):
    """A process running inside one namespace, its output in files."""

    side: Side
    name: str
    default_log_timeout_s: ClassVar[float] = 20.0

    @property
    def label(self) -> str:
        return f"{self.side}/{self.name}"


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
        for p in self.procs:
            if p.alive():
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(p.pid, signal.SIGTERM)
        deadline = time.monotonic() + 5.0
        for p in self.procs:
            try:
                p.popen.wait(timeout=max(deadline - time.monotonic(), 0.01))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(p.pid, signal.SIGKILL)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.popen.wait(timeout=5)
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
        base = {k: v for k, v in os.environ.items() if not k.startswith(_CLEAN_ENV_PREFIXES)}
        base["PYTHONUNBUFFERED"] = "1"
        tag = f"{side}-{name or f'proc{len(self.procs)}'}"
        out, err = self.workdir / f"{tag}.stdout", self.workdir / f"{tag}.stderr"
        full = [sys.executable, "-c", _DIE_WITH_PARENT, str(os.getpid()),
                IP, "netns", "exec", self.netns[side], *argv]
        with out.open("wb") as fo, err.open("wb") as fe:
            popen = subprocess.Popen(full, stdout=fo, stderr=fe, stdin=subprocess.DEVNULL,
                                     env={**base, **(env or {})}, start_new_session=True)
        proc = NsProc(full, popen, out, err, side=side, name=name or tag)
        self.procs.append(proc)
        return proc

    def ip_exec_prefix(self, side: Side) -> list[str]:
        """``ip netns exec <namespace>``: put it before an argv to run that inside ``side``."""
        return [IP, "netns", "exec", self.netns[side]]

    def run(self, side: Side, argv: Sequence[str], *, timeout_s: float = 30.0,
            env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
        """Run ``argv`` to completion inside ``side``'s namespace (e.g. ``bridgenav status``)."""
        base = {k: v for k, v in os.environ.items() if not k.startswith(_CLEAN_ENV_PREFIXES)}
        return subprocess.run([IP, "netns", "exec", self.netns[side], *argv],
                              capture_output=True, text=True, timeout=timeout_s,
                              env={**base, **(env or {})}, stdin=subprocess.DEVNULL)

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
        hub = self.start(side, [*bridgenav_cmd(), "run", "hub"], env=env, name=name)
        hub.wait_for_log(rf"ready: bridgenav/\w+/health/{name}")
        return hub

    def start_service(self, side: Side, name: str, *, argv: Sequence[str] | None = None,
                      env: dict[str, str] | None = None) -> NsProc:
        """``bridgenav run NAME`` (or ``argv``) on ``side`` with that side's deployed config."""
        role: Role = "robot-service" if side == "robot" else "base-service"
        return self.start(side, list(argv) if argv else [*bridgenav_cmd(), "run", name],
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
        from bridgenav.services.demo import demo_settings, toml_text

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
            procs[name] = self.start(side, [*bridgenav_cmd(), "run", service, "--config",
                                            str(toml)], env=dict(_ONE_THREAD), name=name)
        return procs

    def _tool(self, side: Side, args: Sequence[str], name: str) -> NsProc:
        role: Role = "robot-service" if side == "robot" else "base-service"
        return self.start(side, [sys.executable, str(Path(__file__).resolve()), *args,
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
        proc = self.start(side, [sys.executable, str(Path(__file__).resolve()), "watch-status",
                                 "--connect", self.door(side), "--out", str(out)], name=name)
        proc.wait_for_log(r"watching status ")
        return Recording(out, proc)

    def live(self, side: Side) -> list[str]:
        """The live services' names, queried inside ``side`` with its service config (the
        secure configs' credentials included), through its door."""
        role: Role = "robot-service" if side == "robot" else "base-service"
        r = self.run(side, [sys.executable, str(Path(__file__).resolve()), "live",
                            "--config", str(self.configs[role])])
        if r.returncode != 0:
            raise AssertionError(f"liveliness query failed in {side}: {r.stderr}")
        return json.loads(r.stdout)

    def status(self, side: Side) -> list[str]:
        """The names ``bridgenav status --json`` lists, run inside ``side`` through its door."""
        r = self.run(side, [*bridgenav_cmd(), "status", "--connect", self.door(side),
                            "--json", "--timeout-s", "3"])
        if r.returncode != 0:
            raise AssertionError(f"bridgenav status failed in {side}: {r.stderr}")
        return sorted(s["name"] for s in json.loads(r.stdout)["services"])


@atexit.register
def _close_leftovers() -> None:  # pragma: no cover - only when a test process dies oddly
    for pair in list(_open_pairs):
        pair.close()


#: Run in each child before it execs ``ip netns exec …``: SIGTERM when the test process
#: dies, however it dies (PR_SET_PDEATHSIG survives exec), and exit at once if it already
#: has. A wrapper rather than ``preexec_fn``, which is unsafe in a process with threads.
_DIE_WITH_PARENT = (
    "import ctypes, os, signal, sys\n"
    "ctypes.CDLL(None).prctl(1, signal.SIGTERM)\n"
    "if os.getppid() != int(sys.argv[1]): sys.exit(0)\n"
    "os.execv(sys.argv[2], sys.argv[2:])\n"
)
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


# ---------------------------------------------------------------------------------------
# Zenoh settings for the two sides (as deployed: a hub per machine, joined over the link)
# ---------------------------------------------------------------------------------------


_ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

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


def common_env(**extra: str) -> dict[str, str]:
    return {"BRIDGENAV_LOG_FORMAT": "plain", "BRIDGENAV_ROBOT_ID": "ara1", **extra}


def idle_service_argv(name: str) -> list[str]:
    """A runner-based process that only holds its liveliness token, named ``name``."""
    return [sys.executable, "-c", _IDLE_SERVICE, name]


_IDLE_SERVICE = """
import sys
from bridgenav.config import ServiceSettings, load_settings
from bridgenav.services import runner

def run(settings):
    with runner.service(settings) as svc:
        svc.ready()
        svc.wait()

sys.exit(runner.run_function(run, load_settings(ServiceSettings, instance=sys.argv[1])))
"""


def bridgenav_cmd() -> list[str]:
    """The argv prefix that runs the ``bridgenav`` command line of this environment."""
    script = Path(sys.executable).with_name("bridgenav")
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-c", "from bridgenav.cli import main; main()"]


# ---------------------------------------------------------------------------------------
# Recording, read back by the tests
# ---------------------------------------------------------------------------------------


class Recording:
    """The JSON lines a ``record`` process writes, re-read as the file grows."""

    def __init__(self, path: Path, proc: NsProc | None = None) -> None:
        self.path = path
        self.proc = proc
        self._rows: list[dict[str, Any]] = []
        self._offset = 0
        self._partial = b""

    def rows(self, topic: str | None = None) -> list[dict[str, Any]]:
        """All rows so far (of ``topic`` when given), in receive order."""
        if self.path.exists():
            with self.path.open("rb") as f:
                f.seek(self._offset)
                chunk = f.read()
            self._offset += len(chunk)
            data = self._partial + chunk
            *lines, self._partial = data.split(b"\n")
            self._rows.extend(json.loads(line) for line in lines if line.strip())
        return [r for r in self._rows if topic is None or r["topic"] == topic]

    def wait_for(self, predicate: Callable[[dict[str, Any]], bool], topic: str,
                 timeout_s: float, *, after_ns: int = 0,
                 alive: Iterable[NsProc] = ()) -> dict[str, Any] | None:
        """The first row of ``topic`` received after ``after_ns`` satisfying ``predicate``.

        None at the deadline. Fails at once, with its log, when one of the ``alive``
        processes exits meanwhile (no point waiting for a mission whose robot died).
        """
        import pytest

        watched = list(alive)

        def find() -> dict[str, Any] | None:
            for p in watched:
                if not p.alive():
                    pytest.fail(f"{p.side}/{p.name} exited with {p.popen.returncode} while "
                                f"waiting on {topic}\n--- stderr ---\n{p.stderr()[-3000:]}")
            for r in self.rows(topic):
                if r["recv_ns"] > after_ns and predicate(r):
                    return r
            return None

        return wait_until(find, timeout_s, 0.02)


def gone_after_s(rows: list[dict[str, Any]], name: str, kill_ns: int) -> float | None:
    """Seconds from the kill to the end of the first query, started after it, without ``name``.

    None when every query after the kill still lists it. A later query listing it again
    would be a resurrection: asserted separately.
    """
    for r in rows:
        if r["t0_ns"] > kill_ns and r["services"] is not None and name not in r["services"]:
            return (r["recv_ns"] - kill_ns) / 1e9
    return None


def listed_again(rows: list[dict[str, Any]], name: str, gone_ns: int) -> bool:
    """True when a query started after ``gone_ns`` lists ``name`` again."""
    return any(r["t0_ns"] > gone_ns and name in (r["services"] or []) for r in rows)


def _summary(topic: str, payload: bytes) -> dict[str, Any]:
    if topic == "raw":
        return {"payload": payload.decode(errors="replace")[:200]}
    from bridgenav.msgs import (
        ControlProgressMsg,
        ErrorEventMsg,
        MissionGoalMsg,
        MissionStatusMsg,
        PathMsg,
        RobotPoseMsg,
        RouteMsg,
        StructureMsg,
        TrajectoryMsg,
        VelocityCommandMsg,
        decode,
    )

    kind = {"pose": RobotPoseMsg, "truth_pose": RobotPoseMsg, "cmd_vel": VelocityCommandMsg,
            "path": PathMsg, "route": RouteMsg,
            "status": MissionStatusMsg, "structure": StructureMsg, "trajectory": TrajectoryMsg,
            "progress": ControlProgressMsg, "events": ErrorEventMsg, "goal": MissionGoalMsg}[topic]
    msg: Any = decode(payload, kind)
    row: dict[str, Any] = {"stamp_ns": msg.header.stamp_ns, "seq": msg.header.seq}
    if topic in ("pose", "truth_pose"):
        row.update(x_m=msg.x_m, y_m=msg.y_m, yaw_rad=msg.yaw_rad, v_mps=msg.v_mps,
                   omega_radps=msg.omega_radps)
    elif topic == "cmd_vel":
        row.update(v_mps=msg.v_mps, omega_radps=msg.omega_radps, expires_ns=msg.expires_ns,
                   plan_id=msg.plan_id)
    elif topic in ("path", "route", "trajectory"):
        row.update(plan_id=msg.plan_id)
    elif topic == "events":
        row.update(service=msg.service, error_type=msg.error_type, message=msg.message)
    elif topic == "progress":
        row.update(plan_id=msg.plan_id, state=msg.state, elapsed_s=msg.elapsed_s,
                   duration_s=msg.duration_s, message=msg.message)
    elif topic == "status":
        row.update(state=str(msg.state), progress=msg.progress, goal_id=msg.goal_id,
                   message=msg.message,
                   inspected=[c.bar_id for c in msg.coverage if c.inspected],
                   bars=[c.bar_id for c in msg.coverage])
    return row


#: What ``record`` can subscribe to: a topic name -> the key under ``bridgenav/<robot>/``.
RECORDABLE = {
    "pose": "state/pose", "truth_pose": "sim/truth_pose", "cmd_vel": "control/cmd_vel",
    "path": "plan/path",
    "route": "plan/route", "status": "mission/status", "structure": "perception/structure",
    "trajectory": "control/trajectory", "progress": "control/progress", "events": "events/*",
    "goal": "mission/goal",
}


def _connect_config(path: str) -> Any:
    import zenoh

    return zenoh.Config.from_file(path)


def _record(args: argparse.Namespace) -> int:
    import zenoh

    if set(args.topics) - {"raw"}:
        # Imported before subscribing: done in the first callback, the import would hold
        # every sample behind it for most of a second (their rows written late).
        import bridgenav.msgs  # noqa: F401
    lock = threading.Lock()
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    # The session closes (no more callbacks) before the file does.
    with Path(args.out).open("a", buffering=1) as out, \
            zenoh.open(_connect_config(args.config)) as session:

        def writer(topic: str) -> Callable[[Any], None]:
            def on_sample(sample: Any) -> None:
                recv_ns = time.time_ns()
                try:
                    row = _summary(topic, sample.payload.to_bytes())
                except Exception as err:  # a recorder reports what it cannot read, goes on
                    row = {"error": f"{type(err).__name__}: {err}"[:300]}
                row.update(topic=topic, key=str(sample.key_expr), recv_ns=recv_ns)
                with lock:
                    out.write(json.dumps(row) + "\n")

            return on_sample

        subs = []
        for topic in args.topics:
            key = args.key if topic == "raw" else f"bridgenav/{args.robot}/{RECORDABLE[topic]}"
            subs.append(session.declare_subscriber(key, writer(topic)))
        print(f"recording {args.topics} ({args.config})", file=sys.stderr, flush=True)
        stop.wait()
        for s in subs:
            s.undeclare()
    return 0


def _publish(args: argparse.Namespace) -> int:
    import zenoh

    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    with zenoh.open(_connect_config(args.config)) as session:
        pub = session.declare_publisher(args.key)
        print(f"publishing on {args.key} ({args.config})", file=sys.stderr, flush=True)
        n = 0
        while not stop.wait(1.0 / args.rate_hz):
            pub.put(f"{n} {time.time_ns()}".encode())
            n += 1
    return 0


def _goal(args: argparse.Namespace) -> int:
    """Publish one mission goal (as an operator would), wait for its route."""
    import zenoh

    from bridgenav.msgs import Header, MissionGoalMsg, Pose2DMsg, RouteMsg, decode, encode, keys

    with zenoh.open(_connect_config(args.config)) as session:
        routes = session.declare_subscriber(keys.route(args.robot),
                                            zenoh.handlers.FifoChannel(64))
        pub = session.declare_publisher(keys.goal(args.robot),
                                        congestion_control=zenoh.CongestionControl.BLOCK)
        if not wait_until(lambda: pub.matching_status.matching, args.timeout_s):
            print("no subscriber of the goal key", file=sys.stderr, flush=True)
            return 1
        pub.put(encode(MissionGoalMsg(
            header=Header(stamp_ns=time.time_ns(), frame_id="map", seq=0),
            goal_id=args.goal_id, start=Pose2DMsg(x_m=args.x, y_m=args.y, yaw_rad=args.yaw),
            end="farthest", request_frame=True)))
        print(f"goal {args.goal_id} published", file=sys.stderr, flush=True)
        deadline = time.monotonic() + args.timeout_s
        while time.monotonic() < deadline:
            sample = routes.try_recv()
            if sample is None:
                time.sleep(0.01)
                continue
            if decode(sample.payload.to_bytes(), RouteMsg).plan_id == args.goal_id:
                print(f"route of goal {args.goal_id} seen", file=sys.stderr, flush=True)
                return 0
    print(f"no route of goal {args.goal_id} within {args.timeout_s} s", file=sys.stderr)
    return 1


def _watch_status(args: argparse.Namespace) -> int:
    """Ask the door who is alive, again and again, exactly as ``bridgenav status`` does."""
    from bridgenav.services.hub import live_services

    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    print(f"watching status through {args.connect}", file=sys.stderr, flush=True)
    with Path(args.out).open("a", buffering=1) as out:
        while not stop.is_set():
            t0 = time.time_ns()
            try:
                report = live_services(args.connect, timeout_s=2.0)
                row: dict[str, Any] = {"services": [s.name for s in report.services],
                                       "errors": list(report.errors)}
            except Exception as err:  # an unreachable door is a row too
                row = {"services": None, "errors": [f"{type(err).__name__}: {err}"[:300]]}
            row.update(topic="status", t0_ns=t0, recv_ns=time.time_ns())
            out.write(json.dumps(row) + "\n")
            stop.wait(args.period_s)
    return 0


def _live(args: argparse.Namespace) -> int:
    """Print the names of the live services as a JSON list, asked with a config file."""
    import zenoh

    with zenoh.open(_connect_config(args.config)) as session:
        names = sorted({str(r.ok.key_expr).rsplit("/", 1)[1]
                        for r in session.liveliness().get(f"bridgenav/{args.robot}/health/*",
                                                          timeout=args.timeout_s)
                        if r.ok is not None})
    print(json.dumps(names))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """The in-namespace tool: ``record``, ``publish``, ``watch-status``, ``goal``, ``live``."""
    parser = argparse.ArgumentParser(prog="_netns.py")
    sub = parser.add_subparsers(dest="cmd", required=True)
    rec = sub.add_parser("record", help="write received samples as JSON lines")
    rec.add_argument("--config", required=True, help="Zenoh JSON5 config file")
    rec.add_argument("--robot", default="ara1")
    rec.add_argument("--out", required=True)
    rec.add_argument("--key", default="bridgenav/**", help="the key of the 'raw' topic")
    rec.add_argument("topics", nargs="+", choices=[*RECORDABLE, "raw"])
    pub = sub.add_parser("publish", help="publish '<n> <time_ns>' at a fixed rate")
    pub.add_argument("--config", required=True, help="Zenoh JSON5 config file")
    pub.add_argument("--key", required=True)
    pub.add_argument("--rate-hz", type=float, default=20.0)
    watch = sub.add_parser("watch-status", help="poll the door's live services as JSON lines")
    watch.add_argument("--connect", required=True)
    watch.add_argument("--out", required=True)
    watch.add_argument("--period-s", type=float, default=0.02)
    live = sub.add_parser("live", help="print the live services' names (a JSON list)")
    live.add_argument("--config", required=True, help="Zenoh JSON5 config file")
    live.add_argument("--robot", default="ara1")
    live.add_argument("--timeout-s", type=float, default=3.0)
    goal = sub.add_parser("goal", help="publish one mission goal and wait for its route")
    goal.add_argument("--config", required=True, help="Zenoh JSON5 config file")
    goal.add_argument("--robot", default="ara1")
    goal.add_argument("--goal-id", type=int, required=True)
    for name in ("x", "y", "yaw"):
        goal.add_argument(f"--{name}", type=float, required=True)
    goal.add_argument("--timeout-s", type=float, default=60.0)
    args = parser.parse_args(argv)
    tools = {"record": _record, "publish": _publish, "watch-status": _watch_status,
             "goal": _goal, "live": _live}
    return tools[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
