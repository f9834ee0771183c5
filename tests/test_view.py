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
from bridgenav.services.demo import Stack, free_door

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
