"""The service runner: what every bridgenav process shares.

A service is a small module with a ``run(settings)`` function over these helpers::

    def run(settings: PerceptionSettings) -> None:
        with runner.service(settings) as svc:
            clouds = svc.subscriber(keys.cloud(svc.robot_id), PointCloudMsg)   # RingChannel(1)
            out = svc.publisher(keys.structure(svc.robot_id), StructureMsg)    # QoS of the kind
            svc.ready()                                  # liveliness token + systemd READY=1
            for cloud in svc.messages(clouds, PointCloudMsg):      # ends on SIGTERM / SIGINT
                with svc.guard(clouds.key_expr, cloud):  # BridgenavError -> event, go on
                    out.put(StructureMsg(header=out.header("map"), **perceive(cloud)))

:func:`service` loads nothing itself: ``run_service`` (the ``bridgenav run`` command) builds
the settings from their sources and calls the registered function. Inside :func:`service`:

- the Zenoh session is opened in a ``with`` (from the JSON5 file, or from explicit
  endpoints with multicast scouting off and a ~1 s lease); opening is interruptible;
- SIGTERM and SIGINT set a stop flag, and a lifecycle thread then closes the session, which
  ends any blocking iteration over a subscriber (a second signal interrupts at once);
- :meth:`Service.ready` declares the liveliness token ``bridgenav/<robot>/health/<name>``
  and tells systemd ``READY=1``; the lifecycle thread pets ``WATCHDOG=1`` every half
  ``WATCHDOG_USEC`` (when a loop calls :meth:`Service.heartbeat`, only while it does);
- :meth:`Service.guard` and :meth:`Service.messages` catch any exception raised while one
  message is decoded or handled (a ``BridgenavError`` such as ``CodecError``, or a bug: a
  ``KeyError``, a ``RuntimeError`` from a library), log it and publish an
  :class:`ErrorEventMsg` (the exception's type, the input key, a short reason) on
  ``bridgenav/<robot>/events/<name>``, and the service goes on with the next message: no
  input can kill a service. Errors outside a message (the main loop's own code) propagate,
  the process exits 1 and systemd restarts it;
- :meth:`Service.thread` starts a worker thread; a worker that raises, or returns while the
  service is not stopping, stops the service and makes it exit 1 (:class:`WorkerDiedError`),
  so systemd restarts it, instead of leaving a process that is alive, holds its health
  token, and no longer listens.

Logs go to stderr; under systemd (``JOURNAL_STREAM`` set) as ``<priority>name: message``
lines without timestamps, which journald reads as levels.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import logging
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from types import FrameType
from typing import Any, Generic, NamedTuple, TypeVar

import zenoh

from bridgenav.config import ServiceSettings, ZenohSettings, load_settings
from bridgenav.errors import BridgenavError, InvalidInputError
from bridgenav.msgs import BaseMsg, ErrorEventMsg, FrameId, Header, decode, encode, keys
from bridgenav.services.clock import Clock

__all__ = [
    "CHANNEL_CAPACITY",
    "QOS",
    "Qos",
    "Service",
    "StopOnSignals",
    "Stopped",
    "TransportError",
    "TypedPublisher",
    "WorkerDiedError",
    "configure_logging",
    "run_function",
    "run_service",
    "sd_notify",
    "service",
    "zenoh_config",
]

log = logging.getLogger("bridgenav.services")

M = TypeVar("M", bound=BaseMsg)


class TransportError(BridgenavError):
    """The Zenoh session cannot be opened (endpoint unreachable, bad configuration)."""


class WorkerDiedError(BridgenavError):
    """A worker thread of the service raised or returned before the service stopped."""


class Stopped(Exception):
    """Raised out of :func:`service` when a stop signal arrived before the session opened."""


# ---------------------------------------------------------------------------------------
# Zenoh configuration
# ---------------------------------------------------------------------------------------


def zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    """The ``zenoh.Config`` of a process: its JSON5 file, or one built from endpoints.

    Raises
    ------
    InvalidInputError : the JSON5 file does not load.
    """
    if settings.config_file is not None:
        try:
            conf = zenoh.Config.from_file(str(settings.config_file))
        except zenoh.ZError as err:
            raise InvalidInputError(
                f"Zenoh config {str(settings.config_file)!r} does not load: {err}"
            ) from err
        _check_loaded(conf, settings.config_file)
        return conf
    conf = zenoh.Config()
    for path, value in settings.overrides().items():
        conf.insert_json5(path, json.dumps(value))
    return conf


def _check_loaded(conf: zenoh.Config, path: Path) -> None:
    try:
        lease = json.loads(conf.get_json("transport/link/tx/lease"))
        multicast = json.loads(conf.get_json("scouting/multicast/enabled"))
    except (zenoh.ZError, ValueError):  # pragma: no cover - keys exist in every 1.x config
        return
    if isinstance(lease, int) and lease > 2000:
        log.warning("%s: transport/link/tx/lease is %d ms; a frozen process stays 'alive' "
                    "that long (about 1000 ms is recommended)", path, lease)
    if multicast is not False:
        log.warning("%s: multicast scouting is not disabled; set "
                    "scouting/multicast/enabled: false and use explicit endpoints", path)


# ---------------------------------------------------------------------------------------
# Quality of service, per message kind (DESIGN.md, "Zenoh, as it behaves")
# ---------------------------------------------------------------------------------------


class Qos(NamedTuple):
    """Publisher QoS: congestion control, priority, express (no batching)."""

    congestion_control: zenoh.CongestionControl = zenoh.CongestionControl.BLOCK
    priority: zenoh.Priority = zenoh.Priority.DATA
    express: bool = False


#: QoS by message kind. Clouds BLOCK at DATA_LOW (DROP silently loses multi-MB messages on a
#: slow link); velocity commands REAL_TIME and express, dropped rather than queued when
#: stale; poses high and express; plans and status BLOCK (none may be lost).
QOS: Mapping[str, Qos] = {
    "point_cloud": Qos(zenoh.CongestionControl.BLOCK, zenoh.Priority.DATA_LOW, False),
    "velocity_command": Qos(zenoh.CongestionControl.DROP, zenoh.Priority.REAL_TIME, True),
    "robot_pose": Qos(zenoh.CongestionControl.DROP, zenoh.Priority.INTERACTIVE_HIGH, True),
    "structure": Qos(),
    "route": Qos(),
    "path": Qos(),
    "trajectory": Qos(),
    "mission_goal": Qos(zenoh.CongestionControl.BLOCK, zenoh.Priority.INTERACTIVE_LOW, True),
    "mission_status": Qos(),
    "control_progress": Qos(),
    "error_event": Qos(zenoh.CongestionControl.DROP, zenoh.Priority.DATA, False),
    "steel_map": Qos(zenoh.CongestionControl.BLOCK, zenoh.Priority.DATA_LOW, False),
    "localization_status": Qos(),
}

#: Subscriber ring-channel capacity by kind: 1 where only the latest matters (clouds, poses,
#: commands), 32 elsewhere. Ring channels never block Zenoh's receive thread (a full
#: FifoChannel would stall every key on the link, velocity commands included).
CHANNEL_CAPACITY: Mapping[str, int] = {
    "point_cloud": 1, "robot_pose": 1, "velocity_command": 1,
}
_DEFAULT_CAPACITY = 32
_JOIN_S = 3.0  # at most this long, in all, for the worker threads at a stop
_WAKE_S = 0.2  # the longest a service's wait sleeps without running signal handlers


def _kind_of(cls: type[BaseMsg]) -> str:
    return str(cls.model_fields["kind"].default)


# ---------------------------------------------------------------------------------------
# systemd notification, logging
# ---------------------------------------------------------------------------------------


def sd_notify(state: str, *, environ: Mapping[str, str] | None = None) -> bool:
    """Send one ``sd_notify`` datagram (``READY=1``, ``WATCHDOG=1``, ``STOPPING=1``…).

    Returns False, doing nothing, when ``NOTIFY_SOCKET`` is unset (not under systemd).
    An address starting with ``@`` is in the abstract namespace.
    """
    env = os.environ if environ is None else environ
    addr = env.get("NOTIFY_SOCKET")
    if not addr:
        return False
    if addr[0] == "@":
        addr = "\0" + addr[1:]
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as s:
        s.connect(addr)
        s.sendall(state.encode())
    return True


def watchdog_interval_s(environ: Mapping[str, str] | None = None) -> float | None:
    """Half of ``WATCHDOG_USEC`` in seconds when the watchdog is meant for this process."""
    env = os.environ if environ is None else environ
    usec = env.get("WATCHDOG_USEC")
    pid = env.get("WATCHDOG_PID")
    if not usec or (pid and pid.strip() != str(os.getpid())):
        return None
    try:
        return max(int(usec), 1) / 2e6
    except ValueError:
        return None


_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3,
             logging.CRITICAL: 2}


class JournalFormatter(logging.Formatter):
    """``<priority>logger: message``, one prefix per line, no timestamp (journald adds one)."""

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        prio = _PRIORITY.get(record.levelno, 6 if record.levelno < logging.WARNING else 3)
        return "\n".join(f"<{prio}>{line}" for line in text.splitlines() or [""])


def configure_logging(level: str = "INFO", fmt: str = "auto") -> None:
    """Log to stderr; journal format under systemd (``JOURNAL_STREAM``) or when asked."""
    journal = fmt == "journal" or (fmt == "auto" and "JOURNAL_STREAM" in os.environ)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(
        JournalFormatter("%(name)s: %(message)s")
        if journal
        else logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s")
    )
    logging.basicConfig(level=level, handlers=[handler], force=True)


# ---------------------------------------------------------------------------------------
# The service context
# ---------------------------------------------------------------------------------------


class TypedPublisher(Generic[M]):
    """A publisher of one message kind on one key, declared once with the kind's QoS.

    A *latched* publisher (``session`` given) also answers queries on its key with the last
    message it published, so a process that starts (or restarts) after it can fetch the
    current value (:meth:`Service.fetch`) instead of waiting for the next one.
    """

    def __init__(self, publisher: zenoh.Publisher, kind: type[M], *,
                 session: zenoh.Session | None = None, clock: Clock | None = None) -> None:
        self._pub = publisher
        self._clock = clock or Clock()
        self.kind = kind
        self.key = str(publisher.key_expr)
        self._seq = 0
        self._lock = threading.Lock()
        self._last: bytes | None = None
        self._queryable = (None if session is None
                           else session.declare_queryable(self.key, self._answer))

    def _answer(self, query: zenoh.Query) -> None:
        last = self._last  # runs on a Zenoh thread: reply with what is there, no waiting
        if last is not None:
            query.reply(self.key, last)

    def header(self, frame_id: FrameId, *, stamp_ns: int | None = None) -> Header:
        """A header with this publisher's next sequence number, stamped now by default."""
        with self._lock:
            seq, self._seq = self._seq, self._seq + 1
        return Header(stamp_ns=self._clock.now_ns() if stamp_ns is None else stamp_ns,
                      frame_id=frame_id, seq=seq)

    def put(self, msg: M) -> None:
        """Encode and publish ``msg``; it must be of this publisher's kind."""
        if type(msg) is not self.kind:
            raise TypeError(
                f"publisher of {self.kind.__name__} on {self.key!r} got {type(msg).__name__}"
            )
        data = encode(msg)
        if self._queryable is not None:
            self._last = data
        self._pub.put(data)


class Service:
    """The context :func:`service` gives a running process (see the module docstring)."""

    def __init__(self, settings: ServiceSettings, session: zenoh.Session,
                 stop: threading.Event, name: str) -> None:
        self.settings = settings
        self.session = session
        self.name = keys.validate_name(name, "service name")
        self.robot_id = settings.robot_id
        self.clock = Clock(settings.clock)
        self.log = logging.getLogger(f"bridgenav.{self.name}")
        self.stop_event = stop
        self.health_key = keys.health(self.robot_id, self.name)
        self.events_key = keys.events(self.robot_id, self.name)
        self._events = TypedPublisher(
            session.declare_publisher(self.events_key, **_qos_kwargs(QOS["error_event"])),
            ErrorEventMsg, clock=self.clock,
        )
        self._token: zenoh.LivelinessToken | None = None
        self._ready = threading.Event()
        self._heartbeat: float | None = None
        self._closed = False
        self._close_lock = threading.Lock()
        self.errors_reported = 0
        self.worker_failure: str | None = None
        self.threads: list[threading.Thread] = []

    # -- declarations ------------------------------------------------------------------
    def publisher(self, key: str, kind: type[M], *, qos: Qos | None = None,
                  latch: bool = False) -> TypedPublisher[M]:
        """Declare a publisher of ``kind`` on ``key`` with the kind's QoS (or ``qos``);
        ``latch`` also serves the last message to queries on ``key``."""
        q = qos or QOS[_kind_of(kind)]
        return TypedPublisher(self.session.declare_publisher(key, **_qos_kwargs(q)), kind,
                              session=self.session if latch else None, clock=self.clock)

    def fetch(self, key: str, kind: type[M], *, timeout_s: float = 2.0) -> M | None:
        """The last message a latched publisher published on ``key``, or None (no latched
        publisher, nothing published yet, or no answer within ``timeout_s``). A reply that
        does not decode is reported and skipped."""
        newest: M | None = None
        for reply in self.session.get(key, timeout=timeout_s):
            if reply.ok is None:
                continue
            try:
                msg = decode(reply.ok.payload.to_bytes(), kind)
            except Exception as err:
                self.report(err, input_key=str(reply.ok.key_expr))
                continue
            if newest is None or msg.header.stamp_ns > newest.header.stamp_ns:
                newest = msg
        return newest

    def subscriber(self, key: str, kind: type[BaseMsg] | None = None, *,
                   capacity: int | None = None) -> zenoh.Subscriber[Any]:
        """Declare a subscriber on a ring channel sized for ``kind`` (or ``capacity``)."""
        if capacity is None:
            capacity = CHANNEL_CAPACITY.get(_kind_of(kind), _DEFAULT_CAPACITY) if kind else 32
        return self.session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))

    def ready(self) -> None:
        """Declare the liveliness token and tell systemd ``READY=1`` (idempotent)."""
        if self._ready.is_set():
            return
        self._token = self.session.liveliness().declare_token(self.health_key)
        self._ready.set()
        sd_notify("READY=1\nSTATUS=serving")
        self.log.info("ready: %s", self.health_key)

    # -- the loop ----------------------------------------------------------------------
    @property
    def stopping(self) -> bool:
        return self.stop_event.is_set()

    def request_stop(self) -> None:
        """Ask the service to stop, as SIGTERM does."""
        self.stop_event.set()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Sleep until stopped or ``timeout_s`` (on :attr:`clock`); True when stopping."""
        return self.wait_wall(None if timeout_s is None else self.clock.wall_s(timeout_s))

    def wait_wall(self, wall_s: float | None) -> bool:
        """Sleep until stopped or ``wall_s`` wall seconds (None: until stopped), waking every
        :data:`_WAKE_S`: a signal that the kernel delivers to another thread (a Zenoh thread,
        say) runs its Python handler only once the main thread runs again, and a main thread
        blocked on the event for good never would (seen: a hub left running after its
        parent's death signal)."""
        deadline = None if wall_s is None else time.monotonic() + wall_s
        while True:
            left = _WAKE_S if deadline is None else min(_WAKE_S, deadline - time.monotonic())
            if self.stop_event.wait(max(left, 0.0)):
                return True
            if deadline is not None and time.monotonic() >= deadline:
                return False

    def heartbeat(self) -> None:
        """Tell the runner this loop is alive; from then on the watchdog depends on it."""
        self._heartbeat = time.monotonic()

    def every(self, period_s: float) -> Iterator[int]:
        """Yield tick numbers every ``period_s`` of :attr:`clock` (no drift) until stopped;
        beats each tick."""
        if period_s <= 0:
            raise InvalidInputError(f"period_s must be > 0, got {period_s!r}")
        period_s = self.clock.wall_s(period_s)
        start = time.monotonic()
        tick = 0
        while not self.stopping:
            self.heartbeat()
            yield tick
            tick += 1
            delay = start + tick * period_s - time.monotonic()
            if delay < 0:  # overran: skip the missed ticks rather than bursting
                tick += int(-delay // period_s) + 1
                delay = start + tick * period_s - time.monotonic()
            if self.wait_wall(max(delay, 0.0)):
                return

    def messages(self, subscriber: zenoh.Subscriber[Any], kind: type[M]) -> Iterator[M]:
        """Decoded messages of ``kind`` from ``subscriber`` until the service stops.

        Bytes that do not decode are reported (event + log) and skipped.
        """
        try:
            for sample in subscriber:
                if self.stopping:
                    return
                if sample.kind != zenoh.SampleKind.PUT:
                    continue
                key = str(sample.key_expr)
                try:
                    msg = decode(sample.payload.to_bytes(), kind)
                except Exception as err:  # CodecError; anything else is a codec bug, reported
                    self.report(err, input_key=key)
                    continue
                yield msg
        except zenoh.ZError:
            if not self.stopping:
                raise

    def serve(self, subscriber: zenoh.Subscriber[Any], kind: type[M],
              handler: Callable[[M], None]) -> None:
        """Call ``handler`` on every message of ``kind``, each under :meth:`guard`."""
        key = str(subscriber.key_expr)
        for msg in self.messages(subscriber, kind):
            with self.guard(key, msg):
                handler(msg)

    @contextlib.contextmanager
    def guard(self, input_key: Any, msg: BaseMsg | None = None) -> Iterator[None]:
        """Catch any exception raised while handling one input: report it, go on.

        A ``zenoh.ZError`` while the service is stopping (the session is closing) is not a
        bad input and propagates.
        """
        try:
            yield
        except Exception as err:
            if isinstance(err, zenoh.ZError) and self.stopping:
                raise
            self.report(err, input_key=str(input_key),
                        input_seq=None if msg is None else msg.header.seq)

    def thread(self, target: Callable[[], None], name: str) -> threading.Thread:
        """Start ``target`` in a daemon thread whose death stops the service with exit 1.

        ``target`` is expected to run until :attr:`stopping`; if it raises, or returns
        before, :func:`service` raises :class:`WorkerDiedError` once the main loop has
        stopped.
        """
        def body() -> None:
            try:
                target()
            except BaseException as err:
                if self.stopping:  # the session (or a pipe) closed under it: a normal stop
                    self.log.debug("worker thread %r ended while stopping: %r", name, err)
                    return
                self.log.exception("worker thread %r died", name)
                self._worker_died(f"worker thread {name!r} died: {type(err).__name__}: {err}")
                return
            if not self.stopping:
                self._worker_died(f"worker thread {name!r} returned while the service runs")

        t = threading.Thread(target=body, name=name, daemon=True)
        t.start()
        self.threads.append(t)
        return t

    def _worker_died(self, why: str) -> None:
        if self.worker_failure is None:
            self.worker_failure = why[:2000]
        self.log.error("%s: stopping the service", why)
        self.request_stop()

    def report(self, err: BaseException, *, input_key: str, input_seq: int | None = None) -> None:
        """Log ``err`` and publish it as an :class:`ErrorEventMsg` on this service's events key.

        A ``BridgenavError`` is an expected refusal, logged as a warning; any other exception
        is a bug, logged with its traceback. The event carries the type, the key and the
        first line of the message (at most 2000 characters).
        """
        self.errors_reported += 1
        error_type = type(err).__name__
        if isinstance(err, BridgenavError):
            self.log.warning("%s on %s: %s", error_type, input_key, err)
        else:
            self.log.error("unexpected %s on %s: %s", error_type, input_key, err,
                           exc_info=err)
        if self._closed:
            return
        try:
            self._events.put(ErrorEventMsg(
                header=self._events.header("map"), service=self.name,
                input_key=input_key[:500], error_type=_type_name(error_type),
                message=(str(err).strip().splitlines() or [error_type])[0][:2000],
                input_seq=input_seq,
            ))
        except zenoh.ZError as zerr:  # the session is closing
            self.log.debug("could not publish the error event: %s", zerr)

    # -- lifecycle (runner side) -------------------------------------------------------
    def _watchdog_ok(self, watchdog_s: float) -> bool:
        beat = self._heartbeat
        return beat is None or time.monotonic() - beat < 2 * watchdog_s

    def _close(self) -> None:
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        if self._token is not None:
            with contextlib.suppress(zenoh.ZError):
                self._token.undeclare()
        with contextlib.suppress(zenoh.ZError):
            self.session.close()


def _type_name(name: str) -> str:
    """An exception class name as an ``ErrorEventMsg.error_type`` (a ``Name``)."""
    clean = "".join(c if c.isalnum() or c in "_.-" else "_" for c in name)[:64]
    return clean if clean[:1].isalpha() else f"E{clean}"[:64]


def _qos_kwargs(q: Qos) -> dict[str, Any]:
    return {"congestion_control": q.congestion_control, "priority": q.priority,
            "express": q.express}


def _lifecycle(svc: Service, watchdog_s: float | None) -> None:
    """Pet the watchdog while healthy; once stopping, close the session."""
    warned = False
    while not svc.stop_event.wait(watchdog_s):
        if watchdog_s is None:  # pragma: no cover - wait(None) only returns when set
            continue
        if svc._watchdog_ok(watchdog_s):
            sd_notify("WATCHDOG=1")
            warned = False
        elif not warned:
            svc.log.error("no heartbeat for %.1f s: not petting the systemd watchdog",
                          2 * watchdog_s)
            warned = True
    svc.log.info("stopping")
    sd_notify("STOPPING=1")
    svc._close()


class StopOnSignals:
    """While entered in the main thread, SIGTERM and SIGINT set ``stop`` (each logged); with
    ``again_raises``, a signal after the stop raises KeyboardInterrupt. Entered elsewhere it
    does nothing (Python handles signals in the main thread only). Enter it once.

    The handler only writes the signal's number to a socket; a watcher thread logs it and
    sets ``stop``. Setting the event in the handler can deadlock: the handler runs in the
    main thread, which may be inside ``stop.wait()`` holding the event's lock, and that lock
    is not reentrant (seen: a mission that logged its SIGTERM, then hung until the SIGKILL
    five seconds later).

    Parameters
    ----------
    stop : the event to set.
    again_raises : raise KeyboardInterrupt on a signal once ``stop`` is set (a second Ctrl-C
        breaks out of a stop that hangs); False: repeated signals only set it.
    """

    def __init__(self, stop: threading.Event, *, again_raises: bool = True) -> None:
        self.stop = stop
        self.again_raises = again_raises
        self.previous: dict[int, Any] = {}
        self._signalled = False
        self._watcher: threading.Thread | None = None
        self._rx: socket.socket | None = None
        self._tx: socket.socket | None = None

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.again_raises and (self._signalled or self.stop.is_set()):
            raise KeyboardInterrupt
        self._signalled = True
        assert self._tx is not None
        with contextlib.suppress(BlockingIOError):  # a full buffer: the watcher is behind
            self._tx.send(bytes([signum]))

    def _watch(self, rx: socket.socket) -> None:
        while data := rx.recv(1):  # b"": the sending end was closed
            log.info("received %s", signal.Signals(data[0]).name)
            self.stop.set()

    def __enter__(self) -> StopOnSignals:
        if threading.current_thread() is threading.main_thread():
            self._rx, self._tx = socket.socketpair()
            self._tx.setblocking(False)
            self._watcher = threading.Thread(target=self._watch, args=(self._rx,),
                                             name="bridgenav-signals", daemon=True)
            self._watcher.start()
            for sig in (signal.SIGTERM, signal.SIGINT):
                self.previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            for sig, handler in self.previous.items():
                signal.signal(sig, handler)
        finally:
            if self._watcher is not None and self._tx is not None and self._rx is not None:
                self._tx.close()  # after the handlers: nothing writes to it any more
                self._watcher.join(5.0)
                self._rx.close()


def _open(conf: zenoh.Config, stop: threading.Event) -> zenoh.Session | None:
    """Open a session in a helper thread so a stop signal can interrupt the wait."""
    result: dict[str, Any] = {}
    done = threading.Event()

    def target() -> None:
        try:
            result["session"] = zenoh.open(conf)
        except BaseException as err:
            result["error"] = err
        done.set()

    threading.Thread(target=target, name="bridgenav-open", daemon=True).start()
    while not done.wait(0.05):
        if stop.is_set():
            return None
    if "error" in result:
        raise TransportError(f"cannot open the Zenoh session: {result['error']}") from (
            result["error"]
        )
    return result["session"]


@contextlib.contextmanager
def service(settings: ServiceSettings, *, name: str | None = None,
            stop: threading.Event | None = None) -> Iterator[Service]:
    """Run one service: session, signals, liveliness, watchdog, clean close.

    Parameters
    ----------
    settings : the process's settings (see :mod:`bridgenav.config`).
    name : the name in health/events keys; default ``settings.name``.
    stop : an event that stops the service when set (tests); one is made otherwise.

    Raises
    ------
    Stopped : a stop signal arrived while the session was opening.
    TransportError : the session cannot be opened.
    WorkerDiedError : a thread started with :meth:`Service.thread` died.
    """
    stop = stop or threading.Event()
    name = name or settings.name
    with StopOnSignals(stop):
        z = settings.zenoh
        log.info("%s: opening the Zenoh session (%s)", name,
                 f"config {z.config_file}" if z.config_file else
                 f"{z.mode}, connect {list(z.connect)}, listen {list(z.listen)}")
        session = _open(zenoh_config(z), stop)
        if session is None:
            raise Stopped(f"{name} stopped before its Zenoh session opened")
        with session:
            svc = Service(settings, session, stop, name)
            watchdog_s = watchdog_interval_s()
            life = threading.Thread(target=_lifecycle, args=(svc, watchdog_s),
                                    name="bridgenav-lifecycle", daemon=True)
            life.start()
            try:
                yield svc
            except zenoh.ZError:
                if not stop.is_set():  # a closed session while stopping is expected
                    raise
            finally:
                stop.set()
                life.join(5.0)
                svc._close()
        # The closed session ends the workers' subscriber loops; wait for them, so that the
        # interpreter does not finalise under a thread still inside numpy or Zenoh (a
        # sim_robot, whose camera thread may have been mid-frame, exited with SIGSEGV after
        # logging its clean stop).
        deadline = time.monotonic() + _JOIN_S
        for t in svc.threads:
            t.join(max(0.0, deadline - time.monotonic()))
        if svc.worker_failure is not None:
            raise WorkerDiedError(svc.worker_failure)
        log.info("%s stopped", name)


# ---------------------------------------------------------------------------------------
# Running a registered service (``bridgenav run``)
# ---------------------------------------------------------------------------------------


def _resolve(target: str) -> Any:
    module, _, attr = target.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as err:
        raise InvalidInputError(f"cannot load {target!r}: {err}") from err


def run_service(name: str, config_file: Path | str | None = None, **overrides: Any) -> int:
    """Load the settings of registered service ``name`` and run it; the process exit code.

    Raises
    ------
    InvalidInputError : an unknown name, a settings file that does not exist or invalid
        settings.
    """
    from bridgenav.services import SERVICES

    entry = SERVICES.get(name)
    if entry is None:
        raise InvalidInputError(f"unknown service {name!r}; known: {sorted(SERVICES)}")
    settings_cls = _resolve(entry.settings)
    run = _resolve(entry.target)
    return run_function(run, load_settings(settings_cls, config_file, **overrides))


def run_function(run: Callable[[Any], None], settings: ServiceSettings) -> int:
    """Configure logging, call ``run(settings)`` and map the outcome to an exit code.

    0: stopped cleanly (a signal); 1: an error, logged (systemd's ``Restart=on-failure``
    restarts the process); 130: interrupted by a second signal.
    """
    configure_logging(settings.log_level, settings.log_format)
    # Zenoh's own warnings and errors (RUST_LOG chooses another level): a router stuck
    # pushing to a congested link says so only there. Zenoh writes them to stdout, coloured
    # unless NO_COLOR is set: in a log file or the journal the colour codes are noise.
    if not sys.stdout.isatty():
        os.environ.setdefault("NO_COLOR", "1")
    zenoh.init_log_from_env_or("warn")
    name = settings.name
    try:
        run(settings)
    except Stopped as err:
        log.info("%s", err)
    except KeyboardInterrupt:
        log.warning("%s interrupted", name)
        return 130
    except BridgenavError as err:
        log.error("%s failed: %s: %s", name, type(err).__name__, err)
        return 1
    except Exception:
        log.exception("%s crashed", name)
        return 1
    return 0
