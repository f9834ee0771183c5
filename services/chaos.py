"""Chaos for the demo (``bridgenav demo --chaos N``): SIGKILL a random service during the
mission, then start it again about a second later, as systemd's ``Restart=on-failure`` with
``RestartSec=1`` would, N times.

Any process of the software stack may be chosen: the hub (every client reconnects), the
mission (it continues from its store in ``state_dir``), the localizer, perception, the
planners, the controller. Not the simulated robot: it is the physical robot as well as its
driver, and restarting it teleports the robot to a pose and restarts its odometry from zero
(measured: restarted at the last localised pose, the robot then left the true steel once
the localiser's map-odom correction no longer held). Kills begin once the mission executes a
plan and are spread over ``interval_s``; each is recorded (:class:`Kill`) for the report.
"""

from __future__ import annotations

import random
import signal
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

from bridgenav.msgs import MissionState

__all__ = ["Chaos", "Kill"]

_FINAL = {MissionState.DONE, MissionState.FAILED, MissionState.STOPPED}


@dataclass(frozen=True, slots=True)
class Kill:
    """One SIGKILL and its restart; times in seconds since the demo began.

    Attributes
    ----------
    service : the process killed.
    killed_s : when the SIGKILL was sent.
    pid : the killed process.
    restarted_s : when it was started again (None if the demo ended first).
    new_pid : the restarted process.
    mission_state : the mission's state when it was killed.
    """

    service: str
    killed_s: float
    pid: int
    restarted_s: float | None
    new_pid: int | None
    mission_state: str

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class Chaos:
    """Kills and restarts services of a running stack from a thread of its own.

    Parameters
    ----------
    stack : the demo's ``Stack`` (``procs``, ``start(name, **settings)``).
    observer : the stack's observer (mission status and poses).
    settings : per service, the settings it was started with.
    n : the number of kills.
    seed : the random choice of victims and times.
    targets : the services that may be killed.
    interval_s : (low, high) seconds between kills (and before the first, once executing).
    restart_delay_s : how long a killed service stays down.
    t0_s : the demo's start (``time.monotonic()``), for the recorded times.
    say : progress lines.
    """

    def __init__(self, stack: Any, observer: Any, settings: Mapping[str, Mapping[str, Any]],
                 *, n: int, seed: int, targets: tuple[str, ...],
                 interval_s: tuple[float, float] = (4.0, 9.0), restart_delay_s: float = 1.0,
                 t0_s: float, say: Callable[[str], None]) -> None:
        self.stack = stack
        self.obs = observer
        self.settings = settings
        self.n = n
        self.rng = random.Random(seed)
        self.targets = targets
        self.interval_s = interval_s
        self.restart_delay_s = restart_delay_s
        self.t0_s = t0_s
        self.say = say
        self.kills: list[Kill] = []
        self.down: set[str] = set()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="chaos", daemon=True)

    def start(self) -> Chaos:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(30.0)

    @property
    def finished(self) -> bool:
        return len(self.kills) >= self.n and not self.down

    def is_down(self, name: str) -> bool:
        """True while ``name`` is killed and not yet restarted (it is not a crash)."""
        with self._lock:
            return name in self.down

    def _state(self) -> MissionState | None:
        got = self.obs.last("mission/status")
        return None if got is None else got.msg.state

    def _run(self) -> None:
        self._kill_n_times()
        # The processes restarted here die with the thread that started them (the stack
        # sets PR_SET_PDEATHSIG, which follows the parent *thread*): it lives until stop().
        self._stop.wait()

    def _kill_n_times(self) -> None:
        # wait for the first executed plan: kills before it only delay the start
        while not self._stop.wait(0.2):
            if self._state() in (MissionState.EXECUTING, *_FINAL):
                break
        for _ in range(self.n):
            if self._stop.wait(self.rng.uniform(*self.interval_s)):
                return
            if self._state() in _FINAL:
                self.say("chaos: the mission ended before every kill")
                return
            self._kill_and_restart(self.rng.choice(self.targets))

    def _kill_and_restart(self, name: str) -> None:
        proc = self.stack.procs[name]
        state = self._state()
        with self._lock:
            self.down.add(name)
        killed = time.monotonic()
        proc.signal(signal.SIGKILL)
        proc.popen.wait(timeout=10)
        self.say(f"chaos: SIGKILL {name} (pid {proc.pid}) while {state and state.value}")
        self._stop.wait(self.restart_delay_s)
        new = self.stack.start(name, **dict(self.settings.get(name, {})))
        restarted = time.monotonic()
        with self._lock:
            self.down.discard(name)
            self.kills.append(Kill(name, round(killed - self.t0_s, 3), proc.pid,
                                   round(restarted - self.t0_s, 3), new.pid,
                                   state.value if state else "none"))
        self.say(f"chaos: {name} restarted (pid {new.pid})")
