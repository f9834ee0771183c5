"""The recorder: every bridgenav message seen through the door, into an MCAP file.

``bridgenav record OUT.mcap`` (or ``bridgenav run recorder``) subscribes to ``bridgenav/**``
(or ``--keys``) and to the liveliness tokens under it, and writes:

- every message **losslessly, as its own bytes**, on a channel per key: the channel's topic is
  the Zenoh key expression, its message encoding ``bridgenav`` (the frame of
  :mod:`bridgenav.msgs.codec`), its schema named ``bridgenav.<Model>.v<version>`` (encoding
  ``jsonschema``: the pydantic JSON schema of the kind); log time = receipt (wall clock, ns),
  publish time = the header's ``stamp_ns``, sequence = the header's ``seq``. Bytes that do not
  decode are kept too, on a channel of kind ``unknown`` (no schema, publish time = receipt);
- liveliness changes, on a channel per token key (encoding ``json``: ``{"alive": bool}``);
- for viewing, the Foxglove-schema channels of :mod:`bridgenav.msgs.foxglove` (protobuf).

The file is chunked and zstd-compressed. SIGINT/SIGTERM (or ``--duration``) finishes it
(summary, statistics, chunk and message indexes). The writer finishes the open chunk and
flushes the file every ``flush_s``, so a recorder killed hard leaves a file whose complete
chunks :func:`iter_recording` reads (it stops at the cut, ``truncated`` set) and
:func:`recover` rewrites as a finished file.

Zenoh delivers the samples into a FIFO channel without Python (so a busy writer never
stalls Zenoh's receive thread, which would back-pressure the hub); a receive thread stamps
each receipt and queues it; one writer thread decodes, converts and writes. Its lag, from
receipt to written, is measured and reported.
"""

from __future__ import annotations

import contextlib
import json
import logging
import queue
import struct
import threading
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Literal

import mcap
import zenoh
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from bridgenav import __version__
from bridgenav.config import RecorderSettings
from bridgenav.errors import InvalidInputError
from bridgenav.msgs import KINDS, SCHEMA_VERSION, CodecError, decode, keys
from bridgenav.msgs.foxglove import FoxgloveConverter
from bridgenav.services import runner
from bridgenav.services.clock import Clock

__all__ = [
    "LIVELINESS_ENCODING",
    "RAW_ENCODING",
    "RecordedMessage",
    "Recorder",
    "Recording",
    "RecordingStats",
    "RecordingWriter",
    "iter_recording",
    "key_expr",
    "recover",
    "run",
    "schema_name",
]

log = logging.getLogger("bridgenav.recorder")

#: Message encoding of the lossless channels: the bridgenav codec's frame.
RAW_ENCODING = "bridgenav"
#: Message encoding of the liveliness channels.
LIVELINESS_ENCODING = "json"
_LIVELINESS_SCHEMA = json.dumps({
    "title": "bridgenav liveliness change", "type": "object",
    "properties": {"alive": {"type": "boolean"}}, "required": ["alive"],
}).encode()
#: Samples Zenoh may hold for the receive thread (it drains them at once; the writer's own
#: queue absorbs a slow write).
_FIFO_CAPACITY = 4096
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}


def schema_name(kind: str) -> str:
    """The MCAP schema name of a message kind: ``bridgenav.<Model>.v<version>``.

    >>> schema_name("point_cloud")
    'bridgenav.PointCloudMsg.v1'
    """
    return f"bridgenav.{KINDS[kind].__name__}.v{SCHEMA_VERSION}"


@dataclass(frozen=True, slots=True)
class RecordingStats:
    """What a recording holds and how the recorder kept up.

    Attributes
    ----------
    path : the file.
    messages : bridgenav messages written (lossless channels), ``by_key`` per key.
    foxglove_messages : Foxglove-schema messages written.
    liveliness_changes : token appearances and disappearances written.
    undecodable : messages whose bytes did not decode (written as they are).
    payload_bytes : bytes of the bridgenav messages written.
    file_bytes : size of the file.
    duration_s : from the first receipt to the end of writing.
    max_lag_s, mean_lag_s : receipt -> written (the queue wait plus the write).
    max_queue : the deepest the queue got.
    """

    path: str
    messages: int
    foxglove_messages: int
    liveliness_changes: int
    undecodable: int
    payload_bytes: int
    file_bytes: int
    duration_s: float
    max_lag_s: float
    mean_lag_s: float
    max_queue: int
    by_key: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__slots__}  # type: ignore[attr-defined]


class RecordingWriter:
    """Writes bridgenav messages, liveliness changes and their Foxglove views into MCAP.

    Not thread-safe: one thread writes (:class:`Recorder` gives it a queue).

    Parameters
    ----------
    output : the file to create (or a binary stream).
    foxglove : also write the Foxglove-schema channels.
    chunk_size : bytes of uncompressed records per chunk.
    compression : ``zstd``, ``lz4`` or ``none``.
    cloud_max_points : the Foxglove view of a cloud keeps at most this many points (None:
        all); the bridgenav channel keeps every cloud whole.

    Raises
    ------
    InvalidInputError : the file cannot be created.
    """

    def __init__(self, output: Path | str | BinaryIO, *, foxglove: bool = True,
                 chunk_size: int = 1 << 20, compression: str = "zstd",
                 cloud_max_points: int | None = None) -> None:
        if isinstance(output, Path | str):
            try:
                self._file: BinaryIO = open(output, "wb")  # noqa: SIM115 - closed by finish()
            except OSError as err:
                raise InvalidInputError(f"cannot create recording {output}: {err}") from err
            self._own = True
            self.path = str(output)
        else:
            self._file, self._own, self.path = output, False, getattr(output, "name", "<stream>")
        if compression not in _COMPRESSION:
            raise InvalidInputError(f"compression {compression!r}; expected one of "
                                    f"{sorted(_COMPRESSION)}")
        self._mcap = Writer(self._file, chunk_size=chunk_size,
                            compression=_COMPRESSION[compression])
        self._mcap.start(profile="", library=f"bridgenav {__version__}; mcap {mcap.__version__}")
        self.foxglove = foxglove
        self.cloud_max_points = cloud_max_points
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._converters: dict[str, FoxgloveConverter] = {}
        self.by_key: Counter[str] = Counter()
        self.messages = self.foxglove_messages = self.liveliness_changes = 0
        self.undecodable = self.payload_bytes = 0
        self._finished = False

    # -- channels ----------------------------------------------------------------------
    def _schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._schemas[name] = self._mcap.register_schema(name, encoding, data)
        return sid

    def _channel(self, topic: str, tag: str, encoding: str, schema_id: int,
                 metadata: dict[str, str]) -> int:
        cid = self._channels.get((topic, tag))
        if cid is None:
            cid = self._channels[(topic, tag)] = self._mcap.register_channel(
                topic, encoding, schema_id, metadata)
            log.info("recording %s (%s, %s)", topic, tag, encoding)
        return cid

    def _raw_channel(self, key: str, kind: str | None) -> int:
        cid = self._channels.get((key, kind or "unknown"))
        if cid is not None:
            return cid
        if kind is None:
            return self._channel(key, "unknown", RAW_ENCODING, 0, {"kind": "unknown"})
        sid = self._schemas.get(schema_name(kind))
        if sid is None:  # the JSON schema is costly to build (ms): once per kind
            sid = self._schema(schema_name(kind), "jsonschema",
                               json.dumps(KINDS[kind].model_json_schema()).encode())
        return self._channel(key, kind, RAW_ENCODING, sid,
                             {"kind": kind, "schema_version": str(SCHEMA_VERSION)})

    # -- writing -----------------------------------------------------------------------
    def write_message(self, key: str, data: bytes, receipt_ns: int) -> None:
        """Write one received message (its bytes as they are) and its Foxglove views."""
        try:
            msg = decode(data)
        except CodecError:
            msg = None
        kind = None if msg is None else str(msg.kind)  # type: ignore[attr-defined]
        channel = self._raw_channel(key, kind)
        stamp = receipt_ns if msg is None else msg.header.stamp_ns
        seq = 0 if msg is None else msg.header.seq
        self._mcap.add_message(channel, log_time=receipt_ns, data=data, publish_time=stamp,
                               sequence=seq & 0xFFFFFFFF)
        self.messages += 1
        self.by_key[key] += 1
        self.payload_bytes += len(data)
        if msg is None:
            self.undecodable += 1
            return
        if self.foxglove:
            conv = self._converter(key)
            if conv is not None:
                for out in conv.convert(key, msg):
                    self._foxglove(out.topic, out.message, receipt_ns, out.stamp_ns)

    def write_liveliness(self, key: str, alive: bool, receipt_ns: int) -> None:
        """Write one liveliness change of token ``key`` (and its log line)."""
        sid = self._schema("bridgenav.Liveliness", "jsonschema", _LIVELINESS_SCHEMA)
        channel = self._channel(key, "liveliness", LIVELINESS_ENCODING, sid,
                                {"kind": "liveliness"})
        self._mcap.add_message(channel, log_time=receipt_ns, publish_time=receipt_ns,
                               data=json.dumps({"alive": alive}).encode())
        self.liveliness_changes += 1
        if self.foxglove:
            conv = self._converter(key)
            if conv is not None:
                for out in conv.liveliness(key, alive, receipt_ns):
                    self._foxglove(out.topic, out.message, receipt_ns, out.stamp_ns)

    def _foxglove(self, topic: str, message: Any, log_ns: int, stamp_ns: int) -> None:
        schema = type(message).get_schema()
        sid = self._schema(schema.name, schema.encoding, bytes(schema.data))
        channel = self._channel(topic, schema.name, schema.encoding, sid, {})
        self._mcap.add_message(channel, log_time=log_ns, data=message.encode(),
                               publish_time=stamp_ns)
        self.foxglove_messages += 1

    def _converter(self, key: str) -> FoxgloveConverter | None:
        parts = key.split("/")
        if len(parts) < 3 or parts[0] != keys.ROOT:
            return None
        conv = self._converters.get(parts[1])
        if conv is None:
            try:
                conv = self._converters[parts[1]] = FoxgloveConverter(
                    parts[1], cloud_max_points=self.cloud_max_points)
            except InvalidInputError:
                return None
        return conv

    def flush(self) -> None:
        """Finish the open chunk and flush the file (what a hard kill cannot lose)."""
        self._mcap.flush()

    def finish(self) -> None:
        """Write the summary (schemas, channels, statistics, indexes) and close the file."""
        if self._finished:
            return
        self._finished = True
        self._mcap.finish()
        self._file.flush()
        if self._own:
            self._file.close()


class Recorder:
    """The Zenoh side of a recording: callbacks that queue, one thread that writes.

    Parameters
    ----------
    writer : where the messages go.
    flush_s : the writer flushes (a chunk boundary) at least this often (wall seconds).
    clock : the stack's clock, which stamps each message's receipt (its MCAP ``log_time``,
        on the same clock as its ``publish_time``, the message's own stamp).
    """

    def __init__(self, writer: RecordingWriter, *, flush_s: float = 1.0,
                 clock: Clock | None = None) -> None:
        self.writer = writer
        self.flush_s = flush_s
        self.clock = clock or Clock()
        self._queue: queue.SimpleQueue[tuple[str, Any, int, int] | None] = queue.SimpleQueue()
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="bridgenav-recorder",
                                        daemon=True)
        self._max_lag_ns = self._sum_lag_ns = self._lagged = 0
        self._max_queue = 0
        self._first_ns: int | None = None
        self._pumps: list[threading.Thread] = []
        self._error: BaseException | None = None
        self._thread.start()

    # -- receiving (light: stamp, queue) ------------------------------------------------
    def receive(self, subscriber: zenoh.Subscriber[Any]) -> threading.Thread:
        """Start the thread that moves samples from ``subscriber`` (a FIFO channel, filled by
        Zenoh without the GIL, so a busy writer never stalls Zenoh's receive thread) to the
        writer's queue, stamping their receipt; it ends when the subscriber is undeclared."""
        def pump() -> None:
            try:
                for sample in subscriber:
                    if sample.kind == zenoh.SampleKind.PUT and not self._closed.is_set():
                        self._queue.put((str(sample.key_expr), sample.payload,
                                         self.clock.now_ns(), time.monotonic_ns()))
            except zenoh.ZError:  # the session closed under us: stopping
                return

        thread = threading.Thread(target=pump, name="bridgenav-recorder-rx", daemon=True)
        thread.start()
        self._pumps.append(thread)
        return thread

    def on_token(self, sample: zenoh.Sample) -> None:
        if self._closed.is_set():
            return
        self._queue.put((str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT,
                         self.clock.now_ns(), time.monotonic_ns()))

    # -- the writer thread -------------------------------------------------------------
    def _loop(self) -> None:
        next_flush = time.monotonic() + self.flush_s
        try:
            while True:
                try:
                    item = self._queue.get(timeout=max(next_flush - time.monotonic(), 0.001))
                except queue.Empty:
                    item = ()  # type: ignore[assignment]
                if item is None:
                    return
                if item:
                    self._max_queue = max(self._max_queue, self._queue.qsize() + 1)
                    key, payload, receipt_ns, mono_ns = item
                    if self._first_ns is None:
                        self._first_ns = mono_ns
                    if isinstance(payload, bool):
                        self.writer.write_liveliness(key, payload, receipt_ns)
                    else:
                        self.writer.write_message(key, payload.to_bytes(), receipt_ns)
                    lag = time.monotonic_ns() - mono_ns
                    self._max_lag_ns = max(self._max_lag_ns, lag)
                    self._sum_lag_ns += lag
                    self._lagged += 1
                if time.monotonic() >= next_flush:
                    self.writer.flush()
                    next_flush = time.monotonic() + self.flush_s
        except BaseException as err:  # reported by close(); the file keeps what was flushed
            self._error = err

    def close(self) -> RecordingStats:
        """Stop taking samples, write what is queued, finish the file; the statistics.

        Raises whatever the writer thread raised (a full disk, for instance).
        """
        for pump in self._pumps:  # their subscribers are undeclared: they end
            pump.join(5.0)
        self._closed.set()
        self._queue.put(None)
        self._thread.join()
        if self._error is not None:
            raise self._error
        self.writer.finish()
        w = self.writer
        end = time.monotonic_ns()
        size = Path(w.path).stat().st_size if Path(w.path).is_file() else 0
        return RecordingStats(
            path=w.path, messages=w.messages, foxglove_messages=w.foxglove_messages,
            liveliness_changes=w.liveliness_changes, undecodable=w.undecodable,
            payload_bytes=w.payload_bytes, file_bytes=size,
            duration_s=0.0 if self._first_ns is None else (end - self._first_ns) / 1e9,
            max_lag_s=self._max_lag_ns / 1e9,
            mean_lag_s=self._sum_lag_ns / max(self._lagged, 1) / 1e9,
            max_queue=self._max_queue, by_key=dict(w.by_key),
        )


def key_expr(text: str) -> zenoh.KeyExpr:
    """``text`` as a Zenoh key expression.

    Raises
    ------
    InvalidInputError : it is not a valid key expression.
    """
    try:
        return zenoh.KeyExpr(text)
    except zenoh.ZError as err:
        raise InvalidInputError(f"{text!r} is not a Zenoh key expression: {err}") from err


def run(settings: RecorderSettings) -> RecordingStats | None:
    """Record until SIGTERM/SIGINT or ``settings.duration_s``; the statistics (also logged)."""
    key_expr(settings.keys)  # an invalid expression is an error before the file is created
    writer = RecordingWriter(settings.out, foxglove=settings.foxglove,
                             chunk_size=settings.chunk_size_bytes,
                             compression=settings.compression,
                             cloud_max_points=settings.foxglove_cloud_points or None)
    recorder = Recorder(writer, flush_s=settings.flush_s, clock=Clock(settings.clock))
    stats = None
    try:
        with runner.service(settings) as svc:
            samples = svc.session.declare_subscriber(
                settings.keys, zenoh.handlers.FifoChannel(_FIFO_CAPACITY))
            recorder.receive(samples)
            subs = [samples, svc.session.liveliness().declare_subscriber(
                settings.keys, recorder.on_token, history=True)]
            svc.ready()
            svc.log.info("recording %s into %s", settings.keys, settings.out)
            if svc.wait(settings.duration_s):
                svc.log.info("stop requested")
            for sub in subs:
                with contextlib.suppress(zenoh.ZError):
                    sub.undeclare()
    finally:
        stats = recorder.close()
        runner.log.info(
            "recorded %d messages on %d keys (%d Foxglove, %d liveliness changes, %d "
            "undecodable) into %s: %.1f MB, max lag %.3f s, mean lag %.4f s",
            stats.messages, len(stats.by_key), stats.foxglove_messages,
            stats.liveliness_changes, stats.undecodable, stats.path, stats.file_bytes / 1e6,
            stats.max_lag_s, stats.mean_lag_s)
    return stats


# ---------------------------------------------------------------------------------------
# Reading (also a file whose recorder was killed) and recovery
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RecordedMessage:
    """One message of a recording, with its channel and schema (None: schemaless)."""

    channel: Channel
    schema: Schema | None
    message: Message


@dataclass
class Recording:
    """The result of :func:`iter_recording` once iterated: was the file cut short?"""

    truncated: bool = False
    error: str = ""


def iter_recording(path: Path | str, recording: Recording | None = None
                   ) -> Iterator[RecordedMessage]:
    """Every message of a recording in file order (the order the recorder received them).

    A file without its summary (the recorder was killed) is read up to its last complete
    record: ``recording.truncated`` is then set and ``recording.error`` says where it
    stopped (an empty file is a recording cut before its first record).

    Raises
    ------
    InvalidInputError : the file cannot be opened or is not an MCAP file.
    """
    state = recording if recording is not None else Recording()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed below, also on an early stop
    except OSError as err:
        raise InvalidInputError(f"cannot open recording {path}: {err}") from err
    with f:
        records = StreamReader(f).records
        started = False  # the header record was read: an MCAP file, however short
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except (McapError, ValueError, EOFError, struct.error) as err:
                if not started and not isinstance(err, EndOfFile):  # a cut before any record
                    raise InvalidInputError(f"{path} is not a readable MCAP file: "
                                            f"{type(err).__name__}: {err}") from err
                state.truncated, state.error = True, f"{type(err).__name__}: {err}"
                return
            started = True
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                ch = channels.get(record.channel_id)
                if ch is not None:
                    yield RecordedMessage(ch, schemas.get(ch.schema_id), record)


def recover(src: Path | str, dst: Path | str, *,
            compression: Literal["zstd", "lz4", "none"] = "zstd") -> tuple[int, bool]:
    """Rewrite the readable part of a recording as a finished file (summary and indexes).

    Returns the number of messages written and whether ``src`` was truncated.

    Raises
    ------
    InvalidInputError : ``src`` is not an MCAP file, or ``dst`` cannot be created.
    """
    state = Recording()
    try:
        out = open(dst, "wb")  # noqa: SIM115 - closed below
    except OSError as err:
        raise InvalidInputError(f"cannot create {dst}: {err}") from err
    with out:
        w = Writer(out, compression=_COMPRESSION[compression])
        w.start(profile="", library=f"bridgenav {__version__} recover; mcap {mcap.__version__}")
        sids: dict[int, int] = {}
        cids: dict[int, int] = {}
        n = 0
        for rec in iter_recording(src, state):
            ch = rec.channel
            if ch.id not in cids:
                sid = 0
                if rec.schema is not None:
                    if rec.schema.id not in sids:
                        sids[rec.schema.id] = w.register_schema(
                            rec.schema.name, rec.schema.encoding, rec.schema.data)
                    sid = sids[rec.schema.id]
                cids[ch.id] = w.register_channel(ch.topic, ch.message_encoding, sid,
                                                 dict(ch.metadata))
            m = rec.message
            w.add_message(cids[ch.id], log_time=m.log_time, data=m.data,
                          publish_time=m.publish_time, sequence=m.sequence)
            n += 1
        w.finish()
    return n, state.truncated
