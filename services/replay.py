"""Replay: a recording's bridgenav messages back on Zenoh, with their original timing.

``bridgenav replay IN.mcap [--rate X] [--keys PATTERN ...]`` reads the lossless channels of a
recording (:mod:`bridgenav.services.recorder`; message encoding ``bridgenav``) in the order
they were received and republishes each message's own bytes on its key, with the QoS of its
kind, message ``i`` at ``start + (log_time_i - log_time_0) / rate``. So a recorded mission's
frames can be fed through a new perception or planner (``--keys`` picks which keys, e.g.
``bridgenav/ara1/sensor/cloud`` and ``bridgenav/ara1/mission/goal``). Liveliness and Foxglove
channels are not replayed. Headers are unchanged: a replayed structure carries its cloud's
original stamp, so consumers pair messages as they did live.

``--wait-for NAME`` waits for those processes' liveliness tokens first, so a freshly
started consumer misses nothing. A file cut short (a killed recorder) replays up to the cut.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import zenoh

from bridgenav.config import ReplaySettings
from bridgenav.errors import BridgenavError
from bridgenav.msgs import keys
from bridgenav.services import runner
from bridgenav.services.recorder import RAW_ENCODING, Recording, iter_recording, key_expr

__all__ = ["ReplayStats", "ReplayTimeoutError", "run"]


class ReplayTimeoutError(BridgenavError):
    """The processes to wait for did not come up in time."""


@dataclass(frozen=True, slots=True)
class ReplayStats:
    """What a replay published and how closely it kept the recorded timing.

    Attributes
    ----------
    published : messages republished, ``by_key`` per key.
    skipped : messages of the recording not selected by the key expressions.
    truncated : the recording was cut short (replayed up to the cut).
    duration_s : from the first publication to the last.
    max_late_s, mean_late_s : how late a publication was against its schedule.
    """

    published: int
    skipped: int
    truncated: bool
    duration_s: float
    max_late_s: float
    mean_late_s: float
    by_key: dict[str, int] = field(default_factory=dict)


def run(settings: ReplaySettings) -> ReplayStats | None:
    """Replay the recording once, then stop (also on SIGTERM/SIGINT); the statistics."""
    patterns = [key_expr(k) for k in settings.keys]
    with runner.service(settings) as svc:
        svc.ready()
        _wait_for(svc, settings)
        publishers: dict[str, zenoh.Publisher] = {}
        state = Recording()
        by_key: Counter[str] = Counter()
        skipped = 0
        late_max = late_sum = 0.0
        first_log: int | None = None
        start = first_pub = last_pub = 0.0
        for rec in iter_recording(settings.input, state):
            if svc.stopping:
                break
            ch, m = rec.channel, rec.message
            if ch.message_encoding != RAW_ENCODING:
                continue
            if not any(p.includes(zenoh.KeyExpr(ch.topic)) for p in patterns):
                skipped += 1
                continue
            pub = publishers.get(ch.topic)
            if pub is None:
                pub = publishers[ch.topic] = _publisher(svc, ch.topic, ch.metadata.get("kind"))
            if first_log is None:
                first_log, start = m.log_time, time.monotonic()
            due = start + (m.log_time - first_log) / 1e9 / settings.rate
            delay = due - time.monotonic()
            # wall seconds (the replay's pace), not the service clock's
            if delay > 0 and svc.wait_wall(delay):
                break
            pub.put(m.data)
            now = time.monotonic()
            late = max(now - due, 0.0)
            late_max, late_sum = max(late_max, late), late_sum + late
            first_pub = first_pub or now
            last_pub = now
            by_key[ch.topic] += 1
        n = sum(by_key.values())
        stats = ReplayStats(published=n, skipped=skipped, truncated=state.truncated,
                            duration_s=last_pub - first_pub, max_late_s=late_max,
                            mean_late_s=late_sum / max(n, 1), by_key=dict(by_key))
        svc.log.info("replayed %d messages on %d keys in %.1f s (x%g), %d skipped; late by "
                     "at most %.4f s, %.5f s on average%s", n, len(by_key), stats.duration_s,
                     settings.rate, skipped, late_max, stats.mean_late_s,
                     f"; the recording was cut short ({state.error})" if state.truncated else "")
    return stats


def _publisher(svc: runner.Service, key: str, kind: str | None) -> Any:
    q = runner.QOS.get(kind or "", runner.Qos())
    return svc.session.declare_publisher(key, congestion_control=q.congestion_control,
                                         priority=q.priority, express=q.express)


def _wait_for(svc: runner.Service, settings: ReplaySettings) -> None:
    if not settings.wait_for:
        return
    wanted = {keys.health(svc.robot_id, name) for name in settings.wait_for}
    deadline = time.monotonic() + settings.wait_timeout_s
    while not svc.stopping:
        alive = {str(r.ok.key_expr) for r in svc.session.liveliness().get(
            keys.health_all(svc.robot_id), timeout=2.0) if r.ok is not None}
        missing = wanted - alive
        if not missing:
            return
        if time.monotonic() > deadline:
            raise ReplayTimeoutError(f"not alive after {settings.wait_timeout_s:g} s: "
                                     f"{', '.join(sorted(missing))}")
        svc.wait(0.1)
