"""Transport benchmarks: the codec against a memory copy, message latency against raw Zenoh.

Usage: ``python bench/transport.py [--quick]``

Tables (each case repeated; best and median; inputs built outside the timer):

1. Codec: encode + decode of a 300k x 3 float32 cloud against a plain copy of its buffer
   (``ndarray.tobytes``: allocate + copy, the least any bytes-producing codec does), plus the
   JSON-lists codec as the slow baseline and a CRC32 of the buffer (why the array part of a
   frame carries no checksum). Target: codec <= 3 x memcpy.
2. Latency: one-way publish-to-receive time of that cloud between two processes through a
   hub (client -> router -> client, the deployed topology), as a bridgenav message (encode
   before, decode after) against raw Zenoh bytes of the same size; plus raw bytes peer to
   peer without the hub. CLOCK_MONOTONIC is shared by the processes of one machine. Target:
   message <= 1.5 x raw.
3. Liveliness: how long a SIGKILLed / SIGSTOPped service stays visible through the door.
4. End to end: cloud published -> first velocity command, stage by stage, through the
   services as processes, against the same library calls in-process
   (``bench/pipeline_latency.py``, which also runs on its own).
"""

from __future__ import annotations

import argparse
import os
import platform
import signal
import socket
import statistics
import struct
import subprocess
import sys
import threading
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pydantic
import zenoh

from bridgenav.config import ZenohSettings
from bridgenav.msgs import Header, PointCloudMsg, Pose2DMsg, RigidTransformMsg, decode, encode, keys
from bridgenav.msgs.codec import MESSAGE_ADAPTER
from bridgenav.services import runner
from bridgenav.transform import Transform

SEED = 42
N_POINTS = 300_000
_ACK = struct.Struct("<qq")  # seq, receive time (monotonic ns)


@dataclass(frozen=True, slots=True)
class Row:
    case: str
    best_ms: float
    median_ms: float
    note: str = ""


def _cloud(n: int, seed: int) -> PointCloudMsg:
    pts = np.random.default_rng(seed).normal(scale=2.0, size=(n, 3)).astype(np.float32)
    return PointCloudMsg(
        header=Header(stamp_ns=time.time_ns(), frame_id="camera"),
        points=pts, robot_pose=Pose2DMsg(x_m=1.0, y_m=2.0, yaw_rad=0.5),
        camera_extrinsic=RigidTransformMsg.from_transform(
            Transform.from_xyz_rpy([0.2, 0.0, 0.4], [0.0, 0.6, 0.0])),
    )


def _time(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    fn()  # warm-up: first-touch page faults are not the codec's
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts) * 1e3, statistics.median(ts) * 1e3


# -- 1. codec ------------------------------------------------------------------------------


def bench_codec(*, n: int = N_POINTS, seed: int = SEED, repeat: int = 50,
                json_repeat: int = 3) -> list[Row]:
    cloud = _cloud(n, seed)
    frame = encode(cloud)
    pts = cloud.points
    json_frame = cloud.model_dump_json()
    rows = []
    base = _time(pts.tobytes, repeat)
    rows.append(Row("memcpy baseline (tobytes)", *base))
    enc = _time(lambda: encode(cloud), repeat)
    dec = _time(lambda: decode(frame, PointCloudMsg), repeat)
    both = _time(lambda: decode(encode(cloud), PointCloudMsg), repeat)
    rows.append(Row("encode", *enc))
    rows.append(Row("decode (zero-copy arrays)", *dec))
    rows.append(Row("encode + decode", *both,
                    f"{both[1] / base[1]:.2f} x memcpy (median; target <= 3)"))
    rows.append(Row("crc32 of the buffer", *_time(lambda: zlib.crc32(pts), repeat),
                    "not done: the transport already protects the bytes"))
    jenc = _time(lambda: cloud.model_dump_json(), json_repeat)
    jdec = _time(lambda: MESSAGE_ADAPTER.validate_json(json_frame), json_repeat)
    rows.append(Row("JSON lists: encode + decode", jenc[0] + jdec[0], jenc[1] + jdec[1],
                    f"{(jenc[1] + jdec[1]) / both[1]:.0f} x the binary codec"))
    return rows


# -- 2. latency ----------------------------------------------------------------------------


def _conf(mode: str, *, connect: tuple[str, ...] = (),
          listen: tuple[str, ...] = ()) -> zenoh.Config:
    return runner.zenoh_config(ZenohSettings(mode=mode, connect=connect, listen=listen))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def echo_main(mode: str, endpoint: str) -> None:
    """The receiving process: turn each payload back into data, stamp the time, ack it.

    The attachment says what the payload is: ``msg`` a frame (decoded), ``arr`` a bare
    float32 buffer (``np.frombuffer``), ``raw`` opaque bytes (only copied out of Zenoh, as
    the other two are).
    """
    conf = (_conf("peer", listen=(endpoint,)) if mode == "direct"
            else _conf("client", connect=(endpoint,)))
    with zenoh.open(conf) as session:
        ack = session.declare_publisher("bench/ack", express=True)
        sub = session.declare_subscriber("bench/cloud", zenoh.handlers.FifoChannel(4))
        signal.signal(signal.SIGTERM, lambda *_: session.close())
        print("up", flush=True)
        for sample in sub:
            data = sample.payload.to_bytes()
            att = sample.attachment.to_bytes() if sample.attachment is not None else b"raw"
            what, seq = att[:3], int.from_bytes(att[3:], "little")
            if what == b"msg":
                decode(data, PointCloudMsg)
            elif what == b"arr":
                np.frombuffer(data, dtype=np.float32).reshape(-1, 3)
            ack.put(_ACK.pack(seq, time.monotonic_ns()))


def hub_main(endpoint: str) -> None:
    """A bare router session on ``endpoint`` until SIGTERM."""
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with zenoh.open(_conf("router", listen=(endpoint,))):
        print("up", flush=True)
        stop.wait()


def _spawn(*args: str) -> subprocess.Popen[bytes]:
    p = subprocess.Popen([sys.executable, __file__, *args], stdout=subprocess.PIPE,
                         stdin=subprocess.DEVNULL)
    assert p.stdout is not None and p.stdout.readline().strip() == b"up"
    return p


_VARIANTS = ("raw", "arr", "msg")


def _latency(mode: str, *, n: int, seed: int, rounds: int) -> dict[str, list[float]]:
    """One-way latencies (ms) per variant, sent in turn through the same processes.

    ``raw``: bytes made before the clock starts (Zenoh alone). ``arr``: the minimal way to
    send the array without a codec, ``points.tobytes()`` then ``np.frombuffer`` (the baseline
    of the target). ``msg``: ``encode`` then ``decode`` of the full message.
    """
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    procs: list[subprocess.Popen[bytes]] = []
    try:
        if mode == "hub":  # a third process, as deployed
            procs.append(_spawn("--_hub", endpoint))
        procs.append(_spawn("--_echo", mode, endpoint))
        with zenoh.open(_conf("client" if mode == "hub" else "peer",
                              connect=(endpoint,))) as session:
            acks = session.declare_subscriber("bench/ack", zenoh.handlers.FifoChannel(4))
            pub = session.declare_publisher("bench/cloud", **runner._qos_kwargs(
                runner.QOS["point_cloud"]))
            cloud = _cloud(n, seed)
            raw = bytes(encode(cloud))  # real bytes: calloc'd zeros would be unfairly fast
            deadline = time.monotonic() + 20
            while acks.try_recv() is None:  # until the route exists both ways
                if time.monotonic() > deadline:
                    raise RuntimeError("no route to the echo process")
                pub.put(raw, attachment=b"raw" + bytes(8))
                time.sleep(0.05)
            while acks.try_recv() is not None:
                pass
            out: dict[str, list[float]] = {v: [] for v in _VARIANTS}
            # Blocks of ten of one variant, the variants in turn: drift in the machine's
            # load is shared, and a variant does not pay for the one sent just before it
            # (message after message, as a real stream is).
            block = 10
            order = [_VARIANTS[(i // block) % len(_VARIANTS)]
                     for i in range(len(_VARIANTS) * max(rounds, block))]
            for seq, what in enumerate(order, start=1):
                att = what.encode() + seq.to_bytes(8, "little")
                if what == "msg":
                    msg = cloud.model_copy(update={"header": Header(
                        stamp_ns=time.time_ns(), frame_id="camera", seq=seq)})
                    t0 = time.monotonic_ns()
                    pub.put(encode(msg), attachment=att)
                elif what == "arr":
                    t0 = time.monotonic_ns()
                    pub.put(cloud.points.tobytes(), attachment=att)
                else:
                    payload = bytes(bytearray(raw))  # a fresh object (bytes(b) is b itself)
                    t0 = time.monotonic_ns()
                    pub.put(payload, attachment=att)
                while True:
                    got, t1 = _ACK.unpack(acks.recv().payload.to_bytes())
                    if got == seq:
                        break
                out[what].append((t1 - t0) / 1e6)
            return out
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def bench_latency(*, n: int = N_POINTS, seed: int = SEED, rounds: int = 60) -> list[Row]:
    hub = _latency("hub", n=n, seed=seed, rounds=rounds)
    direct = _latency("direct", n=n, seed=seed, rounds=rounds)
    med = statistics.median
    raw, arr, msg = (hub[v] for v in _VARIANTS)
    return [
        Row("raw bytes made beforehand, via the hub", min(raw), med(raw),
            "Zenoh alone (three processes)"),
        Row("raw array bytes, via the hub", min(arr), med(arr),
            "tobytes() + frombuffer(): the baseline"),
        Row("bridgenav message, via the hub", min(msg), med(msg),
            f"{med(msg) / med(arr):.2f} x raw array bytes (target <= 1.5); "
            f"{med(msg) / med(raw):.2f} x Zenoh alone"),
        Row("raw array bytes, peer to peer", min(direct["arr"]), med(direct["arr"]),
            "two processes, no router"),
        Row("bridgenav message, peer to peer", min(direct["msg"]), med(direct["msg"]),
            f"{med(direct['msg']) / med(direct['arr']):.2f} x raw array bytes"),
    ]


# -- 3. liveliness -------------------------------------------------------------------------

_TOKEN_CHILD = """
import sys, time, zenoh
from bridgenav.config import ZenohSettings
from bridgenav.services import runner
conf = runner.zenoh_config(ZenohSettings(connect=(sys.argv[1],)))
s = zenoh.open(conf)
t = s.liveliness().declare_token(sys.argv[2])
print("up", flush=True)
time.sleep(60)
"""


def bench_liveliness(*, rounds: int = 3) -> list[Row]:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    rows = []
    with zenoh.open(_conf("router", listen=(endpoint,))) as hub, zenoh.open(
            _conf("client", connect=(endpoint,))) as watcher:
        del hub
        events: dict[str, threading.Event] = {}

        def on_token(sample: zenoh.Sample) -> None:
            ev = events.get(f"{sample.key_expr}:{sample.kind}")
            if ev is not None:
                ev.set()

        sub = watcher.liveliness().declare_subscriber(keys.health_all(), on_token)
        for sig, note in ((signal.SIGKILL, "killed: the link closes"),
                          (signal.SIGSTOP, "frozen: lease 1000 ms")):
            times = []
            for i in range(rounds):
                key = keys.health("ara1", f"bench{i}")
                up = events[f"{key}:{zenoh.SampleKind.PUT}"] = threading.Event()
                gone = events[f"{key}:{zenoh.SampleKind.DELETE}"] = threading.Event()
                p = subprocess.Popen([sys.executable, "-c", _TOKEN_CHILD, endpoint, key],
                                     stdout=subprocess.PIPE, stdin=subprocess.DEVNULL)
                try:
                    assert p.stdout is not None and p.stdout.readline().strip() == b"up"
                    assert up.wait(10)
                    t0 = time.monotonic()
                    p.send_signal(sig)
                    assert gone.wait(15)
                    times.append((time.monotonic() - t0) * 1e3)
                finally:
                    p.kill()
                    p.wait()
            rows.append(Row(f"token gone after {signal.Signals(sig).name}", min(times),
                            statistics.median(times), note))
        sub.undeclare()
        t = [runner_status_ms(endpoint) for _ in range(rounds)]
        rows.append(Row("status query (open + liveliness get)", min(t), statistics.median(t),
                        "bridgenav status, without interpreter start-up"))
    return rows


def runner_status_ms(endpoint: str) -> float:
    from bridgenav.services.hub import live_services

    t = time.perf_counter()
    live_services(endpoint, timeout_s=2.0)
    return (time.perf_counter() - t) * 1e3


# -- report --------------------------------------------------------------------------------


def _print(title: str, rows: list[Row]) -> None:
    print(f"\n{title}")
    width = max(len(r.case) for r in rows)
    print(f"  {'case':<{width}}  {'best ms':>9}  {'median ms':>9}  note")
    for r in rows:
        print(f"  {r.case:<{width}}  {r.best_ms:>9.3f}  {r.median_ms:>9.3f}  {r.note}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats (< 60 s)")
    parser.add_argument("--_echo", nargs=2, help=argparse.SUPPRESS)
    parser.add_argument("--_hub", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args._hub:
        hub_main(args._hub)
        return
    if args._echo:
        echo_main(*args._echo)
        return
    quick = args.quick
    print(f"bench/transport.py  seed={SEED}  N={N_POINTS} points (float32, "
          f"{N_POINTS * 12 / 1e6:.1f} MB)  cpus={os.cpu_count()}  "
          f"python {platform.python_version()}  numpy {np.__version__}  "
          f"pydantic {pydantic.VERSION}  zenoh {_zenoh_version()}")
    _print("1. codec (one process)", bench_codec(repeat=20 if quick else 100,
                                                 json_repeat=1 if quick else 3))
    _print("2. publish -> receive latency of the cloud, one-way (variants sent in turn)",
           bench_latency(rounds=30 if quick else 150))
    _print("3. liveliness through the door", bench_liveliness(rounds=2 if quick else 5))
    from pipeline_latency import bench_end_to_end  # bench/pipeline_latency.py, beside this

    _print("4. end to end: the services as processes, cumulative from the cloud's publication",
           [Row(f"cloud published -> {stage}", 1e3 * best, 1e3 * med,
                f"{ratio:.2f} x the library in-process ({1e3 * ref:.0f} ms)")
            for stage, med, best, ref, ratio in bench_end_to_end(rounds=2 if quick else 5)])


def _zenoh_version() -> str:
    from importlib.metadata import version

    return version("eclipse-zenoh")


if __name__ == "__main__":
    main()
