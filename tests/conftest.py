"""Shared fixtures for the transport and integration tests.

Everything runs on loopback with explicit endpoints, multicast and gossip scouting off, and
a free port per test; sessions and processes are closed or killed in the fixtures' finally.
Waits are on events with deadlines, never fixed sleeps.

- ``free_port()``: a free TCP port on 127.0.0.1.
- ``zenoh_config(mode=..., connect=..., listen=...)``: a ``zenoh.Config`` built the way the
  runner builds one (``ZenohSettings`` -> ``runner.zenoh_config``).
- ``open_session(...)``: opens a session with that config; closed after the test.
- ``hub``: an in-process router session on a free port (``hub.endpoint``: the door).
- ``launch(argv, env=...)``: starts a process in its own process group, output to files,
  with ``wait_for_log(regex)``; terminated (then killed) after the test.
- ``bridgenav_cmd``: the argv prefix that runs the ``bridgenav`` command line.
- ``service_env(endpoint)``: environment variables that point a service at a door.
- ``tokens``: waits for liveliness tokens to appear or vanish.
- ``recorded_demo``: the demo mission, recorded, run once per session (``_demo_run``).
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from _demo_run import run_recorded_demo
from _procs import LoggedProc

from bridgenav.services import launcher


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Tests marked ``mission`` share one xdist group: ``make test`` runs on two workers, and
    two stacks driving in real time at once would starve each other's control loops on the
    two cores CI has, so they run one after another while the other worker takes the rest."""
    for item in items:
        if item.get_closest_marker("mission") is not None:
            item.add_marker(pytest.mark.xdist_group("mission"))


@pytest.fixture(scope="session")
def recorded_demo(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """One demo mission with a recording, for every test that judges it (``_demo_run``).
    Use it only from tests marked ``mission``: they share one xdist worker, so it runs once
    (a test on the other worker would run a second mission)."""
    run = run_recorded_demo(tmp_path_factory.mktemp("demo-record"))
    yield run
    run["path"].unlink(missing_ok=True)  # hundreds of MB (1 Hz clouds): not kept


@pytest.fixture
def free_port() -> Callable[[], int]:
    return launcher.free_port


@pytest.fixture
def wait_until() -> Callable[..., Any]:
    return launcher.wait_until


@pytest.fixture
def zenoh_config() -> Callable[..., Any]:
    from bridgenav.config import ZenohSettings
    from bridgenav.services.runner import zenoh_config as build

    def make(*, mode: str = "client", connect: Sequence[str] = (),
             listen: Sequence[str] = (), **kw: Any) -> Any:
        return build(ZenohSettings(mode=mode, connect=tuple(connect), listen=tuple(listen),
                                   **kw))

    return make


@pytest.fixture
def open_session(zenoh_config: Callable[..., Any]) -> Iterator[Callable[..., Any]]:
    import zenoh

    sessions: list[Any] = []

    def open_(**kw: Any) -> Any:
        s = zenoh.open(zenoh_config(**kw))
        sessions.append(s)
        return s

    try:
        yield open_
    finally:
        for s in reversed(sessions):
            s.close()


@dataclass
class Door:
    """An in-process hub: a router session listening on ``endpoint``."""

    endpoint: str
    session: Any


@pytest.fixture
def hub(open_session: Callable[..., Any], free_port: Callable[[], int]) -> Door:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    return Door(endpoint, open_session(mode="router", listen=[endpoint]))


@pytest.fixture
def launch(tmp_path: Path) -> Iterator[Callable[..., LoggedProc]]:
    """Start processes with :func:`bridgenav.services.launcher.spawn`; stopped after."""
    procs: list[LoggedProc] = []

    def start(argv: Sequence[str], *, env: dict[str, str] | None = None,
              name: str | None = None, cwd: Path | None = None) -> LoggedProc:
        tag = name or f"proc{len(procs)}"
        proc = launcher.spawn(argv, stdout_path=tmp_path / f"{tag}.stdout",
                              stderr_path=tmp_path / f"{tag}.stderr", env=env, cwd=cwd,
                              name=tag, handle=LoggedProc)
        procs.append(proc)
        return proc

    try:
        yield start
    finally:
        launcher.stop_all(procs)


@pytest.fixture
def bridgenav_cmd() -> list[str]:
    return launcher.bridgenav_argv()


@pytest.fixture
def service_env() -> Callable[..., dict[str, str]]:
    def env(endpoint: str, *, robot_id: str = "ara1", **extra: str) -> dict[str, str]:
        return {
            "BRIDGENAV_ROBOT_ID": robot_id,
            "BRIDGENAV_ZENOH__CONNECT": json.dumps([endpoint]),
            "BRIDGENAV_LOG_FORMAT": "plain",
            **extra,
        }

    return env


class Tokens:
    """Watches liveliness tokens through a session (a history subscriber, opened once)."""

    def __init__(self, session: Any, selector: str = "bridgenav/**") -> None:
        import zenoh

        self._alive: set[str] = set()
        self._cond = threading.Condition()
        self._put = zenoh.SampleKind.PUT

        def on_sample(sample: Any) -> None:
            with self._cond:
                key = str(sample.key_expr)
                if sample.kind == self._put:
                    self._alive.add(key)
                else:
                    self._alive.discard(key)
                self._cond.notify_all()

        self._sub = session.liveliness().declare_subscriber(selector, on_sample, history=True)

    def alive(self) -> set[str]:
        with self._cond:
            return set(self._alive)

    def wait_present(self, key: str, timeout_s: float = 10.0) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: key in self._alive, timeout_s)

    def wait_absent(self, key: str, timeout_s: float = 10.0) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: key not in self._alive, timeout_s)


@pytest.fixture
def tokens() -> Callable[..., Tokens]:
    return Tokens
