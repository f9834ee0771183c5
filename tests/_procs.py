"""Process handles of the tests: a launched process that a test can wait on.

Every child is started by :func:`bridgenav.services.launcher.spawn` (its own session, clean
environment, output to files, gone when the test process dies); the handles here add what a
test needs: :meth:`LoggedProc.wait_for_log` fails the test, with the process's output, when
the expected line never comes.
"""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass
from typing import ClassVar, Literal

import pytest

from bridgenav.services.launcher import Process

Side = Literal["robot", "base"]


@dataclass
class LoggedProc(Process):
    """A launched process, its output in files (``conftest.py``'s ``launch``)."""

    default_log_timeout_s: ClassVar[float] = 15.0

    @property
    def label(self) -> str:
        """How a failure message names the process."""
        return repr(self.argv[:3])

    def wait_for_log(self, pattern: str, timeout_s: float | None = None) -> re.Match[str]:
        """Wait for ``pattern`` in stderr; fail with the output when it never comes."""
        timeout = self.default_log_timeout_s if timeout_s is None else timeout_s
        m = self.wait_for_output(pattern, timeout)
        if m is None:
            state = f"exited {self.popen.returncode}" if not self.alive() else "timed out"
            pytest.fail(f"{self.label} {state} waiting for {pattern!r}\n"
                        f"--- stderr ---\n{self.stderr()[-4000:]}")
        return m


@dataclass(kw_only=True)
class NsProc(LoggedProc):
    """A process running inside one network namespace (:class:`_netns.NetnsPair`)."""

    side: Side
    default_log_timeout_s: ClassVar[float] = 20.0

    @property
    def label(self) -> str:
        return f"{self.side}/{self.name}"


def common_env(**extra: str) -> dict[str, str]:
    """Settings every test service gets from its environment: plain logs, robot ``ara1``."""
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
