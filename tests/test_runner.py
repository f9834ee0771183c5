"""The service runner, the hub (the door) and the ``run`` / ``status`` commands.

Unit tests cover settings, Zenoh configs, sd_notify and logging; the integration tests use
real Zenoh sessions on loopback and real subprocesses (signals, systemd notification,
liveliness, typed error events).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import socket
import sys
import textwrap
import threading
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
import zenoh
from typer.testing import CliRunner

from bridgenav.cli import app
from bridgenav.config import (
    DOOR,
    HubSettings,
    MotionControllerSettings,
    ServiceSettings,
    ZenohSettings,
    load_settings,
)
from bridgenav.errors import InvalidInputError, NoPathError
from bridgenav.msgs import (
    ErrorEventMsg,
    Header,
    PointCloudMsg,
    Pose2DMsg,
    RigidTransformMsg,
    RobotPoseMsg,
    decode,
    encode,
    keys,
)
from bridgenav.services import SERVICES, runner
from bridgenav.services import hub as hub_module
from bridgenav.services.hub import live_services
from bridgenav.transform import Transform

# A service module in miniature, run as a real process: clouds in, a pose out (x = number of
# points). An empty cloud raises InvalidInputError (a typed error) and a cloud of 13 points a
# RuntimeError (a bug): both are reported as events and the service goes on. A cloud of 17
# points makes its worker thread die: the process must then exit 1.
ECHO_SERVICE = textwrap.dedent("""
    import sys
    import threading
    from bridgenav.config import ServiceSettings, load_settings
    from bridgenav.errors import InvalidInputError
    from bridgenav.msgs import PointCloudMsg, RobotPoseMsg, keys
    from bridgenav.services import runner

    def run(settings):
        with runner.service(settings) as svc:
            clouds = svc.subscriber(keys.cloud(svc.robot_id), PointCloudMsg, capacity=16)
            out = svc.publisher(keys.pose(svc.robot_id), RobotPoseMsg)
            poison = threading.Event()

            def worker():
                while not svc.wait(0.02):
                    if poison.is_set():
                        raise RuntimeError("worker bug")

            svc.thread(worker, "echo-worker")
            svc.ready()

            def handle(cloud):
                n = len(cloud.points)
                if n == 0:
                    raise InvalidInputError("empty cloud")
                if n == 13:
                    raise RuntimeError("unexpected bug")
                if n == 17:
                    poison.set()
                out.put(RobotPoseMsg(header=out.header("map"), x_m=float(n), y_m=0.0,
                                     yaw_rad=0.0))

            svc.serve(clouds, PointCloudMsg, handle)

    sys.exit(runner.run_function(run, load_settings(ServiceSettings, instance="echo")))
""")


def _cloud(n: int, seq: int = 0) -> PointCloudMsg:
    pts = np.random.default_rng(seq).random((n, 3), dtype=np.float32)
    return PointCloudMsg(
        header=Header(stamp_ns=time.time_ns(), frame_id="camera", seq=seq),
        points=pts,
        robot_pose=Pose2DMsg(x_m=0.0, y_m=0.0, yaw_rad=0.0),
        camera_extrinsic=RigidTransformMsg.from_transform(Transform.identity()),
    )


# ---------------------------------------------------------------------------------------
# Settings
# ---------------------------------------------------------------------------------------


class TestSettings:
    def test_defaults(self) -> None:
        s = load_settings(ServiceSettings)
        assert s.robot_id == "ara1"
        assert s.name == "service"
        assert s.zenoh.mode == "client" and s.zenoh.connect == (DOOR,)
        assert s.zenoh.lease_ms == 1000 and not s.zenoh.multicast_scouting

    def test_hub_defaults_listen_on_the_door(self) -> None:
        s = load_settings(HubSettings)
        assert s.name == "hub"
        assert (s.zenoh.mode, s.zenoh.listen, s.zenoh.connect) == ("router", (DOOR,), ())

    def test_priority_kwargs_over_env_over_toml_over_defaults(
        self, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
    ) -> None:
        toml = tmp_path / "motion.toml"
        toml.write_text(
            'robot_id = "from-toml"\nlog_level = "DEBUG"\ncontrol_rate_hz = 20.0\n'
            "[zenoh]\nlease_ms = 3000\nconnect = [\"tcp/127.0.0.1:9\"]\n"
            "[robot]\nmax_speed_mps = 0.1\n"
        )
        monkeypatch.setenv("BRIDGENAV_ROBOT_ID", "from-env")
        monkeypatch.setenv("BRIDGENAV_ZENOH__LEASE_MS", "1500")
        monkeypatch.setenv("BRIDGENAV_ROBOT__MAX_SPEED_MPS", "0.15")
        s = load_settings(MotionControllerSettings, toml, control_rate_hz=25.0)
        assert s.control_rate_hz == 25.0  # kwargs beat TOML
        assert s.robot_id == "from-env"  # env beats TOML
        assert s.zenoh.lease_ms == 1500  # nested env (``__``) beats nested TOML
        assert s.robot.max_speed_mps == 0.15
        assert s.zenoh.connect == ("tcp/127.0.0.1:9",)  # TOML beats defaults
        assert s.log_level == "DEBUG"
        assert s.robot.max_yaw_rate_radps == 0.6  # defaults fill the rest

    def test_missing_toml_is_an_error(self, tmp_path: Path) -> None:
        with pytest.raises(InvalidInputError, match="does not exist"):
            load_settings(ServiceSettings, tmp_path / "nope.toml")

    def test_unknown_toml_key_is_an_error(self, tmp_path: Path) -> None:
        toml = tmp_path / "bad.toml"
        toml.write_text("robot_idd = 'typo'\n")
        with pytest.raises(InvalidInputError, match="robot_idd"):
            load_settings(ServiceSettings, toml)

    def test_broken_toml_is_an_error(self, tmp_path: Path) -> None:
        toml = tmp_path / "broken.toml"
        toml.write_text("robot_id = \n")
        with pytest.raises(InvalidInputError, match=r"broken\.toml"):
            load_settings(ServiceSettings, toml)

    @pytest.mark.parametrize("bad", [{"robot_id": "a/b"}, {"robot_id": "*"},
                                     {"instance": "x y"}, {"log_level": "LOUD"}])
    def test_invalid_values(self, bad: dict[str, str]) -> None:
        with pytest.raises(InvalidInputError, match=next(iter(bad))):
            load_settings(ServiceSettings, **bad)

    @pytest.mark.parametrize("endpoint", ["127.0.0.1:7447", "tcp/", "http://x"])
    def test_invalid_endpoint(self, endpoint: str) -> None:
        with pytest.raises(ValueError, match="connect"):
            ZenohSettings(connect=(endpoint,))

    def test_zenoh_config_file_must_exist(self, tmp_path: Path) -> None:
        with pytest.raises(InvalidInputError, match="does not exist"):
            load_settings(ServiceSettings, zenoh={"config_file": tmp_path / "z.json5"})


class TestZenohConfig:
    def test_built_from_endpoints(self) -> None:
        z = ZenohSettings(connect=("tcp/127.0.0.1:7000",), lease_ms=900)
        conf = runner.zenoh_config(z)
        get = lambda key: json.loads(conf.get_json(key))  # noqa: E731
        assert get("mode") == "client"
        assert get("connect/endpoints") == ["tcp/127.0.0.1:7000"]
        assert get("scouting/multicast/enabled") is False
        assert get("scouting/gossip/enabled") is False
        assert get("transport/link/tx/lease") == 900
        assert get("connect/timeout_ms") == -1  # keep retrying: start order does not matter

    def test_from_file_is_used_as_is(self, tmp_path: Path) -> None:
        f = tmp_path / "z.json5"
        f.write_text('{ mode: "peer", // a comment\n scouting: { multicast: { enabled: false } },'
                     ' transport: { link: { tx: { lease: 1000 } } } }')
        conf = runner.zenoh_config(ZenohSettings(config_file=f, mode="router"))
        assert json.loads(conf.get_json("mode")) == "peer"

    def test_broken_file_is_an_error(self, tmp_path: Path) -> None:
        f = tmp_path / "z.json5"
        f.write_text("{ mode: ")
        with pytest.raises(InvalidInputError, match=r"z\.json5"):
            runner.zenoh_config(ZenohSettings(config_file=f))

    def test_long_lease_in_file_warns(self, tmp_path: Path,
                                      caplog: pytest.LogCaptureFixture) -> None:
        f = tmp_path / "z.json5"
        f.write_text('{ scouting: { multicast: { enabled: false } } }')  # default lease 10 s
        with caplog.at_level(logging.WARNING, logger="bridgenav.services"):
            runner.zenoh_config(ZenohSettings(config_file=f))
        assert "lease is 10000 ms" in caplog.text

    def test_qos_per_design(self) -> None:
        cloud, cmd = runner.QOS["point_cloud"], runner.QOS["velocity_command"]
        assert cloud.congestion_control == zenoh.CongestionControl.BLOCK
        assert cloud.priority == zenoh.Priority.DATA_LOW
        assert cmd.priority == zenoh.Priority.REAL_TIME and cmd.express
        assert runner.CHANNEL_CAPACITY["point_cloud"] == 1
        assert set(runner.QOS) == set(keys.TOPICS.values()) | {"error_event"}


# ---------------------------------------------------------------------------------------
# systemd notification and logging
# ---------------------------------------------------------------------------------------


def _bind_notify_socket(path: str) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(10.0)
    return sock


class TestSdNotify:
    def test_no_socket_does_nothing(self) -> None:
        assert runner.sd_notify("READY=1", environ={}) is False

    def test_path_socket(self, tmp_path: Path) -> None:
        path = str(tmp_path / "n.sock")
        with _bind_notify_socket(path) as sock:
            assert runner.sd_notify("READY=1", environ={"NOTIFY_SOCKET": path})
            assert sock.recv(4096) == b"READY=1"

    def test_abstract_socket(self) -> None:
        name = f"bridgenav-test-{uuid.uuid4().hex}"
        with _bind_notify_socket("\0" + name) as sock:
            assert runner.sd_notify("WATCHDOG=1", environ={"NOTIFY_SOCKET": "@" + name})
            assert sock.recv(4096) == b"WATCHDOG=1"

    @pytest.mark.parametrize(("env", "expected"), [
        ({}, None),
        ({"WATCHDOG_USEC": "4000000"}, 2.0),
        ({"WATCHDOG_USEC": "4000000", "WATCHDOG_PID": str(os.getpid())}, 2.0),
        ({"WATCHDOG_USEC": "4000000", "WATCHDOG_PID": "1"}, None),  # meant for another pid
        ({"WATCHDOG_USEC": "soon"}, None),
    ])
    def test_watchdog_interval(self, env: dict[str, str], expected: float | None) -> None:
        assert runner.watchdog_interval_s(env) == expected


class TestStopOnSignals:
    """Run in the main thread, where Python runs signal handlers."""

    @pytest.mark.timeout(20)
    def test_a_signal_landing_while_the_main_thread_waits_on_the_stop_event_stops_it(
            self) -> None:
        stop = threading.Event()
        with runner.StopOnSignals(stop):
            # The lock stop.wait() holds between its checks: the handler runs while the
            # main thread holds it (setting the event there deadlocked the process).
            with stop._cond:  # type: ignore[attr-defined]
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.05)  # the handler runs at the next bytecode boundaries
                assert not stop.is_set()  # the watcher waits for the lock
            assert stop.wait(5.0)

    @pytest.mark.parametrize("again_raises", [True, False])
    def test_a_second_signal_raises_only_when_asked(self, again_raises: bool) -> None:
        stop = threading.Event()
        before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
        with runner.StopOnSignals(stop, again_raises=again_raises):
            os.kill(os.getpid(), signal.SIGINT)
            assert stop.wait(5.0)
            if again_raises:
                with pytest.raises(KeyboardInterrupt):
                    os.kill(os.getpid(), signal.SIGTERM)
                    time.sleep(0.5)
            else:
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.2)
        assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before
        assert not any(t.name == "bridgenav-signals" for t in threading.enumerate())


class TestLogging:
    def test_journal_format_has_priority_on_every_line_and_no_time(self) -> None:
        fmt = runner.JournalFormatter("%(name)s: %(message)s")
        rec = logging.LogRecord("bridgenav.x", logging.WARNING, __file__, 1, "a\nb", None, None)
        assert fmt.format(rec) == "<4>bridgenav.x: a\n<4>b"
        rec = logging.LogRecord("bridgenav.x", logging.ERROR, __file__, 1, "boom", None, None)
        assert fmt.format(rec) == "<3>bridgenav.x: boom"

    def test_auto_format_under_systemd(self, monkeypatch: pytest.MonkeyPatch) -> None:
        monkeypatch.setenv("JOURNAL_STREAM", "8:1234")
        root = logging.getLogger()
        saved = root.handlers[:], root.level
        try:
            runner.configure_logging("INFO", "auto")
            assert isinstance(root.handlers[0].formatter, runner.JournalFormatter)
            runner.configure_logging("INFO", "plain")
            assert not isinstance(root.handlers[0].formatter, runner.JournalFormatter)
        finally:
            root.handlers[:], root.level = saved


class TestRegistry:
    def test_every_entry_resolves(self) -> None:
        for name, entry in SERVICES.items():
            assert callable(runner._resolve(entry.target)), name
            settings_cls = runner._resolve(entry.settings)
            assert issubclass(settings_cls, ServiceSettings)
            assert settings_cls.service_name == name

    def test_unknown_service(self) -> None:
        with pytest.raises(InvalidInputError, match="unknown service 'nope'"):
            runner.run_service("nope")


# ---------------------------------------------------------------------------------------
# A service in-process: typed errors are events, the service goes on
# ---------------------------------------------------------------------------------------


@pytest.fixture
def in_process_service(hub):
    """Start ``runner.service`` in a thread serving poses with a given handler."""
    started: list[tuple[threading.Thread, threading.Event]] = []

    def start(handler) -> tuple[threading.Thread, threading.Event, dict[str, runner.Service]]:
        settings = load_settings(ServiceSettings, instance="probe",
                                 zenoh={"connect": [hub.endpoint]})
        stop = threading.Event()
        box: dict[str, runner.Service] = {}

        def body() -> None:
            with runner.service(settings, stop=stop) as svc:
                box["svc"] = svc
                # Not the pose default RingChannel(1): every bad input must reach the handler.
                sub = svc.subscriber(keys.pose("ara1"), RobotPoseMsg, capacity=64)
                svc.ready()
                svc.serve(sub, RobotPoseMsg, handler)

        t = threading.Thread(target=body, daemon=True)
        t.start()
        started.append((t, stop))
        return t, stop, box

    try:
        yield start
    finally:  # never leave a thread inside Zenoh at interpreter exit
        for t, stop in started:
            stop.set()
            t.join(5)


@pytest.mark.integration
class TestServiceInProcess:
    def test_errors_become_events_and_the_loop_goes_on(self, hub, open_session, tokens,
                                                       wait_until, in_process_service) -> None:
        seen: list[float] = []

        def handler(pose: RobotPoseMsg) -> None:
            if pose.x_m < 0:
                raise NoPathError(f"no path from x={pose.x_m}")
            seen.append(pose.x_m)

        thread, stop, box = in_process_service(handler)
        client = open_session(connect=[hub.endpoint])
        watch = tokens(client)
        assert watch.wait_present(keys.health("ara1", "probe"))
        events = client.declare_subscriber(keys.events("ara1", "probe"),
                                           zenoh.handlers.FifoChannel(64))
        pub = client.declare_publisher(keys.pose("ara1"))
        assert wait_until(lambda: pub.matching_status.matching, 10)

        def pose(x: float, seq: int) -> bytes:
            return encode(RobotPoseMsg(header=Header(stamp_ns=1, frame_id="map", seq=seq),
                                    x_m=x, y_m=0.0, yaw_rad=0.0))

        # Declarations propagate asynchronously: resend garbage until its event comes back,
        # then the path both ways is established.
        first = wait_until(lambda: pub.put(b"garbage") or _recv(events, 0.1), 10)
        assert first is not None
        pub.put(encode(_cloud(3)))  # a point cloud where poses are expected
        pub.put(pose(-1.0, 7))  # decodes, but the handler raises a BridgenavError
        got = [decode(first.payload.to_bytes(), ErrorEventMsg)]
        while not any(e.error_type == "NoPathError" for e in got):
            sample = _recv(events, 5)
            assert sample is not None, [e.message for e in got]
            got.append(decode(sample.payload.to_bytes(), ErrorEventMsg))
        kinds = {e.error_type: e for e in got}
        assert set(kinds) == {"CodecError", "NoPathError"}
        assert all(e.service == "probe" and e.input_key == keys.pose("ara1") for e in got)
        assert "not a bridgenav frame" in got[0].message
        assert any("wrong message kind" in e.message for e in got)
        assert kinds["NoPathError"].input_seq == 7 and "x=-1.0" in kinds["NoPathError"].message
        pub.put(pose(2.0, 8))
        assert wait_until(lambda: seen, 5) == [2.0]  # still serving after the bad inputs
        assert box["svc"].errors_reported == len(got)
        stop.set()
        thread.join(5)
        assert not thread.is_alive()
        assert watch.wait_absent(keys.health("ara1", "probe"), 3)


@pytest.mark.integration
def test_a_latched_publisher_serves_its_last_message(hub, open_session, wait_until) -> None:
    settings = load_settings(ServiceSettings, instance="latch",
                             zenoh={"connect": [hub.endpoint]})
    stop = threading.Event()
    fetched: list = []

    def body() -> None:
        with runner.service(settings, stop=stop) as svc:
            out = svc.publisher(keys.pose("ara1"), RobotPoseMsg, latch=True)
            assert svc.fetch(keys.pose("ara1"), RobotPoseMsg, timeout_s=0.5) is None
            for x in (1.0, 2.0):
                out.put(RobotPoseMsg(header=out.header("map"), x_m=x, y_m=0.0, yaw_rad=0.0))
            fetched.append(svc.fetch(keys.pose("ara1"), RobotPoseMsg))
            svc.ready()
            svc.wait()

    t = threading.Thread(target=body, daemon=True)
    t.start()
    try:
        client = open_session(connect=[hub.endpoint])

        def late_joiner() -> float | None:
            for reply in client.get(keys.pose("ara1"), timeout=1.0):
                if reply.ok is not None:
                    return decode(reply.ok.payload.to_bytes(), RobotPoseMsg).x_m
            return None

        assert wait_until(late_joiner, 15) == 2.0  # the last one, to a late joiner
        # the service's own fetch ends on its query's timeout, which may be after that
        assert wait_until(lambda: fetched, 10)
        assert fetched[0] is not None and fetched[0].x_m == 2.0
    finally:
        stop.set()
        t.join(5)


def _recv(sub, timeout_s: float):
    """The next sample of a channel subscriber within ``timeout_s``, else None."""
    deadline = time.monotonic() + timeout_s
    while True:
        sample = sub.try_recv()
        if sample is not None or time.monotonic() >= deadline:
            return sample
        time.sleep(0.005)


# ---------------------------------------------------------------------------------------
# Real processes: signals, systemd notification, exit codes
# ---------------------------------------------------------------------------------------


def _recv_states(sock: socket.socket, until: str, timeout_s: float) -> list[str]:
    states: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sock.settimeout(max(deadline - time.monotonic(), 0.01))
        try:
            states.append(sock.recv(4096).decode())
        except TimeoutError:
            break
        if any(until in s for s in states):
            break
    return states


@pytest.mark.integration
class TestServiceProcess:
    @pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
    def test_notify_watchdog_and_clean_stop(self, sig: int, hub, launch, service_env,
                                            tmp_path: Path, open_session, tokens) -> None:
        sock_path = str(tmp_path / "notify.sock")
        with _bind_notify_socket(sock_path) as sock:
            env = service_env(hub.endpoint, NOTIFY_SOCKET=sock_path, WATCHDOG_USEC="200000")
            proc = launch([sys.executable, "-c", ECHO_SERVICE], env=env)
            states = _recv_states(sock, "WATCHDOG=1", 20)
            assert states and states[0].startswith("READY=1"), states
            assert "WATCHDOG=1" in states  # petted every 0.1 s
            watch = tokens(open_session(connect=[hub.endpoint]))
            assert watch.wait_present(keys.health("ara1", "echo"))
            # The main thread is blocked iterating a subscriber: the signal must still end it.
            t0 = time.monotonic()
            proc.signal(sig)
            assert proc.wait(10) == 0
            stop_s = time.monotonic() - t0
            assert "STOPPING=1" in _recv_states(sock, "STOPPING=1", 2)
        assert stop_s < 3.0
        assert watch.wait_absent(keys.health("ara1", "echo"), 3)
        assert "echo stopped" in proc.stderr()

    def test_journal_logging_under_systemd(self, hub, launch, service_env) -> None:
        env = service_env(hub.endpoint, JOURNAL_STREAM="8:1", BRIDGENAV_LOG_FORMAT="auto")
        proc = launch([sys.executable, "-c", ECHO_SERVICE], env=env)
        proc.wait_for_log(r"(?m)^<6>bridgenav\.echo: ready: bridgenav/ara1/health/echo$")
        proc.signal(signal.SIGTERM)
        assert proc.wait(10) == 0

    def test_stop_while_the_door_is_unreachable(self, launch, service_env,
                                                free_port) -> None:
        env = service_env(f"tcp/127.0.0.1:{free_port()}")  # nothing listens: open blocks
        proc = launch([sys.executable, "-c", ECHO_SERVICE], env=env)
        proc.wait_for_log(r"opening the Zenoh session")
        # ``zenoh.open`` keeps retrying and does not see signals itself: the runner must.
        proc.signal(signal.SIGTERM)
        assert proc.wait(5) == 0
        assert "stopped before its Zenoh session opened" in proc.stderr()

    def test_handler_errors_are_events_a_dead_worker_exits_1(
            self, hub, launch, service_env, open_session, wait_until) -> None:
        proc = launch([sys.executable, "-c", ECHO_SERVICE], env=service_env(hub.endpoint))
        proc.wait_for_log(r"ready: ")
        client = open_session(connect=[hub.endpoint])
        out = client.declare_subscriber(keys.pose("ara1"), zenoh.handlers.FifoChannel(64))
        events = client.declare_subscriber(keys.events("ara1", "echo"),
                                           zenoh.handlers.FifoChannel(64))
        pub = client.declare_publisher(keys.cloud("ara1"))

        def exchange():
            pub.put(encode(_cloud(0)))  # typed error: reported, the service goes on
            pub.put(encode(_cloud(13)))  # a bug in the handler: reported too
            pub.put(encode(_cloud(5)))
            return _recv(out, 0.1)

        sample = wait_until(exchange, 10)
        assert sample is not None and decode(sample.payload.to_bytes(), RobotPoseMsg).x_m == 5.0
        got: dict[str, ErrorEventMsg] = {}
        while set(got) != {"InvalidInputError", "RuntimeError"}:
            ev = _recv(events, 10)
            assert ev is not None, got
            e = decode(ev.payload.to_bytes(), ErrorEventMsg)
            got[e.error_type] = e
        assert got["RuntimeError"].message == "unexpected bug"
        assert got["RuntimeError"].input_key == keys.cloud("ara1")
        assert proc.popen.poll() is None  # alive after a bug in a handler
        pub.put(encode(_cloud(17)))  # the worker thread dies: the process must not stay deaf
        assert proc.wait(10) == 1
        err = proc.stderr()
        assert "worker thread 'echo-worker' died: RuntimeError: worker bug" in err
        assert "WorkerDiedError" in err

    def test_frozen_process_disappears_after_its_lease(self, hub, launch, service_env,
                                                       open_session, tokens) -> None:
        proc = launch([sys.executable, "-c", ECHO_SERVICE], env=service_env(hub.endpoint))
        watch = tokens(open_session(connect=[hub.endpoint]))
        key = keys.health("ara1", "echo")
        assert watch.wait_present(key, 20)
        t0 = time.monotonic()
        proc.signal(signal.SIGSTOP)
        try:
            assert watch.wait_absent(key, 5)
            gone_s = time.monotonic() - t0
        finally:
            proc.signal(signal.SIGCONT)
        assert 0.5 < gone_s < 2.5  # the runner's ~1 s lease, not Zenoh's default 10 s


# ---------------------------------------------------------------------------------------
# The door
# ---------------------------------------------------------------------------------------


@pytest.mark.integration
@pytest.mark.integration
def test_zenoh_warnings_reach_the_log_without_colour_codes(tmp_path: Path) -> None:
    """A hub whose port is taken exits 1, and its log shows Zenoh's own warning (on by
    default, without RUST_LOG) as plain text."""
    from bridgenav.services.launcher import Stack

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        door = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        with Stack(tmp_path, door=door) as stack:
            hub = stack.start("hub")
            assert hub.wait(30.0) == 1
            log = hub.stderr()
    assert "Unable to open listener" in log, log
    assert "\x1b[" not in log, log


@pytest.mark.integration
def test_a_sigterm_delivered_to_another_thread_still_stops_the_service(tmp_path: Path) -> None:
    """The kernel may hand a process's signal to any of its threads (a parent's death
    signal left a hub running for minutes). Sent to a Zenoh thread of a hub, whose main
    thread only waits for the stop, SIGTERM still stops it cleanly."""
    import ctypes

    from bridgenav.services.launcher import Stack, free_door

    with Stack(tmp_path, door=free_door()) as stack:
        hub = stack.start("hub")
        stack.wait_live(["hub"], timeout_s=60.0)
        pid = hub.popen.pid
        others = [int(t) for t in os.listdir(f"/proc/{pid}/task") if int(t) != pid]
        assert others
        assert ctypes.CDLL(None, use_errno=True).tgkill(pid, min(others), signal.SIGTERM) == 0
        assert hub.wait(10.0) == 0, hub.stderr()
        assert "received SIGTERM" in hub.stderr()


class TestDoor:
    def test_services_meet_through_the_hub_and_outsiders_see_everything(
        self, hub, open_session, tokens
    ) -> None:
        a = open_session(connect=[hub.endpoint])
        b = open_session(connect=[hub.endpoint])
        ta = a.liveliness().declare_token(keys.health("ara1", "a"))
        tb = b.liveliness().declare_token(keys.health("ara1", "b"))
        try:
            watch_b = tokens(b)
            assert watch_b.wait_present(keys.health("ara1", "a"))
            assert tokens(a).wait_present(keys.health("ara1", "b"))
            # A late joiner connected only to the door: the router answers for tokens
            # declared before it arrived, both to a liveliness query and to history.
            outsider = open_session(connect=[hub.endpoint])
            replies = list(outsider.liveliness().get(keys.health_all("ara1"), timeout=5))
            assert {str(r.ok.key_expr) for r in replies if r.ok} == {
                keys.health("ara1", "a"), keys.health("ara1", "b")}
            assert tokens(outsider).wait_present(keys.health("ara1", "b"))
            data_b = b.declare_subscriber(keys.status("ara1"), zenoh.handlers.FifoChannel(64))
            data_o = outsider.declare_subscriber(keys.everything("ara1"),
                                                 zenoh.handlers.FifoChannel(64))
            pub = a.declare_publisher(keys.status("ara1"))
            got_b = got_o = None
            deadline = time.monotonic() + 10
            while (got_b is None or got_o is None) and time.monotonic() < deadline:
                pub.put(b"hello")
                got_b = got_b or data_b.try_recv()
                got_o = got_o or data_o.try_recv()
                time.sleep(0.01)
            assert got_b is not None and got_b.payload.to_bytes() == b"hello"
            assert got_o is not None and str(got_o.key_expr) == keys.status("ara1")
            ta.undeclare()
            assert watch_b.wait_absent(keys.health("ara1", "a"), 3)
        finally:
            tb.undeclare()

    def test_two_hubs_joined_router_to_router(self, hub, open_session, free_port,
                                              tokens) -> None:
        base = f"tcp/127.0.0.1:{free_port()}"
        open_session(mode="router", listen=[base], connect=[hub.endpoint])
        robot_side = open_session(connect=[hub.endpoint])
        base_side = open_session(connect=[base])
        with robot_side.liveliness().declare_token(keys.health("ara1", "robot-svc")):
            assert tokens(base_side).wait_present(keys.health("ara1", "robot-svc"))


# ---------------------------------------------------------------------------------------
# The commands
# ---------------------------------------------------------------------------------------


@pytest.mark.integration
class TestInsecureDoor:
    @pytest.mark.parametrize(("listen", "exposed"), [
        (["tcp/127.0.0.1:7447"], []),
        (["tcp/[::1]:7447", "tcp/localhost:7447"], []),
        (["tcp/0.0.0.0:7447"], ["tcp/0.0.0.0:7447"]),
        (["tcp/127.0.0.1:7447", "udp/192.0.2.10:7447"], ["udp/192.0.2.10:7447"]),
        (["tls/0.0.0.0:7448", "quic/[::]:7448"], []),
        (["tcp/[::]:7447#iface=eth0"], ["tcp/[::]:7447#iface=eth0"]),
    ])
    def test_exposed_listeners(self, listen: list[str], exposed: list[str]) -> None:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"router"')
        conf.insert_json5("listen/endpoints", json.dumps(listen))
        assert hub_module.exposed_listeners(conf) == exposed
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", '"/etc/users.txt"')
        assert hub_module.exposed_listeners(conf) == []  # a login is required

    def test_zenoh_default_listener_of_a_router_is_exposed(self) -> None:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"router"')
        assert hub_module.exposed_listeners(conf) == ["tcp/[::]:7447"]

    def test_the_hub_refuses_unless_told_insecure(self, free_port, open_session) -> None:
        door = f"tcp/0.0.0.0:{free_port()}"
        settings = load_settings(HubSettings, zenoh={"listen": [door]})
        with pytest.raises(hub_module.InsecureDoorError, match="BRIDGENAV_INSECURE=true"):
            hub_module.run(settings)
        insecure = load_settings(HubSettings, zenoh={"listen": [door]}, insecure=True)
        stop = threading.Event()
        t = threading.Thread(target=lambda: _run_hub_until(insecure, stop), daemon=True)
        t.start()
        try:
            client = open_session(connect=[door.replace("0.0.0.0", "127.0.0.1")])
            assert client is not None  # the door opened: the hub runs, explicitly insecure
        finally:
            stop.set()
            t.join(5)
        assert not t.is_alive()


def _run_hub_until(settings: HubSettings, stop: threading.Event) -> None:
    # a stop that comes while the session still opens (the client can connect first) ends
    # the service before it is ready: a normal end here, not a thread's unhandled error
    with contextlib.suppress(runner.Stopped), runner.service(settings, stop=stop) as svc:
        svc.ready()
        svc.wait()


class TestCommands:
    def test_run_hub_status_and_sigkill(self, launch, bridgenav_cmd, service_env,
                                        free_port) -> None:
        door = f"tcp/127.0.0.1:{free_port()}"
        hub_proc = launch([*bridgenav_cmd, "run", "hub"], name="hub",
                          env={"BRIDGENAV_ZENOH__LISTEN": json.dumps([door]),
                               "BRIDGENAV_LOG_FORMAT": "plain"})
        hub_proc.wait_for_log(r"ready: bridgenav/ara1/health/hub")
        echo = launch([sys.executable, "-c", ECHO_SERVICE], env=service_env(door), name="echo")
        echo.wait_for_log(r"ready: ")
        cli = CliRunner()

        def names() -> list[str]:
            r = cli.invoke(app, ["status", "--connect", door, "--json", "--timeout-s", "2"])
            assert r.exit_code == 0, r.output
            return [s["name"] for s in json.loads(r.stdout)["services"]]

        assert names() == ["echo", "hub"]
        text = cli.invoke(app, ["status", "--connect", door])
        assert text.exit_code == 0 and "ara1\techo" in text.stdout
        t0 = time.monotonic()
        echo.signal(signal.SIGKILL)
        while "echo" in names() and time.monotonic() - t0 < 5:
            pass
        gone_s = time.monotonic() - t0
        assert names() == ["hub"]
        assert gone_s < 2.0, f"a killed service was still listed after {gone_s:.2f} s"
        hub_proc.signal(signal.SIGTERM)
        assert hub_proc.wait(10) == 0

    def test_status_with_no_door(self, free_port) -> None:
        r = CliRunner().invoke(app, ["status", "--connect", f"tcp/127.0.0.1:{free_port()}",
                                     "--timeout-s", "0.3"])
        assert r.exit_code == 1
        assert "cannot reach the door" in r.output

    def test_status_through_a_door_without_services(self, hub) -> None:
        report = live_services(hub.endpoint, timeout_s=2)
        assert report.services == () and report.complete  # zero replies, said explicitly
        r = CliRunner().invoke(app, ["status", "--connect", hub.endpoint])
        assert r.exit_code == 0 and "no live services seen through" in r.output

    @pytest.mark.parametrize(("args", "match"), [
        (["status", "--connect", "nowhere"], "invalid door endpoint"),
        (["status", "--robot", "a/b"], "robot id"),
        (["run", "nope"], "unknown service 'nope'"),
    ])
    def test_invalid_input_exits_1(self, args: list[str], match: str) -> None:
        r = CliRunner().invoke(app, args)
        assert r.exit_code == 1 and match in r.output
