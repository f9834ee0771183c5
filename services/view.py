"""The live view: a bridge from Zenoh to a Foxglove WebSocket server (``bridgenav view``).

Foxglove cannot read Zenoh. This process subscribes to ``bridgenav/**`` (and the liveliness
tokens under it) through the door and serves the Foxglove-schema channels of
:mod:`bridgenav.msgs.foxglove` (the same as a recording's) on a ``foxglove-sdk`` WebSocket
server, ``ws://127.0.0.1:8765`` by default: open Foxglove, "Open connection", "Foxglove
WebSocket", that URL, and load ``deploy/foxglove/bridgenav-layout.json``.

Every channel of the robot is advertised at start, before its first message. Zenoh
delivers into a ring channel (the oldest samples are dropped when the view falls behind); a
receive thread queues them; one thread decodes, converts and logs. The server holds the
newest messages per client (the SDK drops the oldest for a slow client), so neither a slow
view nor a slow viewer ever slows the robot.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from typing import Any

import foxglove
import foxglove.channels
import foxglove.layouts as fl
import zenoh

from bridgenav.config import ViewSettings
from bridgenav.errors import InvalidInputError
from bridgenav.msgs import CodecError, decode
from bridgenav.msgs.foxglove import FoxgloveConverter, FoxgloveOut
from bridgenav.services import runner
from bridgenav.services.clock import Clock

__all__ = ["FoxgloveBridge", "layout", "run"]

#: Samples Zenoh keeps for the view when it falls behind (the oldest are dropped beyond).
_RING_CAPACITY = 256


class FoxgloveBridge:
    """The Foxglove side of the view: one typed channel per Foxglove topic, and the thread
    that turns received bridgenav messages into Foxglove messages on them.

    Parameters
    ----------
    context : the foxglove-sdk context the channels belong to (the server's).
    robot_id : the robot whose keys are shown.
    cloud_max_points : clouds are shown with at most this many points (None: all).
    clock : the stack's clock, which stamps each message's receipt (its log time).
    """

    def __init__(self, context: foxglove.Context, robot_id: str, *,
                 cloud_max_points: int | None = None, clock: Clock | None = None) -> None:
        self.clock = clock or Clock()
        self.converter = FoxgloveConverter(robot_id, cloud_max_points=cloud_max_points)
        self.channels: dict[str, Any] = {
            topic: getattr(foxglove.channels, f"{cls.__name__}Channel")(topic, context=context)
            for topic, cls in self.converter.channels().items()
        }
        self.logged = 0
        self.undecodable = 0
        self._queue: queue.SimpleQueue[tuple[str, Any, int] | None] = queue.SimpleQueue()
        self._closed = threading.Event()
        self._pump: threading.Thread | None = None
        self._thread = threading.Thread(target=self._loop, name="bridgenav-view", daemon=True)
        self._thread.start()

    def receive(self, subscriber: zenoh.Subscriber[Any]) -> None:
        """Start the thread that moves samples from ``subscriber`` (a ring channel: when the
        view falls behind, Zenoh drops the oldest, so a viewer never slows the robot) to the
        converter's queue; it ends when the subscriber is undeclared."""
        def pump() -> None:
            try:
                for sample in subscriber:
                    if sample.kind == zenoh.SampleKind.PUT and not self._closed.is_set():
                        self._queue.put((str(sample.key_expr), sample.payload,
                                         self.clock.now_ns()))
            except zenoh.ZError:  # the session closed under us: stopping
                return

        self._pump = threading.Thread(target=pump, name="bridgenav-view-rx", daemon=True)
        self._pump.start()

    def on_token(self, sample: zenoh.Sample) -> None:
        if not self._closed.is_set():
            self._queue.put((str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT,
                             self.clock.now_ns()))

    def _loop(self) -> None:
        while (item := self._queue.get()) is not None:
            key, payload, receipt_ns = item
            if isinstance(payload, bool):
                outs = self.converter.liveliness(key, payload, receipt_ns)
            else:
                try:
                    outs = self.converter.convert(key, decode(payload.to_bytes()))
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
        if self._pump is not None:
            self._pump.join(5.0)
        self._closed.set()
        self._queue.put(None)
        self._thread.join(10.0)


def layout(robot_id: str = "ara1") -> fl.Layout:
    """The Foxglove layout of one robot's channels (``deploy/foxglove/bridgenav-layout.json``
    is ``layout("ara1")``): a 3-D panel of the steel map, the structure (and a whole-bridge
    mission's bridge graph), the route, the path,
    the executed path, the cloud and the robot (following ``base_link``, fixed ``map``); a
    plot of executed and commanded v and omega; the event log."""
    t = FoxgloveConverter(robot_id).topic
    scene = fl.ThreeDeePanel(title="bridge", config=fl.ThreeDeeConfig(
        follow_tf="base_link", fixed_frame="map", follow_mode="follow-position",
        topics={
            t("steel_map"): fl.BaseRendererGridTopicSettings(
                visible=True, color_mode="colormap", color_field="state", color_map="turbo",
                min_value=0, max_value=2, explicit_alpha=0.5, draw_behind=True),
            t("structure"): fl.BaseRendererSceneUpdateTopicSettings(visible=True),
            t("bridge"): fl.BaseRendererSceneUpdateTopicSettings(visible=True),
            t("route"): fl.BaseRendererSceneUpdateTopicSettings(visible=True),
            t("view"): fl.BaseRendererSceneUpdateTopicSettings(visible=True),
            t("path"): fl.BaseRendererPosesTopicSettings(visible=True, type="line",
                                                         line_width=0.02),
            t("executed"): fl.BaseRendererPosesTopicSettings(
                visible=True, type="line", line_width=0.03, gradient=("#2e7d32", "#a5d6a7")),
            t("trajectory"): fl.BaseRendererPosesTopicSettings(visible=False, type="line"),
            t("pose"): fl.BaseRendererPoseTopicSettings(visible=True, type="arrow",
                                                        arrow_scale=(0.4, 0.08, 0.08)),
            t("cloud"): fl.BaseRendererPointCloudTopicSettings(
                visible=True, point_size=2, color_mode="colormap", color_field="z",
                color_map="turbo", decay_time=0),
        }))
    plot = fl.PlotPanel(title="v and omega", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value=f"{t('odometry')}.linear_velocity.x", label="v executed [m/s]"),
        fl.PlotSeries(value=f"{t('cmd_vel')}.linear_velocity.x", label="v commanded [m/s]",
                      line_style="dashed"),
        fl.PlotSeries(value=f"{t('odometry')}.angular_velocity.z",
                      label="omega executed [rad/s]"),
        fl.PlotSeries(value=f"{t('cmd_vel')}.angular_velocity.z",
                      label="omega commanded [rad/s]", line_style="dashed"),
    ], show_legend=True))
    events = fl.LogPanel(title="events", config=fl.LogConfig(topic_to_render=t("log")))
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=scene),
        fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(content=plot), fl.SplitItem(content=events)])),
    ]))


def run(settings: ViewSettings) -> None:
    """Serve the live view until SIGTERM/SIGINT."""
    context = foxglove.Context()
    try:
        server = foxglove.start_server(name=f"bridgenav {settings.robot_id}",
                                       host=settings.host, port=settings.port, context=context)
    except RuntimeError as err:  # the SDK's FoxgloveError: the port is taken, a bad host
        raise InvalidInputError(f"cannot serve Foxglove on {settings.host}:{settings.port}: "
                                f"{err}") from err
    bridge = FoxgloveBridge(context, settings.robot_id,
                            cloud_max_points=settings.foxglove_cloud_points or None,
                            clock=Clock(settings.clock))
    try:
        with runner.service(settings) as svc:
            samples = svc.session.declare_subscriber(
                settings.keys, zenoh.handlers.RingChannel(_RING_CAPACITY))
            bridge.receive(samples)
            subs = [samples, svc.session.liveliness().declare_subscriber(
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
