"""The recorder (services/recorder.py, ``bridgenav record``): what an MCAP recording holds,
that signals finish it, and that a hard-killed recorder leaves a recoverable file."""

from __future__ import annotations

import io
import json
import signal
import time
from pathlib import Path

import pytest
from _foxglove_schema import validate
from mcap.reader import make_reader
from test_msgs import SAMPLES

from bridgenav.msgs import decode, encode, keys
from bridgenav.services.recorder import (
    LIVELINESS_ENCODING,
    RAW_ENCODING,
    Recording,
    RecordingWriter,
    iter_recording,
    recover,
    schema_name,
)

RID = "ara1"
_KEY_OF_KIND = {kind: f"bridgenav/{RID}/{topic}" for topic, kind in reversed(keys.TOPICS.items())}


def key_of(msg) -> str:
    """The key a sample message is published on (the first topic of its kind)."""
    if msg.kind == "robot_pose" and msg.header.frame_id == "odom":
        return keys.odom(RID)
    if msg.kind == "error_event":
        return keys.events(RID, "perception")
    return _KEY_OF_KIND[msg.kind]


def _write_samples(path: Path, **kw) -> list[tuple[str, bytes, int]]:
    w = RecordingWriter(path, **kw)
    sent = []
    for i, m in enumerate(SAMPLES):
        item = (key_of(m), encode(m), 1_800_000_000_000_000_000 + i * 1000)
        w.write_message(*item)
        sent.append(item)
    w.write_message(f"bridgenav/{RID}/not/a/frame", b"\x00junk", 1_800_000_000_000_099_000)
    w.write_liveliness(keys.health(RID, "perception"), True, 1_800_000_000_000_100_000)
    w.write_liveliness(keys.health(RID, "perception"), False, 1_800_000_000_000_200_000)
    w.finish()
    return sent


class TestRecordingWriter:
    def test_every_message_losslessly_on_a_channel_per_key(self, tmp_path: Path) -> None:
        path = tmp_path / "r.mcap"
        sent = _write_samples(path)
        with path.open("rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            assert summary is not None and summary.chunk_indexes
            assert all(c.compression == "zstd" for c in summary.chunk_indexes)
            raw = [(ch, sc, m) for sc, ch, m in reader.iter_messages(log_time_order=False)
                   if ch.message_encoding == RAW_ENCODING]
        decodable = [r for r in raw if r[0].metadata["kind"] != "unknown"]
        assert [(ch.topic, m.data, m.log_time) for ch, _, m in decodable] == sent
        for (ch, sc, m), original in zip(decodable, SAMPLES, strict=True):
            assert decode(m.data) == original
            assert m.publish_time == original.header.stamp_ns
            assert m.sequence == original.header.seq
            assert ch.metadata == {"kind": original.kind, "schema_version": "1"}
            assert sc.name == schema_name(original.kind)
            assert sc.encoding == "jsonschema"
            assert json.loads(sc.data)["title"] == type(original).__name__
        (junk,) = [r for r in raw if r[0].metadata["kind"] == "unknown"]
        assert junk[1] is None and junk[2].data == b"\x00junk"

    def test_one_channel_per_key_and_kind(self, tmp_path: Path) -> None:
        path = tmp_path / "r.mcap"
        _write_samples(path)
        with path.open("rb") as f:
            summary = make_reader(f).get_summary()
        raw = [c for c in summary.channels.values() if c.message_encoding == RAW_ENCODING]
        assert len({(c.topic, c.metadata["kind"]) for c in raw}) == len(raw)
        goal_channels = [c for c in raw if c.topic == keys.goal(RID)]
        assert len(goal_channels) == 1  # two goals, one channel
        assert summary.statistics.channel_message_counts[goal_channels[0].id] == 2

    def test_liveliness_changes(self, tmp_path: Path) -> None:
        path = tmp_path / "r.mcap"
        _write_samples(path)
        live = [(r.channel.topic, json.loads(r.message.data)) for r in iter_recording(path)
                if r.channel.message_encoding == LIVELINESS_ENCODING]
        assert live == [(keys.health(RID, "perception"), {"alive": True}),
                        (keys.health(RID, "perception"), {"alive": False})]

    def test_every_foxglove_message_validates(self, tmp_path: Path) -> None:
        path = tmp_path / "r.mcap"
        _write_samples(path)
        fox = [r for r in iter_recording(path) if r.channel.message_encoding == "protobuf"]
        topics = {r.channel.topic for r in fox}
        assert {"/ara1/cloud", "/ara1/structure", "/ara1/route", "/ara1/log", "/tf"} <= topics
        for r in fox:
            validate(r.schema.name, r.schema.encoding, r.schema.data, r.message.data)
        logs = [validate(r.schema.name, r.schema.encoding, r.schema.data, r.message.data)
                for r in fox if r.channel.topic == "/ara1/log"]
        assert any("perception is gone" in m.message for m in logs)

    @pytest.mark.parametrize("compression", ["none", "lz4", "zstd"])
    def test_compression(self, tmp_path: Path, compression: str) -> None:
        if compression == "lz4":
            pytest.importorskip("lz4")
        path = tmp_path / "r.mcap"
        sent = _write_samples(path, compression=compression, foxglove=False)
        got = [r.message.data for r in iter_recording(path)
               if r.channel.message_encoding == RAW_ENCODING and r.schema is not None]
        assert got == [s[1] for s in sent]

    def test_bad_arguments(self, tmp_path: Path) -> None:
        from bridgenav.errors import InvalidInputError
        from bridgenav.services.recorder import key_expr

        with pytest.raises(InvalidInputError, match="not a Zenoh key expression"):
            key_expr("bridgenav//x")
        assert str(key_expr("bridgenav/**")) == "bridgenav/**"

        with pytest.raises(InvalidInputError, match="compression"):
            RecordingWriter(io.BytesIO(), compression="gzip")
        with pytest.raises(InvalidInputError, match="cannot create"):
            RecordingWriter(tmp_path / "no" / "such" / "dir.mcap")


class TestTruncatedFiles:
    def test_a_cut_file_reads_up_to_its_last_complete_chunk(self, tmp_path: Path) -> None:
        full = tmp_path / "full.mcap"
        w = RecordingWriter(full, foxglove=False, chunk_size=4096)
        for i in range(300):
            w.write_message(keys.pose(RID), encode(SAMPLES[2]), 10**18 + i)
            if i % 50 == 49:
                w.flush()
        flushed = full.stat().st_size
        w.write_message(keys.pose(RID), encode(SAMPLES[2]), 10**18 + 300)
        w.finish()
        cut = tmp_path / "cut.mcap"
        cut.write_bytes(full.read_bytes()[:flushed + 7])  # the flushed part + a torn record
        state = Recording()
        n = sum(1 for _ in iter_recording(cut, state))
        assert state.truncated and state.error
        assert n == 300
        fixed = tmp_path / "fixed.mcap"
        assert recover(cut, fixed) == (300, True)
        with fixed.open("rb") as f:
            assert make_reader(f).get_summary().statistics.message_count == 300

    def test_not_an_mcap_file(self, tmp_path: Path) -> None:
        from bridgenav.errors import InvalidInputError

        bad = tmp_path / "bad.mcap"
        bad.write_bytes(b"not an mcap file at all")
        with pytest.raises(InvalidInputError, match="not a readable MCAP"):
            list(iter_recording(bad))


# ---------------------------------------------------------------------------------------
# The recorder process
# ---------------------------------------------------------------------------------------


def _start_recorder(launch, bridgenav_cmd, hub, out: Path, *extra: str):
    return launch([*bridgenav_cmd, "record", str(out), "--connect", hub.endpoint, *extra],
                  name="recorder")


@pytest.mark.integration
class TestRecorderProcess:
    def test_sigterm_finishes_the_file(self, tmp_path, launch, bridgenav_cmd, hub, open_session,
                                       tokens) -> None:
        out = tmp_path / "r.mcap"
        proc = _start_recorder(launch, bridgenav_cmd, hub, out)
        session = open_session(connect=[hub.endpoint])
        watch = tokens(session)
        assert watch.wait_present(keys.health(RID, "recorder"), 60), proc.stderr()
        token = session.liveliness().declare_token(keys.health(RID, "tester"))
        pub = session.declare_publisher(keys.pose(RID))
        for m in [SAMPLES[2]] * 20:
            pub.put(encode(m))
        session.put(keys.status(RID), encode(SAMPLES[10]))
        token.undeclare()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # the recorder writes a liveliness change last
            if proc.alive() and out.exists() and sum(
                    r.channel.topic == keys.health(RID, "tester")
                    for r in iter_recording(out, Recording())) == 2:
                break
            time.sleep(0.1)
        proc.signal(signal.SIGTERM)
        assert proc.wait(30) == 0, proc.stderr()
        with out.open("rb") as f:
            summary = make_reader(f).get_summary()
        counts = {summary.channels[c].topic: n
                  for c, n in summary.statistics.channel_message_counts.items()
                  if summary.channels[c].message_encoding == RAW_ENCODING}
        assert counts == {keys.pose(RID): 20, keys.status(RID): 1}
        assert "recorded 21 messages on 2 keys" in proc.stderr()

    def test_duration_stops_it(self, tmp_path, launch, bridgenav_cmd, hub) -> None:
        out = tmp_path / "r.mcap"
        proc = _start_recorder(launch, bridgenav_cmd, hub, out, "--duration", "2")
        assert proc.wait(60) == 0, proc.stderr()
        with out.open("rb") as f:
            assert make_reader(f).get_summary() is not None

    def test_a_hard_killed_recorder_leaves_a_recoverable_file(
            self, tmp_path, launch, bridgenav_cmd, hub, open_session, tokens) -> None:
        out = tmp_path / "r.mcap"
        proc = _start_recorder(launch, bridgenav_cmd, hub, out)
        session = open_session(connect=[hub.endpoint])
        assert tokens(session).wait_present(keys.health(RID, "recorder"), 60), proc.stderr()
        pub = session.declare_publisher(keys.pose(RID))
        for _ in range(100):
            pub.put(encode(SAMPLES[2]))

        def flushed() -> int:
            return sum(r.channel.topic == keys.pose(RID) for r in iter_recording(out))

        deadline = time.monotonic() + 30  # the recorder flushes every second
        while flushed() < 100 and time.monotonic() < deadline:
            time.sleep(0.1)
        proc.signal(signal.SIGKILL)
        proc.wait(10)
        state = Recording()
        assert sum(r.channel.topic == keys.pose(RID) for r in iter_recording(out, state)) == 100
        assert state.truncated
        fixed = tmp_path / "fixed.mcap"
        done = launch([*bridgenav_cmd, "recover", str(out), str(fixed)], name="recover")
        assert done.wait(60) == 0, done.stderr()
        with fixed.open("rb") as f:
            summary = make_reader(f).get_summary()
        poses = [c for c in summary.channels.values() if c.topic == keys.pose(RID)]
        assert summary.statistics.channel_message_counts[poses[0].id] == 100
