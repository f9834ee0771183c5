"""bridgenav.services.launcher: the one way children are started and stopped."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from bridgenav.services.launcher import (
    LaunchError,
    Process,
    host_port,
    spawn,
    stop_all,
    wait_until,
)

_REPORT = "import os, sys; print(os.getsid(0), os.environ.get('BRIDGENAV_X'), " \
          "os.environ.get('PYTHONUNBUFFERED'), os.environ.get('EXTRA')); " \
          "print('to stderr', file=sys.stderr)"


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # a zombie not yet reaped by its (dead) parent's reaper still "exists"
    with open(f"/proc/{pid}/stat") as f:
        return f.read().split(")")[-1].split()[0] == "Z"


class TestSpawn:
    def test_own_session_clean_environment_output_in_files(
        self, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
    ) -> None:
        monkeypatch.setenv("BRIDGENAV_X", "leaks")
        p = spawn([sys.executable, "-c", _REPORT], stdout_path=tmp_path / "o",
                  stderr_path=tmp_path / "e", env={"EXTRA": "given"}, name="probe")
        assert p.wait(30) == 0
        sid, leaked, unbuffered, extra = p.stdout().split()
        assert int(sid) == p.pid  # its own session: a signal to the group reaches only it
        assert (leaked, unbuffered, extra) == ("None", "1", "given")
        assert p.stderr() == "to stderr\n" and p.argv[0] == sys.executable

    def test_stderr_joins_stdout_without_a_path_of_its_own(self, tmp_path: Path) -> None:
        p = spawn([sys.executable, "-c", _REPORT], stdout_path=tmp_path / "log")
        assert p.wait(30) == 0
        assert p.stderr_path == p.stdout_path and "to stderr" in p.log_tail()

    def test_a_child_dies_with_its_parent(self, tmp_path: Path) -> None:
        # the parent spawns a long sleep and is then SIGKILLed: PR_SET_PDEATHSIG ends the child
        parent = subprocess.Popen(
            [sys.executable, "-c",
             "import sys, time; from pathlib import Path\n"
             "from bridgenav.services.launcher import spawn\n"
             "p = spawn([sys.executable, '-c', 'import time; time.sleep(600)'],\n"
             "          stdout_path=Path(sys.argv[1]))\n"
             "print(p.pid, flush=True); time.sleep(600)\n", str(tmp_path / "child.log")],
            stdout=subprocess.PIPE, text=True)
        try:
            assert parent.stdout is not None
            child = int(parent.stdout.readline())
            parent.kill()
            parent.wait(30)
            assert wait_until(lambda: _gone(child), 30), f"child {child} outlived its parent"
        finally:
            parent.kill()
            parent.wait(30)
            if not _gone(child):
                os.kill(child, signal.SIGKILL)


class TestStopAll:
    def test_term_then_kill(self, tmp_path: Path) -> None:
        polite = spawn([sys.executable, "-c", "import time; time.sleep(600)"],
                       stdout_path=tmp_path / "a")
        stubborn = spawn([sys.executable, "-c",
                          "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
                          "print('ignoring', flush=True); time.sleep(600)"],
                         stdout_path=tmp_path / "b")
        assert wait_until(lambda: "ignoring" in stubborn.stdout(), 30)
        stop_all([polite, stubborn], grace_s=0.5)
        assert polite.popen.returncode == -signal.SIGTERM
        assert stubborn.popen.returncode == -signal.SIGKILL
        assert not polite.alive() and not stubborn.alive()

    def test_stopping_what_has_exited_is_harmless(self, tmp_path: Path) -> None:
        p: Process = spawn([sys.executable, "-c", "pass"], stdout_path=tmp_path / "c")
        p.wait(30)
        stop_all([p])
        assert p.popen.returncode == 0


class TestDoors:
    def test_host_port(self) -> None:
        assert host_port("tcp/127.0.0.1:7447") == ("127.0.0.1", 7447)
        assert host_port("tcp/[::1]:7447") == ("::1", 7447)

    @pytest.mark.parametrize("door", ["udp/127.0.0.1:7447", "tcp/127.0.0.1", "tcp/:80"])
    def test_not_a_tcp_door(self, door: str) -> None:
        with pytest.raises(LaunchError, match="tcp/HOST:PORT"):
            host_port(door)
