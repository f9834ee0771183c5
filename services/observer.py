"""Watching a bridgenav stack through its door: a Zenoh client that records what it publishes.

:class:`Observer` subscribes to the stack's topics under ``bridgenav/<robot>/``, decodes the
small messages as they arrive (a callback only decodes and appends), times the large ones
(clouds, velocity commands: their arrival is what latencies need), collects the error
events and tracks every liveliness token. The demo reads its report from one
(:mod:`bridgenav.services.report`), :class:`bridgenav.services.launcher.Stack` waits on its
tokens, and tests wait on it for conditions with deadlines (:meth:`Observer.wait_for`).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import zenoh

from bridgenav.config import ZenohSettings
from bridgenav.msgs import (
    CodecError,
    ControlProgressMsg,
    ErrorEventMsg,
    MissionGoalMsg,
    MissionStatusMsg,
    PathMsg,
    RobotPoseMsg,
    RouteMsg,
    SteelMapMsg,
    StructureMsg,
    TrajectoryMsg,
    decode,
    keys,
)
from bridgenav.services.runner import zenoh_config

__all__ = ["Observer", "Received"]


@dataclass(frozen=True, slots=True)
class Received:
    """One message seen by the :class:`Observer`: arrival time (monotonic s) and message."""

    t_s: float
    msg: Any


class Observer:
    """A Zenoh client of the door that records what the stack publishes.

    Small messages are decoded as they arrive (the callback only decodes and appends);
    of the steel map only the newest is kept (the report draws the final map); clouds and
    velocity commands are only timed (their arrival is what the latencies need).
    Liveliness tokens (of every robot id) are tracked from a history subscriber.
    """

    _DECODED: Mapping[str, type] = {
        "state/pose": RobotPoseMsg, "sim/truth_pose": RobotPoseMsg,
        "perception/structure": StructureMsg, "plan/route": RouteMsg,
        "plan/path": PathMsg, "control/trajectory": TrajectoryMsg,
        "control/progress": ControlProgressMsg, "mission/goal": MissionGoalMsg,
        "mission/status": MissionStatusMsg, "mission/bridge": StructureMsg,
        "map/steel": SteelMapMsg,
    }
    _NEWEST_ONLY: frozenset[str] = frozenset({"map/steel"})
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
                kept = self.messages[topic]
                if topic in self._NEWEST_ONLY:
                    kept.clear()
                kept.append(Received(t, msg))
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
