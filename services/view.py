"""The live view: a bridge from Zenoh to a Foxglove WebSocket server (``bridgenav view``).

Foxglove cannot read Zenoh. This process subscribes to ``bridgenav/**`` (and the liveliness
tokens under it) through the door and serves the Foxglove-schema channels of
:mod:`bridgenav.msgs.foxglove` (the same as a recording's) on a ``foxglove-sdk`` WebSocket
server, ``ws://127.0.0.1:8765`` by default: open Foxglove, "Open connection", "Foxglove
WebSocket", that URL, and load ``deploy/foxglove/bridgenav-layout.json``.

Every channel of the robot is advertised at start, before its first message. The Zenoh
callbacks only queue; one thread decodes, converts and logs. The server holds the newest
messages per client (the SDK drops the oldest for a slow client), so a viewer never slows
the robot.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from typing import Any

import foxglove
import foxglove.channels
import zenoh

from bridgenav.config import ViewSettings
from bridgenav.errors import InvalidInputError
from bridgenav.msgs import CodecError, decode
from bridgenav.msgs.foxglove import FoxgloveConverter, FoxgloveOut
from bridgenav.services import runner

__all__ = ["FoxgloveBridge", "run"]


class FoxgloveBridge:
    """The Foxglove side of the view: one typed channel per Foxglove topic, and the thread
    that turns received bridgenav messages into Foxglove messages on them.

    Parameters
    ----------
    context : the foxglove-sdk context the channels belong to (the server's).
    robot_id : the robot whose keys are shown.
    """

    def __init__(self, context: foxglove.Context, robot_id: str) -> None:
        self.converter = FoxgloveConverter(robot_id)
        self.channels: dict[str, Any] = {
            topic: getattr(foxglove.channels, f"{cls.__name__}Channel")(topic, context=context)
            for topic, cls in self.converter.channels().items()
        }
        self.logged = 0
        self.undecodable = 0
        self._queue: queue.SimpleQueue[tuple[str, Any, int] | None] = queue.SimpleQueue()
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="bridgenav-view", daemon=True)
        self._thread.start()

    def on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT and not self._closed.is_set():
            self._queue.put((str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))

    def on_token(self, sample: zenoh.Sample) -> None:
        if not self._closed.is_set():
            self._queue.put((str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT,
                             time.time_ns()))

    def _loop(self) -> None:
        while (item := self._queue.get()) is not None:
            key, payload, receipt_ns = item
            if isinstance(payload, bool):
                outs = self.converter.liveliness(key, payload, receipt_ns)
            else:
                try:
                    outs = self.converter.convert(key, decode(payload))
                except CodecError:
                    self.undecodable += 1
                    continue
            self._log(outs, receipt_ns)

    def _log(self, outs: list[FoxgloveOut], receipt_ns: int) -> None:
        for out in outs:
            self.channels[out.topic].log(out.message, log_time=receipt_ns)
            self.logged += 1

    def close(self) -> None:
        """Stop taking samples and let the thread finish what is queued."""
        self._closed.set()
        self._queue.put(None)
        self._thread.join(10.0)


def run(settings: ViewSettings) -> None:
    """Serve the live view until SIGTERM/SIGINT."""
    context = foxglove.Context()
    try:
        server = foxglove.start_server(name=f"bridgenav {settings.robot_id}",
                                       host=settings.host, port=settings.port, context=context)
    except RuntimeError as err:  # the SDK's FoxgloveError: the port is taken, a bad host
        raise InvalidInputError(f"cannot serve Foxglove on {settings.host}:{settings.port}: "
                                f"{err}") from err
    bridge = FoxgloveBridge(context, settings.robot_id)
    try:
        with runner.service(settings) as svc:
            subs = [svc.session.declare_subscriber(settings.keys, bridge.on_sample),
                    svc.session.liveliness().declare_subscriber(
                        settings.keys, bridge.on_token, history=True)]
            svc.ready()
            svc.log.info("Foxglove WebSocket server on ws://%s:%d (%d channels)", settings.host,
                         server.port, len(bridge.channels))
            svc.wait()
            for sub in subs:
                with contextlib.suppress(zenoh.ZError):
                    sub.undeclare()
    finally:
        bridge.close()
        server.stop()
        runner.log.info("view stopped after %d Foxglove messages (%d undecodable inputs)",
                        bridge.logged, bridge.undecodable)
