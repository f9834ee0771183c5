"""The live view (services/view.py, ``bridgenav view``): a Foxglove WebSocket client sees
every channel advertised, and a subscribed channel delivers messages that validate against
their advertised schema while a stack runs.

The client offers the subprotocols the Foxglove app offers: foxglove-sdk 0.30's server
accepts only ``foxglove.sdk.v1`` (it answers HTTP 400 to ``foxglove.websocket.v1`` alone,
measured), whose messages are framed as in the ``foxglove.websocket.v1`` specification
(JSON ``serverInfo``/``advertise``/``subscribe``; binary message data: opcode 1, uint32
subscription id, uint64 log time, payload)."""

from __future__ import annotations

import base64
import json
import socket
import struct
import time
from pathlib import Path

import pytest
from _foxglove_schema import validate

from bridgenav.msgs import Header, MissionGoalMsg, encode, keys
from bridgenav.msgs.foxglove import FoxgloveConverter
from bridgenav.services.launcher import Stack, free_door

RID = "ara1"
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _connect(url: str, timeout_s: float):
    from websockets.sync.client import connect

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return connect(url, subprotocols=SUBPROTOCOLS, max_size=None, open_timeout=5)
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


REPO = Path(__file__).resolve().parents[1]


class TestLayout:
    def test_the_committed_layout_is_the_generated_one(self, tmp_path: Path) -> None:
        from typer.testing import CliRunner

        from bridgenav.cli import app

        out = tmp_path / "layout.json"
        result = CliRunner().invoke(app, ["view", "--write-layout", str(out)])
        assert result.exit_code == 0, result.output
        committed = REPO / "deploy" / "foxglove" / "bridgenav-layout.json"
        assert json.loads(out.read_text()) == json.loads(committed.read_text())

    def test_it_shows_the_structure_path_robot_speeds_and_log(self) -> None:
        from bridgenav.services.view import layout

        text = layout("ara2").to_json()
        doc = json.loads(text)
        panels = _panels(doc["content"])
        by_type = {p["panelType"]: p for p in panels}
        assert set(by_type) == {"ThreeDee", "Plot", "Log"}
        topics = set(by_type["ThreeDee"]["config"]["topics"])
        channels = set(FoxgloveConverter("ara2").channels())
        assert {"/ara2/structure", "/ara2/path", "/ara2/pose", "/ara2/route"} <= topics
        assert topics <= channels
        series = [p["value"] for p in by_type["Plot"]["config"]["paths"]]
        assert "/ara2/odometry.linear_velocity.x" in series
        assert "/ara2/odometry.angular_velocity.z" in series
        assert by_type["Log"]["config"]["topicToRender"] == "/ara2/log"


def _panels(node: dict) -> list[dict]:
    if node.get("type") == "panel":
        return [node]
    return [p for item in node.get("items", []) for p in _panels(item["content"])]


@pytest.mark.integration
def test_channels_are_advertised_and_deliver_valid_messages(tmp_path: Path) -> None:
    pytest.importorskip("websockets")
    port = _free_port()
    with Stack(tmp_path, door=free_door()) as stack:
        stack.start("hub")
        stack.start("view", port=port)
        stack.start("sim_robot", shape="L", cloud_rate_hz=0.0)
        stack.wait_live(["hub", "view", "sim_robot"], timeout_s=60)
        with _connect(f"ws://127.0.0.1:{port}", 30) as ws:
            assert ws.subprotocol in SUBPROTOCOLS
            info = json.loads(ws.recv(timeout=10))
            assert info["op"] == "serverInfo"
            channels: dict[str, dict] = {}
            expected = set(FoxgloveConverter(RID).channels())
            deadline = time.monotonic() + 20
            while set(channels) != expected and time.monotonic() < deadline:
                msg = ws.recv(timeout=max(deadline - time.monotonic(), 0.1))
                if isinstance(msg, str) and json.loads(msg)["op"] == "advertise":
                    channels |= {c["topic"]: c for c in json.loads(msg)["channels"]}
            assert set(channels) == expected
            assert all(c["encoding"] == "protobuf" for c in channels.values())
            wanted = {1: channels["/tf"], 2: channels["/ara1/cloud"]}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": sid, "channelId": c["id"]} for sid, c in wanted.items()]}))
            stack.observer().session.put(keys.goal(RID), encode(MissionGoalMsg(
                header=Header.now("map"), goal_id=1, start=0, request_frame=True)))
            got: dict[int, list] = {1: [], 2: []}
            deadline = time.monotonic() + 60
            while (len(got[1]) < 5 or not got[2]) and time.monotonic() < deadline:
                msg = ws.recv(timeout=max(deadline - time.monotonic(), 0.1))
                if isinstance(msg, str):
                    continue
                opcode, sid, log_ns = struct.unpack_from("<BIQ", msg)
                assert opcode == 1 and sid in wanted
                c = wanted[sid]
                got[sid].append(validate(c["schemaName"], c["schemaEncoding"],
                                         base64.b64decode(c["schema"]), msg[13:]))
                assert abs(log_ns - time.time_ns()) < 60e9
    assert len(got[1]) >= 5, "no transforms arrived"
    frames = {(t.parent_frame_id, t.child_frame_id) for t in got[1]}
    assert ("odom", "base_link") in frames
    (cloud, *_) = got[2]
    assert cloud.point_stride == 12 and len(cloud.data) // 12 > 1000
