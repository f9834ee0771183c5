"""A recorded demo mission (``bridgenav demo --record``): the file opens with the mcap reader,
every bridgenav message in it decodes with the project's codec, every Foxglove-schema
message validates against its schema, and its count per key equals what an independent
subscriber received in the same run (exactly for the keys published with BLOCK congestion
control; within 1 % for the DROP keys, which Zenoh may drop on one subscriber's link).

The independent subscriber is a client of the demo's door, opened before the demo starts
its services (it connects as soon as the hub listens, and checks, when subscribed, that no
service was live yet); the demo starts the recorder before the services and stops it after
them, so both saw the same messages.

The run is the ``recorded_demo`` fixture (``conftest.py``), which ``test_demo.py`` also
judges as its full T mission: one demo mission serves both.
"""

from __future__ import annotations

from collections import Counter

import pytest
import zenoh
from _foxglove_schema import validate
from mcap.reader import make_reader

from bridgenav.msgs import decode, keys
from bridgenav.services.recorder import LIVELINESS_ENCODING, RAW_ENCODING, iter_recording
from bridgenav.services.runner import QOS

RID = "ara1"


@pytest.mark.integration
@pytest.mark.mission
class TestRecordedDemo:
    def test_the_recorder_and_the_counter_saw_the_mission_from_its_start(
            self, recorded_demo) -> None:
        counter = recorded_demo["counter"]
        assert counter.error is None, counter.error
        early = {k for k in counter.alive_when_subscribed or set()
                 if keys.parse_health(k)[1] not in ("hub", "recorder")}
        assert not early, f"the counter subscribed after {early} were live"
        report = recorded_demo["report"]
        assert report["mission"]["state"] in ("done", "failed"), recorded_demo["progress"]
        assert "recording into" in recorded_demo["progress"]
        assert report["recording"]["exit_code"] == 0, report["recording"]

    def test_the_file_opens_and_is_finished(self, recorded_demo) -> None:
        with recorded_demo["path"].open("rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None and summary.chunk_indexes
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        topics = {c.topic for c in summary.channels.values()}
        # what every mission publishes, however it ends (how far it got depends on the
        # machine's load; the counts test compares every key either subscriber saw)
        for topic in ("sensor/cloud", "perception/structure", "mission/goal",
                      "mission/status"):
            assert f"bridgenav/{RID}/{topic}" in topics
        assert {"/ara1/structure", "/ara1/cloud", "/tf", "/ara1/log"} <= topics

    def test_every_message_decodes_or_validates(self, recorded_demo) -> None:
        kinds: Counter[str] = Counter()
        for rec in iter_recording(recorded_demo["path"]):
            enc = rec.channel.message_encoding
            if enc == RAW_ENCODING:
                msg = decode(rec.message.data)
                assert msg.kind == rec.channel.metadata["kind"]
                assert rec.message.publish_time == msg.header.stamp_ns
                kinds[msg.kind] += 1
            elif enc == "protobuf":
                validate(rec.schema.name, rec.schema.encoding, rec.schema.data,
                         rec.message.data)
                kinds[rec.schema.name] += 1
            else:
                assert enc == LIVELINESS_ENCODING
        assert kinds["point_cloud"] >= 1 and kinds["foxglove.PointCloud"] == kinds["point_cloud"]
        assert kinds["foxglove.SceneUpdate"] >= 1

    def test_counts_per_key_match_the_independent_subscriber(self, recorded_demo) -> None:
        kinds: dict[str, str] = {}
        recorded: Counter[str] = Counter()
        for r in iter_recording(recorded_demo["path"]):
            if r.channel.message_encoding == RAW_ENCODING:
                recorded[r.channel.topic] += 1
                kinds[r.channel.topic] = r.channel.metadata["kind"]
        seen = recorded_demo["counter"].snapshot()
        assert set(recorded) == set(seen)
        assert sum(recorded.values()) > 1000
        lossless = {k for k in recorded
                    if QOS[kinds[k]].congestion_control == zenoh.CongestionControl.BLOCK}
        assert {k: recorded[k] for k in lossless} == {k: seen[k] for k in lossless}
        # DROP keys (poses, commands, events: the newest matters, a stale one is dropped
        # rather than queued) may lose a message on one subscriber's link and not on the
        # other's when a process is starved of CPU; so they match within 1 %.
        for k in set(recorded) - lossless:
            assert abs(recorded[k] - seen[k]) <= max(1, 0.01 * seen[k]), (k, recorded[k],
                                                                           seen[k])


def test_demo_record_option_is_on_the_command_line() -> None:
    from typer.testing import CliRunner

    from bridgenav.cli import app

    result = CliRunner().invoke(app, ["demo", "--help"])
    assert "--record" in result.output
