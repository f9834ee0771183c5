"""The demo mission run once per test session with a recording and an independent
subscriber: ``test_demo.py`` judges it as its full T mission, ``test_demo_record.py`` judges
its recording against what the subscriber received."""

from __future__ import annotations

import io
import threading
from collections import Counter
from pathlib import Path
from typing import Any

import zenoh

from bridgenav.config import ZenohSettings
from bridgenav.msgs import keys
from bridgenav.services.demo import DEFAULT_SEED, DEFAULT_SHAPE, run_demo
from bridgenav.services.launcher import free_door
from bridgenav.services.runner import zenoh_config

SHAPE, SEED = DEFAULT_SHAPE, DEFAULT_SEED


class IndependentCounter(threading.Thread):
    """Counts every sample on ``bridgenav/**`` per key, through its own session."""

    def __init__(self, door: str) -> None:
        super().__init__(name="independent-counter", daemon=True)
        self.door = door
        self.counts: Counter[str] = Counter()
        self.alive_when_subscribed: set[str] | None = None
        self.subscribed = threading.Event()
        self.done = threading.Event()
        self.error: BaseException | None = None
        self._lock = threading.Lock()

    def _on(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            with self._lock:
                self.counts[str(sample.key_expr)] += 1

    def run(self) -> None:
        try:  # blocks until the demo's hub listens (a client retries its endpoint)
            with zenoh.open(zenoh_config(ZenohSettings(connect=(self.door,)))) as session:
                sub = session.declare_subscriber("bridgenav/**", self._on)
                self.alive_when_subscribed = {
                    str(r.ok.key_expr) for r in session.liveliness().get(
                        keys.health_all(None), timeout=5.0) if r.ok is not None}
                self.subscribed.set()
                self.done.wait()
                sub.undeclare()
        except BaseException as err:
            self.error = err
            self.subscribed.set()

    def snapshot(self) -> Counter[str]:
        with self._lock:
            return Counter(self.counts)


def run_recorded_demo(tmp: Path) -> dict[str, Any]:
    """The demo (its default shape) with ``--record``, ``--json`` and ``--figure`` into
    ``tmp/out``, counted by an :class:`IndependentCounter` that connects before any service."""
    door = free_door()
    counter = IndependentCounter(door)
    counter.start()
    out = tmp / "out"
    progress = io.StringIO()
    report = run_demo(shape=SHAPE, seed=SEED, door=door, record_path=out / "demo.mcap",
                      json_path=out / "demo.json", figure_path=out / "demo.png",
                      timeout_s=150.0, workdir=tmp / "run", progress=progress)
    counter.done.set()
    counter.join(30)
    return {"report": report, "path": out / "demo.mcap", "out": out, "counter": counter,
            "progress": progress.getvalue()}


def assert_on_the_clock(result: dict[str, Any], log: str, wall_s: float, *, shape: str,
                        seed: int, more_than: float) -> None:
    """A done demo's times on a simulated clock: the report's lower bound is the
    structure's, the ratio the mission time over it, and the mission took ``more_than``
    times more simulated seconds than wall seconds from the processes being live to the end
    (every process was on that clock: a driver on a clock ahead of its controller's finds
    every command expired, and the robot would not have moved)."""
    import re

    import pytest

    from bridgenav.sim.mission import lower_bound_s
    from bridgenav.sim.structures import make_structure

    m = result["mission"]
    assert m["lower_bound_s"] == pytest.approx(
        lower_bound_s(make_structure(shape, seed=seed)), abs=1e-3)
    assert m["ratio"] == pytest.approx(m["time_s"] / m["lower_bound_s"], rel=1e-3)
    live = re.search(r"\[\s*([\d.]+) s\] all \d+ processes live", log)
    assert live is not None, log[:2000]
    assert m["time_s"] > more_than * (wall_s - float(live.group(1))), (m["time_s"], wall_s)
