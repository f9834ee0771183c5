"""Starting bridgenav processes: process handles, ports, generated TOML settings files.

One way to start a child, used by the demo (:mod:`bridgenav.services.demo`), by the tests
(``conftest.py``'s ``launch``, the network-namespace pair) and by ``bridgenav stack``:
:func:`spawn` starts it in its own session (process group), stdin closed, output to files,
``BRIDGENAV_*`` and systemd variables removed from its environment, and
``PR_SET_PDEATHSIG`` set, so that no child outlives the process that started it, however
that one dies. :func:`stop_all` stops a set of them: SIGTERM to each group, SIGKILL to
what is left after a grace period.

:class:`Stack` starts bridgenav services from generated settings files::

    with Stack(tmp_path, door=free_door()) as stack:
        stack.start("hub")
        stack.start("sim_robot", shape="L", cloud_rate_hz=0.0)
        stack.start("perception")
        stack.wait_live(["hub", "sim_robot", "perception"], timeout_s=30)
        ...
    # every process stopped, also on an exception or Ctrl-C
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from bridgenav.config import DOOR
from bridgenav.errors import InvalidInputError
from bridgenav.msgs import keys
from bridgenav.services import SERVICES
from bridgenav.services.observer import Observer

__all__ = [
    "CLEAN_ENV_PREFIXES",
    "ONE_THREAD_ENV",
    "LaunchError",
    "Process",
    "ServiceProcess",
    "Stack",
    "bridgenav_argv",
    "child_env",
    "door_is_free",
    "free_door",
    "free_port",
    "host_port",
    "spawn",
    "stop_all",
    "toml_text",
    "wait_until",
]

#: Variables a child never inherits: its settings file (or the ``env`` it is given) is its
#: whole configuration, and systemd's notify and journal sockets belong to the parent.
CLEAN_ENV_PREFIXES = ("BRIDGENAV_", "NOTIFY_SOCKET", "WATCHDOG_", "JOURNAL_STREAM")
#: One BLAS thread: many processes share few cores.
ONE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class LaunchError(InvalidInputError):
    """Processes cannot be started as asked (a taken port, an exit before being ready)."""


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


def bridgenav_argv() -> list[str]:
    """The argv prefix that runs the ``bridgenav`` command line of this environment."""
    script = Path(sys.executable).with_name("bridgenav")
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-c", "from bridgenav.cli import main; main()"]


def child_env(extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """This process's environment without :data:`CLEAN_ENV_PREFIXES`, unbuffered Python
    output, then ``extra``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(CLEAN_ENV_PREFIXES)}
    env["PYTHONUNBUFFERED"] = "1"
    return env | dict(extra or {})


def wait_until(predicate: Callable[[], Any], timeout_s: float, interval_s: float = 0.01) -> Any:
    """Poll ``predicate`` until it returns something truthy; that value, or None once
    ``timeout_s`` has passed."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            return None
        time.sleep(interval_s)


#: Run in the child, then exec the program: SIGTERM when the parent dies (PR_SET_PDEATHSIG
#: survives exec), and exit at once if it already has. A wrapper rather than
#: ``preexec_fn``, which is unsafe in a process with threads (a Zenoh session has many).
_DIE_WITH_PARENT = (
    "import ctypes, os, signal, sys\n"
    "ctypes.CDLL(None).prctl(1, signal.SIGTERM)\n"
    "if os.getppid() != int(sys.argv[1]): sys.exit(0)\n"
    "os.execvp(sys.argv[2], sys.argv[2:])\n"
)


@dataclass
class Process:
    """One started process: the argv asked for, its ``Popen``, the files its output goes to.

    ``stderr_path`` is ``stdout_path`` when the two streams share one log.
    """

    argv: list[str]
    popen: subprocess.Popen[bytes]
    stdout_path: Path
    stderr_path: Path
    name: str = ""
    started_s: float = field(default_factory=time.monotonic)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def stdout(self) -> str:
        return _read(self.stdout_path)

    def stderr(self) -> str:
        return _read(self.stderr_path)

    def log_tail(self, n_lines: int = 20) -> str:
        """The last lines of its stderr (its log)."""
        return "\n".join(self.stderr().splitlines()[-n_lines:])

    def wait_for_output(self, pattern: str, timeout_s: float) -> re.Match[str] | None:
        """The first match of ``pattern`` in its stderr, waiting up to ``timeout_s``; None
        when it does not come (or the process exits first)."""
        rx = re.compile(pattern)
        wait_until(lambda: rx.search(self.stderr()) or not self.alive(), timeout_s, 0.02)
        return rx.search(self.stderr())

    def signal(self, sig: int) -> None:
        """Send ``sig`` to its process group (the process and anything it started)."""
        if self.alive():
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.popen.pid, sig)

    def wait(self, timeout_s: float = 10.0) -> int:
        return self.popen.wait(timeout=timeout_s)


def _read(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


P = TypeVar("P", bound=Process)


def spawn(
    argv: Sequence[str],
    *,
    stdout_path: Path,
    stderr_path: Path | None = None,
    env: Mapping[str, str] | None = None,
    cwd: Path | None = None,
    prefix: Sequence[str] = (),
    name: str = "",
    handle: type[P] = Process,  # type: ignore[assignment]
    **fields: Any,
) -> P:
    """Start ``argv`` as a child that dies with this process (see the module docstring).

    Parameters
    ----------
    argv : the program and its arguments.
    stdout_path, stderr_path : where its output goes; stderr joins stdout when None.
    env : added to :func:`child_env`.
    cwd : its working directory.
    prefix : run before ``argv`` (``ip netns exec NS``: it execs, so the pid is the program's).
    name : how the handle names it.
    handle, fields : the handle class (a :class:`Process` subclass) and its extra fields.

    Raises
    ------
    OSError : the program cannot be started.
    """
    full = [sys.executable, "-c", _DIE_WITH_PARENT, str(os.getpid()), *prefix, *argv]
    err_path = stdout_path if stderr_path is None else stderr_path
    with stdout_path.open("wb") as out:
        if stderr_path is None:
            popen = subprocess.Popen(full, stdin=subprocess.DEVNULL, stdout=out,
                                     stderr=subprocess.STDOUT, env=child_env(env), cwd=cwd,
                                     start_new_session=True)
        else:
            with stderr_path.open("wb") as err:
                popen = subprocess.Popen(full, stdin=subprocess.DEVNULL, stdout=out,
                                         stderr=err, env=child_env(env), cwd=cwd,
                                         start_new_session=True)
    return handle(list(argv), popen, stdout_path, err_path, name=name, **fields)


def stop_all(procs: Iterable[Process], *, grace_s: float = 5.0) -> None:
    """SIGTERM every process group, then SIGKILL any still alive after ``grace_s``."""
    group = list(procs)
    for p in group:
        p.signal(signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for p in group:
        try:
            p.popen.wait(timeout=max(0.01, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.signal(signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):  # unkillable (D state)
                p.popen.wait(timeout=5.0)


# ---------------------------------------------------------------------------------------
# Ports
# ---------------------------------------------------------------------------------------


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` that is free now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def free_door(host: str = "127.0.0.1") -> str:
    """A ``tcp/HOST:PORT`` door on a port that is free now."""
    return f"tcp/{host}:{free_port(host)}"


def host_port(door: str) -> tuple[str, int]:
    """The host and port of a ``tcp/HOST:PORT`` door.

    Raises
    ------
    LaunchError : not a ``tcp/HOST:PORT`` locator.
    """
    proto, _, addr = door.partition("/")
    host, _, port = addr.rpartition(":")
    if proto != "tcp" or not host or not port.isdigit():
        raise LaunchError(f"the door must be tcp/HOST:PORT, got {door!r}")
    return host.strip("[]"), int(port)


def door_is_free(door: str) -> bool:
    """True when the TCP port of a ``tcp/HOST:PORT`` door can be bound on HOST now.

    With ``SO_REUSEADDR``, as the hub's listener binds: the connections of a demo that just
    ended linger in TIME_WAIT for a minute and do not keep the next one from listening."""
    host, port = host_port(door)
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


# ---------------------------------------------------------------------------------------
# A stack of bridgenav services
# ---------------------------------------------------------------------------------------


@dataclass(kw_only=True)
class ServiceProcess(Process):
    """A started bridgenav service: also its robot id and its settings file."""

    robot_id: str
    config_path: Path

    @property
    def log_path(self) -> Path:
        """Its log: stdout and stderr together."""
        return self.stdout_path


class Stack:
    """Processes of one bridgenav stack, started from generated settings files.

    Parameters
    ----------
    workdir : directory for the settings files (``<name>.toml``) and logs (``<name>.log``).
    door : the hub's endpoint; every service connects to it.
    robot_id : the robot id of every process.
    env : extra environment variables of every process.
    log_level : the processes' log level.
    interrupted : set by a signal handler (SIGINT, SIGTERM): :meth:`wait_live` then raises
        KeyboardInterrupt at its next poll, even when the handler's own KeyboardInterrupt was
        lost (it was once, in a CI run: the demo ignored a Ctrl-C during its start).

    Every process is started by :func:`spawn` with one BLAS thread (many processes share
    few cores). :meth:`stop` (and leaving the ``with`` block) stops every process, the hub
    last (:func:`stop_all`).
    """

    def __init__(self, workdir: Path | str, *, door: str = DOOR, robot_id: str = "ara1",
                 env: Mapping[str, str] | None = None, log_level: str = "INFO",
                 interrupted: threading.Event | None = None) -> None:
        self.workdir = Path(workdir)
        self.interrupted = interrupted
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
        proc = spawn([*bridgenav_argv(), "run", service, "--config", str(cfg)],
                     stdout_path=self.workdir / f"{name}.log", name=name,
                     env={**ONE_THREAD_ENV, **self.extra_env}, handle=ServiceProcess,
                     robot_id=str(values["robot_id"]), config_path=cfg)
        self.procs[name] = proc
        return proc

    def observer(self) -> Observer:
        """The stack's :class:`~bridgenav.services.observer.Observer` (opened on first use,
        closed by :meth:`stop`)."""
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
        LaunchError
            A process exited first (with its log's tail), or the deadline passed (naming
            the processes still missing).
        KeyboardInterrupt
            :attr:`interrupted` was set.
        """
        wanted = list(names)
        obs = self.observer()

        def missing() -> list[str]:
            self.check_interrupted()
            dead = [p for p in self.dead() if p.name in wanted]
            if dead:
                p = dead[0]
                raise LaunchError(f"{p.name} exited with code {p.popen.returncode} before it "
                                  f"was ready; its log ({p.stdout_path}) ends:\n{p.log_tail()}")
            alive = obs.alive()
            return [n for n in wanted if keys.health(self._robot_of(n), n) not in alive]

        if wait_until(lambda: not missing(), timeout_s, 0.05):
            return
        raise LaunchError(f"not live after {timeout_s:g} s: {', '.join(missing())} "
                          f"(logs in {self.workdir})")

    def check_interrupted(self) -> None:
        """Raise KeyboardInterrupt when :attr:`interrupted` is set."""
        if self.interrupted is not None and self.interrupted.is_set():
            raise KeyboardInterrupt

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
        for group in ([p for n, p in self.procs.items() if n != "hub" and n not in final],
                      [p for n, p in self.procs.items() if n in final],
                      [p for n, p in self.procs.items() if n == "hub"]):
            stop_all(group, grace_s=grace_s)
        return {n: p.popen.returncode for n, p in self.procs.items()}
