"""The demo mission, and the reusable way to start a stack of bridgenav processes.

``bridgenav demo`` (:func:`run_demo`) starts the hub (the door) and the six services as
separate OS processes on loopback, each from a generated TOML settings file, watches the
mission through the door with an :class:`Observer`, prints progress on stderr, stops every
process (SIGTERM, then SIGKILL after a grace period; children also get SIGTERM if the demo
itself dies, via ``PR_SET_PDEATHSIG``), and writes the report JSON and the figure
(:mod:`bridgenav.services.report`).

For tests and tools, :class:`Stack` starts any set of services with any settings::

    with Stack(tmp_path, door=f"tcp/127.0.0.1:{port}") as stack:
        stack.start("hub")
        stack.start("sim_robot", shape="L", cloud_rate_hz=0.0)
        stack.start("perception")
        stack.wait_live(["hub", "sim_robot", "perception"], timeout_s=30)
        ...
    # every process stopped, also on an exception or Ctrl-C

and :class:`Observer` is a Zenoh client of the door that records what the stack publishes.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import zenoh

from bridgenav.config import DOOR, Robot, ZenohSettings
from bridgenav.errors import InvalidInputError
from bridgenav.msgs import (
    CodecError,
    ControlProgressMsg,
    ErrorEventMsg,
    MissionGoalMsg,
    MissionState,
    MissionStatusMsg,
    PathMsg,
    RobotPoseMsg,
    RouteMsg,
    StructureMsg,
    TrajectoryMsg,
    decode,
    keys,
)
from bridgenav.services import SERVICES
from bridgenav.services.runner import zenoh_config

__all__ = [
    "DEFAULT_SEED",
    "DEFAULT_SHAPE",
    "DEMO_SERVICES",
    "DemoError",
    "Observer",
    "ServiceProcess",
    "Stack",
    "demo_settings",
    "door_is_free",
    "free_door",
    "run_demo",
    "toml_text",
]

#: The processes of the demo, in start order (the hub first: it is the door).
DEMO_SERVICES: tuple[str, ...] = (
    "hub", "sim_robot", "localizer", "perception", "route_planner", "path_planner",
    "motion_controller", "mission",
)
#: The demo's default structure: a T drawn with seed 1 (flanges 0.50-0.70 m, rotated). Among
#: the paper shapes it is one that plans, tracks and covers every true bar reliably in about
#: a minute; the nominal cross (seed 0) covers its perceived bars but misses the last
#: centimetres of one true bar end (perception sees that arm ~6 cm short), and the K's
#: trajectory takes ~105 s (many turns in place).
DEFAULT_SHAPE, DEFAULT_SEED = "T", 1
_CLEAN_ENV_PREFIXES = ("BRIDGENAV_", "NOTIFY_SOCKET", "WATCHDOG_", "JOURNAL_STREAM")


class DemoError(InvalidInputError):
    """The demo cannot run as asked (the door's port is taken, a process died on start)."""


# ---------------------------------------------------------------------------------------
# Settings files
# ---------------------------------------------------------------------------------------


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str | Path):
        return json.dumps(str(v))
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise InvalidInputError(f"cannot write {v!r} ({type(v).__name__}) to TOML")


def toml_text(settings: Mapping[str, Any]) -> str:
    """A TOML document of ``settings`` (scalars, lists, nested tables; None is left out).

    >>> print(toml_text({"robot_id": "ara1", "zenoh": {"connect": ["tcp/127.0.0.1:7447"]}}))
    robot_id = "ara1"
    <BLANKLINE>
    [zenoh]
    connect = ["tcp/127.0.0.1:7447"]
    <BLANKLINE>
    """
    lines: list[str] = []
    tables: list[tuple[str, Mapping[str, Any]]] = []
    for k, v in settings.items():
        if v is None:
            continue
        if isinstance(v, Mapping):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    out = "\n".join(lines) + "\n"
    for name, table in tables:
        body = toml_text(table)
        out += f"\n[{name}]\n" + body.replace("\n[", f"\n[{name}.")
    return out


# ---------------------------------------------------------------------------------------
# Processes
# ---------------------------------------------------------------------------------------


def _bridgenav_argv() -> list[str]:
    script = Path(sys.executable).with_name("bridgenav")
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-c", "from bridgenav.cli import main; main()"]


#: Run in the child, then exec the service: SIGTERM when the parent (the demo) dies, and
#: exit at once if it already has. A wrapper rather than ``preexec_fn``, which is unsafe in
#: a process with threads (the observer's Zenoh session has many).
_DIE_WITH_PARENT = (
    "import ctypes, os, signal, sys\n"
    "ctypes.CDLL(None).prctl(1, signal.SIGTERM)\n"
    "if os.getppid() != int(sys.argv[1]): sys.exit(0)\n"
    "os.execv(sys.argv[2], sys.argv[2:])\n"
)


@dataclass
class ServiceProcess:
    """One started process: its name, robot id, ``Popen``, settings file and log file."""

    name: str
    robot_id: str
    popen: subprocess.Popen[bytes]
    config_path: Path
    log_path: Path
    started_s: float = field(default_factory=time.monotonic)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def log_tail(self, n_lines: int = 20) -> str:
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-n_lines:])

    def signal(self, sig: int) -> None:
        """Send ``sig`` to the process group (the process and anything it started)."""
        if self.alive():
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.popen.pid, sig)


class Stack:
    """Processes of one bridgenav stack, started from generated settings files.

    Parameters
    ----------
    workdir : directory for the settings files (``<name>.toml``) and logs (``<name>.log``).
    door : the hub's endpoint; every service connects to it.
    robot_id : the robot id of every process.
    env : extra environment variables of every process.
    log_level : the processes' log level.

    Every process runs in its own session (process group), with ``BRIDGENAV_*`` variables
    removed from its environment (its settings file is the whole configuration), one BLAS
    thread (many processes share few cores) and ``PR_SET_PDEATHSIG`` set, so no process
    outlives the stack. :meth:`stop` (and leaving the ``with`` block) sends SIGTERM to every
    process, the hub last, then SIGKILL to any still alive after ``grace_s``.
    """

    def __init__(self, workdir: Path | str, *, door: str = DOOR, robot_id: str = "ara1",
                 env: Mapping[str, str] | None = None, log_level: str = "INFO") -> None:
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.door = door
        self.robot_id = keys.validate_name(robot_id)
        self.log_level = log_level
        self.extra_env = dict(env or {})
        self.procs: dict[str, ServiceProcess] = {}
        self._observer: Observer | None = None

    def __enter__(self) -> Stack:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def settings_for(self, service: str, **settings: Any) -> dict[str, Any]:
        """The settings written for ``service``: robot id, door, plain logs, then ``settings``
        (a ``zenoh`` table in ``settings`` is merged into the generated one)."""
        base_name = service.split(":", 1)[0]
        if base_name not in SERVICES:
            raise InvalidInputError(f"unknown service {base_name!r}; known: {sorted(SERVICES)}")
        zen = ({"mode": "router", "listen": [self.door], "connect": []} if base_name == "hub"
               else {"connect": [self.door]})
        zen |= dict(settings.pop("zenoh", {}) or {})
        return {"robot_id": self.robot_id, "log_level": self.log_level, "log_format": "plain",
                **settings, "zenoh": zen}

    def start(self, service: str, *, instance: str | None = None, **settings: Any
              ) -> ServiceProcess:
        """Start ``bridgenav run SERVICE --config <workdir>/<name>.toml``.

        ``instance`` names a second copy of a service (its health and events keys use it);
        ``settings`` are fields of the service's settings class.

        Raises
        ------
        InvalidInputError
            An unknown service, or a name already started.
        """
        name = instance or service
        if name in self.procs and self.procs[name].alive():
            raise InvalidInputError(f"{name!r} is already running in this stack")
        values = self.settings_for(service, **settings)
        if instance is not None:
            values["instance"] = instance
        cfg = self.workdir / f"{name}.toml"
        cfg.write_text(toml_text(values))
        log_path = self.workdir / f"{name}.log"
        env = {k: v for k, v in os.environ.items() if not k.startswith(_CLEAN_ENV_PREFIXES)}
        env |= {"PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
                "MKL_NUM_THREADS": "1", **self.extra_env}
        argv = [sys.executable, "-c", _DIE_WITH_PARENT, str(os.getpid()), *_bridgenav_argv(),
                "run", service, "--config", str(cfg)]
        with log_path.open("wb") as log:
            popen = subprocess.Popen(
                argv, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, env=env,
                start_new_session=True,
            )
        proc = ServiceProcess(name, str(values["robot_id"]), popen, cfg, log_path)
        self.procs[name] = proc
        return proc

    def observer(self) -> Observer:
        """The stack's :class:`Observer` (opened on first use, closed by :meth:`stop`)."""
        if self._observer is None:
            self._observer = Observer(self.door, robot_id=self.robot_id)
        return self._observer

    def dead(self) -> list[ServiceProcess]:
        """Started processes that have exited."""
        return [p for p in self.procs.values() if not p.alive()]

    def wait_live(self, names: Iterable[str], timeout_s: float = 60.0) -> None:
        """Wait until every process in ``names`` holds its liveliness token (under its own
        robot id).

        Raises
        ------
        DemoError
            A process exited first (with its log's tail), or the deadline passed (naming
            the processes still missing).
        """
        wanted = list(names)
        obs = self.observer()
        deadline = time.monotonic() + timeout_s
        while True:
            dead = [p for p in self.dead() if p.name in wanted]
            if dead:
                p = dead[0]
                raise DemoError(f"{p.name} exited with code {p.popen.returncode} before it was "
                                f"ready; its log ({p.log_path}) ends:\n{p.log_tail()}")
            alive = obs.alive()
            missing = [n for n in wanted if keys.health(self._robot_of(n), n) not in alive]
            if not missing:
                return
            if time.monotonic() > deadline:
                raise DemoError(f"not live after {timeout_s:g} s: {', '.join(missing)} "
                                f"(logs in {self.workdir})")
            time.sleep(0.05)

    def _robot_of(self, name: str) -> str:
        p = self.procs.get(name)
        return p.robot_id if p is not None else self.robot_id

    def stop(self, *, grace_s: float = 5.0, last: Iterable[str] = ()
             ) -> dict[str, int | None]:
        """SIGTERM every process, then those named in ``last`` (a recorder that must see
        the others' final messages), the hub last; SIGKILL what is left after ``grace_s``.

        Returns each process's exit code (negative: killed by that signal).
        """
        if self._observer is not None:
            self._observer.close()
            self._observer = None
        final = set(last) - {"hub"}
        groups = [[p for n, p in self.procs.items() if n != "hub" and n not in final],
                  [p for n, p in self.procs.items() if n in final],
                  [p for n, p in self.procs.items() if n == "hub"]]
        for group in groups:
            for p in group:
                p.signal(signal.SIGTERM)
            deadline = time.monotonic() + grace_s
            for p in group:
                try:
                    p.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    p.signal(signal.SIGKILL)
                    p.popen.wait(timeout=5.0)
        return {n: p.popen.returncode for n, p in self.procs.items()}


def door_is_free(door: str) -> bool:
    """True when the TCP port of a ``tcp/HOST:PORT`` door can be bound on HOST now."""
    host, port = _host_port(door)
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def free_door(host: str = "127.0.0.1") -> str:
    """A ``tcp/HOST:PORT`` door on a port that is free now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"


def _host_port(door: str) -> tuple[str, int]:
    proto, _, addr = door.partition("/")
    host, _, port = addr.rpartition(":")
    if proto != "tcp" or not host or not port.isdigit():
        raise DemoError(f"the demo's door must be tcp/HOST:PORT, got {door!r}")
    return host.strip("[]"), int(port)


# ---------------------------------------------------------------------------------------
# Watching the stack through the door
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Received:
    """One message seen by the :class:`Observer`: arrival time (monotonic s) and message."""

    t_s: float
    msg: Any


class Observer:
    """A Zenoh client of the door that records what the stack publishes.

    Small messages are decoded as they arrive (the callback only decodes and appends);
    clouds and velocity commands are only timed (their arrival is what the latencies need).
    Liveliness tokens (of every robot id) are tracked from a history subscriber.
    """

    _DECODED: Mapping[str, type] = {
        "state/pose": RobotPoseMsg, "sim/truth_pose": RobotPoseMsg,
        "perception/structure": StructureMsg, "plan/route": RouteMsg,
        "plan/path": PathMsg, "control/trajectory": TrajectoryMsg,
        "control/progress": ControlProgressMsg, "mission/goal": MissionGoalMsg,
        "mission/status": MissionStatusMsg,
    }
    _TIMED: tuple[str, ...] = ("sensor/cloud", "control/cmd_vel")

    def __init__(self, door: str, *, robot_id: str = "ara1", connect_timeout_s: float = 20.0
                 ) -> None:
        self.robot_id = robot_id
        conf = zenoh_config(ZenohSettings(mode="client", connect=(door,),
                                          connect_timeout_s=connect_timeout_s))
        self.session = zenoh.open(conf)
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self.messages: dict[str, list[Received]] = {t: [] for t in self._DECODED}
        self.arrivals: dict[str, list[float]] = {t: [] for t in self._TIMED}
        self.events: list[Received] = []
        self.decode_errors: list[str] = []
        self._alive: set[str] = set()
        root = keys.robot_root(robot_id)
        self._subs = [
            self.session.declare_subscriber(f"{root}/{topic}", self._decoder(topic, kind))
            for topic, kind in self._DECODED.items()
        ]
        self._subs += [self.session.declare_subscriber(f"{root}/{t}", self._timer(t))
                       for t in self._TIMED]
        self._subs.append(self.session.declare_subscriber(keys.events_all(robot_id),
                                                          self._on_event))
        self._subs.append(self.session.liveliness().declare_subscriber(
            keys.health_all(None), self._on_token, history=True))

    def _decoder(self, topic: str, kind: type) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            t = time.monotonic()
            try:
                msg = decode(sample.payload.to_bytes(), kind)
            except CodecError as err:
                with self._cond:
                    self.decode_errors.append(f"{sample.key_expr}: {err}")
                return
            with self._cond:
                self.messages[topic].append(Received(t, msg))
                self._cond.notify_all()
        return on_sample

    def _timer(self, topic: str) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            with self._cond:
                self.arrivals[topic].append(time.monotonic())
                self._cond.notify_all()
        return on_sample

    def _on_event(self, sample: zenoh.Sample) -> None:
        t = time.monotonic()
        try:
            msg = decode(sample.payload.to_bytes(), ErrorEventMsg)
        except CodecError as err:
            with self._cond:
                self.decode_errors.append(f"{sample.key_expr}: {err}")
            return
        with self._cond:
            self.events.append(Received(t, msg))
            self._cond.notify_all()

    def _on_token(self, sample: zenoh.Sample) -> None:
        with self._cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(str(sample.key_expr))
            else:
                self._alive.discard(str(sample.key_expr))
            self._cond.notify_all()

    # -- reading -----------------------------------------------------------------------
    def alive(self) -> set[str]:
        with self._cond:
            return set(self._alive)

    def received(self, topic: str) -> list[Received]:
        with self._cond:
            return list(self.messages[topic])

    def last(self, topic: str) -> Received | None:
        with self._cond:
            got = self.messages[topic]
            return got[-1] if got else None

    def arrival_times(self, topic: str) -> list[float]:
        with self._cond:
            return list(self.arrivals[topic])

    def error_events(self, service: str | None = None) -> list[ErrorEventMsg]:
        with self._cond:
            return [r.msg for r in self.events if service is None or r.msg.service == service]

    def wait_for(self, predicate: Callable[[Observer], Any], timeout_s: float) -> Any:
        """Wait until ``predicate(self)`` is truthy; its value, or None at the deadline."""
        deadline = time.monotonic() + timeout_s
        while True:
            value = predicate(self)
            if value:
                return value
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            with self._cond:
                self._cond.wait(min(left, 0.1))

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self.session.close()


# ---------------------------------------------------------------------------------------
# The demo
# ---------------------------------------------------------------------------------------


def demo_settings(shape: str, seed: int) -> dict[str, dict[str, Any]]:
    """The settings of each demo service (beyond robot id, door and logging)."""
    return {
        "hub": {},
        # Frames at 1 Hz while the robot drives: the localizer registers them against its map
        # to correct the odometry's drift (2 %, 0.5 deg/m by default).
        "sim_robot": {"shape": shape, "structure_seed": seed, "seed": seed,
                      "cloud_rate_hz": 1.0},
        "localizer": {},
        "perception": {},
        "route_planner": {},
        "path_planner": {"seed": seed},
        "motion_controller": {},
        "mission": {"services_timeout_s": 60.0},
    }


_FINAL = {MissionState.DONE, MissionState.FAILED, MissionState.STOPPED}


def run_demo(
    *,
    shape: str = DEFAULT_SHAPE,
    seed: int = DEFAULT_SEED,
    door: str = DOOR,
    free_port: bool = False,
    timeout_s: float = 110.0,
    json_path: Path | None = None,
    figure_path: Path | None = None,
    workdir: Path | None = None,
    progress: TextIO | None = None,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    chaos: int = 0,
    chaos_seed: int = 0,
    record_path: Path | None = None,
    layout: Path | None = None,
) -> dict[str, Any]:
    """Run one demo mission end to end; the report (see :mod:`bridgenav.services.report`).

    Parameters
    ----------
    shape, seed : the simulated structure (``make_structure(shape, seed=seed)``).
    layout : a structure of the user's own instead (a GeoJSON layout,
        :func:`bridgenav.layout.load_layout`); ``shape`` is then ignored.
    door : the hub's endpoint (``tcp/HOST:PORT``).
    free_port : when the door's port is taken, use a free port on the same host instead of
        failing.
    timeout_s : the whole mission's deadline, from the start of the processes.
    json_path, figure_path : where to write the report JSON and the figure (optional).
    workdir : where settings files and logs go (default: a new temporary directory, kept).
    progress : where progress lines go (default stderr).
    overrides : per service, settings that replace the demo's (e.g. faster limits in tests).
    chaos : SIGKILL a random process this many times during the mission, each restarted
        about a second later (:class:`bridgenav.services.chaos.Chaos`); the report lists
        the kills under ``chaos``.
    chaos_seed : the seed of the victims and times.
    record_path : record the mission into this MCAP file (the recorder starts before the
        services and stops after them; the report says where, under ``recording``).

    Raises
    ------
    DemoError
        An unknown shape, the door's port is taken (and not ``free_port``), or a process
        could not start.
    """
    from bridgenav.services import report as reporting
    from bridgenav.sim.structures import SHAPES

    truth = None
    if layout is not None:
        from bridgenav.layout import load_layout

        truth = load_layout(layout)  # LayoutError names the feature, before any process
        shape = truth.name
    elif shape not in SHAPES:
        raise DemoError(f"unknown shape {shape!r}; expected one of {list(SHAPES)}")
    out = progress if progress is not None else sys.stderr
    host, _ = _host_port(door)
    if not door_is_free(door):
        if not free_port:
            raise DemoError(f"the door {door} is taken (another bridgenav hub or demo "
                            "running?); stop it, pass --door tcp/127.0.0.1:PORT, or "
                            "--free-port to pick a free port")
        door = free_door(host)
    wd = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix="bridgenav-demo-"))
    t0 = time.monotonic()

    def say(text: str) -> None:
        print(f"[{time.monotonic() - t0:6.1f} s] {text}", file=out, flush=True)

    say(f"demo: shape {shape}, seed {seed}, door {door}, logs in {wd}")
    settings = demo_settings(shape, seed)
    if layout is not None:
        settings["sim_robot"] = {**settings["sim_robot"], "layout": str(Path(layout).resolve())}
        del settings["sim_robot"]["shape"]
    # the mission's store in the workdir: a restarted mission continues the same mission
    settings["mission"] = {"state_dir": str(wd / "mission-state"), **settings["mission"]}
    for name, values in (overrides or {}).items():
        settings[name] = {**settings[name], **values}
    status: MissionStatusMsg | None = None
    monkey = None
    with Stack(wd, door=door) as stack:
        stack.start("hub")
        obs = stack.observer()
        if record_path is not None:
            record_path.parent.mkdir(parents=True, exist_ok=True)
            stack.start("recorder", out=str(record_path))
            stack.wait_live(["hub", "recorder"], timeout_s=min(60.0, timeout_s))
            say(f"recording into {record_path}")
        for name in DEMO_SERVICES[1:]:
            stack.start(name, **settings[name])
        stack.wait_live(DEMO_SERVICES, timeout_s=min(60.0, timeout_s))
        say(f"all {len(DEMO_SERVICES)} processes live")
        if chaos > 0:
            from bridgenav.services.chaos import Chaos

            # every process but the simulator, which is the robot itself (see Chaos)
            monkey = Chaos(stack, obs, settings, n=chaos, seed=chaos_seed,
                           targets=tuple(n for n in DEMO_SERVICES if n != "sim_robot"),
                           t0_s=t0, say=say).start()
        last_line, last_print = "", 0.0
        deadline = t0 + timeout_s
        while time.monotonic() < deadline:
            dead = [p for p in stack.dead() if monkey is None or not monkey.is_down(p.name)]
            if dead:
                p = dead[0]
                say(f"{p.name} exited with code {p.popen.returncode}; its log ends:\n"
                    f"{p.log_tail()}")
                break
            got = obs.last("mission/status")
            status = got.msg if got is not None else None
            line, where = _progress_line(status, obs)
            now = time.monotonic()
            if line != last_line or now - last_print > 5.0:
                say(f"{line}{where}")
                last_line, last_print = line, now
            if status is not None and status.state in _FINAL:
                break
            seen = len(obs.received("mission/status"))
            obs.wait_for(lambda o, n=seen: len(o.received("mission/status")) > n, 0.5)
        else:
            say(f"timed out after {timeout_s:g} s")
        if monkey is not None:
            monkey.stop()
        result = reporting.build_report(
            obs, shape=shape, seed=seed, door=door, t0_s=t0, timed_out=time.monotonic()
            >= deadline, dead=[p.name for p in stack.dead()],
            robot=Robot(**settings["sim_robot"].get("robot", {})).model(), truth=truth,
        )
        codes = stack.stop(last=("recorder",))
        pids = {n: p.pid for n, p in stack.procs.items()}
    if record_path is not None:
        result["recording"] = {"path": str(record_path), "exit_code": codes.get("recorder")}
    result["exit_codes"] = codes
    result["pids"] = pids
    if monkey is not None:
        result["chaos"] = {"requested": chaos, "seed": chaos_seed,
                           "kills": [k.as_dict() for k in monkey.kills]}
    result["workdir"] = str(wd)
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(result, indent=2) + "\n")
    if figure_path is not None:
        figure_path.parent.mkdir(parents=True, exist_ok=True)
        reporting.write_figure(result, figure_path)
    say(reporting.summary(result))
    for k in result.get("chaos", {}).get("kills", []):
        say(f"chaos: {k['service']} SIGKILLed at {k['killed_s']:.1f} s (pid {k['pid']}, "
            f"while {k['mission_state']}), restarted at {k['restarted_s']:.1f} s")
    return result


def _progress_line(status: MissionStatusMsg | None, obs: Observer) -> tuple[str, str]:
    """The status line (printed when it changes) and where the robot is (appended)."""
    if status is None:
        return "waiting for the mission's first status", ""
    done = sum(b.inspected for b in status.coverage)
    bars = f"bars {done}/{len(status.coverage)}" if status.coverage else "bars -"
    pose = obs.last("state/pose")
    where = ""
    if pose is not None and status.state == MissionState.EXECUTING:
        p = pose.msg
        where = f"; robot at ({p.x_m:+.2f}, {p.y_m:+.2f}, {p.yaw_rad:+.2f})"
    return (f"{status.state.value:<17} {bars} ({100 * status.progress:3.0f}%)  "
            f"{status.message}"), where
