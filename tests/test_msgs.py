"""Message models and the codec: round trips, validation, and every way bytes can be bad."""

from __future__ import annotations

import doctest
import importlib
import json
import random
import struct
import zlib

import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from bridgenav.msgs import (
    KINDS,
    MESSAGE_ADAPTER,
    BarCoverageMsg,
    ClusterMsg,
    CodecError,
    ControlProgressMsg,
    ErrorEventMsg,
    GraphEdgeMsg,
    GraphVertexMsg,
    Header,
    LocalizationStatusMsg,
    MissionGoalMsg,
    MissionState,
    MissionStatusMsg,
    PathMsg,
    PointCloudMsg,
    Pose2DMsg,
    RigidTransformMsg,
    RobotPoseMsg,
    RouteMsg,
    SteelMapMsg,
    StructureDiagnosticsMsg,
    StructureMsg,
    TrajectoryMsg,
    VelocityCommandMsg,
    decode,
    encode,
    peek_kind,
)
from bridgenav.structure_graph import StructureGraph
from bridgenav.transform import Transform

RNG_SEED = 7


def _h(frame: str, seq: int = 3) -> Header:
    return Header(stamp_ns=1_700_000_000_000_000_000, frame_id=frame, seq=seq)


def _cloud(n: int = 100, seed: int = RNG_SEED) -> PointCloudMsg:
    pts = np.random.default_rng(seed).normal(size=(n, 3)).astype(np.float32)
    return PointCloudMsg(
        header=_h("camera"), points=pts, robot_pose=Pose2DMsg(x_m=1.0, y_m=-2.0, yaw_rad=0.3),
        base_z_m=0.05,
        camera_extrinsic=RigidTransformMsg.from_transform(
            Transform.from_xyz_rpy([0.2, 0.0, 0.4], [0.0, 0.6, 0.0])),
    )


def _structure() -> StructureMsg:
    graph = StructureGraph.from_edges({0: (0.0, 0.0), 1: (2.0, 0.0), 2: (2.0, 1.5)},
                                      [(0, 1), (1, 2)], kind="end")
    return StructureMsg(
        header=_h("map"),
        clusters=(
            ClusterMsg(id=0, kind="bar", polygon=[[0, -0.3], [2, -0.3], [2, 0.3], [0, 0.3]]),
            ClusterMsg(id=1, kind="junction", polygon=[[1.7, -0.3], [2.3, -0.3], [2.3, 0.3]]),
        ),
        **StructureMsg.graph_fields(graph),
        diagnostics=StructureDiagnosticsMsg(n_points=1234, duration_s=0.25,
                                         values={"chosen_k": 3.0, "r_score.k3": 0.91},
                                         warnings=("sparse cluster 4",)),
    )


def _samples() -> list:
    rng = np.random.default_rng(RNG_SEED)
    traj = np.column_stack([np.linspace(0, 5, 251), rng.normal(size=(251, 5))])
    return [
        _cloud(),
        _cloud(0),
        RobotPoseMsg(header=_h("map"), x_m=1.0, y_m=2.0, yaw_rad=-3.1, v_mps=0.2, omega_radps=0.1),
        _structure(),
        RouteMsg(header=_h("map"), plan_id=4, walk=(0, 1, 2, 1), edge_walk=(0, 1, 1),
              length_m=5.0, deadhead_m=1.5, method="exact"),
        PathMsg(header=_h("map"), plan_id=4, poses=rng.normal(size=(40, 3)), length_m=5.2),
        TrajectoryMsg(header=_h("map"), plan_id=4, start_ns=10, samples=traj),
        VelocityCommandMsg(header=_h("base_link"), v_mps=0.1, omega_radps=-0.2,
                        expires_ns=1_700_000_000_200_000_000, plan_id=4),
        MissionGoalMsg(header=_h("map"), goal_id=4, start=0, end=Pose2DMsg(x_m=1, y_m=2, yaw_rad=0),
                    required_edges=(0, 1), inspected_bars=(3,)),
        MissionGoalMsg(header=_h("map"), goal_id=5, start=Pose2DMsg(x_m=0, y_m=0, yaw_rad=1),
                       end=2),
        MissionStatusMsg(header=_h("map"), goal_id=4, state=MissionState.EXECUTING, progress=0.5,
                      coverage=(BarCoverageMsg(bar_id=0, inspected=True, fraction=1.0),),
                      message="driving leg 2 of 3"),
        ErrorEventMsg(header=_h("map"), service="perception", input_key="bridgenav/ara1/x",
                   error_type="CodecError", message="truncated", input_seq=9),
        ControlProgressMsg(header=_h("map"), plan_id=4, state="done", elapsed_s=31.5,
                        duration_s=31.2, max_error_m=0.012, final_error_m=0.004),
        RobotPoseMsg(header=_h("odom"), x_m=1.0, y_m=2.0, yaw_rad=0.1, v_mps=0.2),
        PointCloudMsg(**{**dict(_cloud()), "view_xy": [[0.0, -1.0], [2.0, -2.0], [2.0, 2.0],
                                                        [0.0, 1.0]]}),
        _steel_map(),
        LocalizationStatusMsg(header=_h("map"), mode="registered",
                              map_from_odom=Pose2DMsg(x_m=0.01, y_m=-0.02, yaw_rad=0.003),
                              frames_fused=12, last_registration_ns=5,
                              information=(1200.0, 3.5, 800.0), constrained=2,
                              message="along-bar offset kept from odometry"),
    ]


def _steel_map() -> SteelMapMsg:
    states = np.random.default_rng(RNG_SEED).integers(0, 3, (40, 70)).astype(np.uint8)
    return SteelMapMsg(header=_h("map"), resolution_m=0.02, origin_x_m=-1.0, origin_y_m=0.4,
                       rows=40, cols=70, cells_zlib=SteelMapMsg.compress(states),
                       frames_fused=3)


SAMPLES = _samples()


def _frame(data: bytes) -> tuple[dict, bytes, bytes, int]:
    """Split a frame into (meta, body, buffers, buffer offset) for crafting bad frames."""
    _, _, _, _, meta_len, body_len, _ = struct.unpack_from("<4sBBHIII", data)
    meta = json.loads(data[20:20 + meta_len])
    body = data[20 + meta_len:20 + meta_len + body_len]
    start = -(-(20 + meta_len + body_len) // 8) * 8
    return meta, body, data[start:], start


def _reframe(meta: dict, body: bytes, buffers: bytes, *, layout: int = 1,
             flags: int = 0) -> bytes:
    m = json.dumps(meta).encode()
    head = struct.pack("<4sBBHIII", b"BNAV", layout, flags, 0, len(m), len(body),
                       zlib.crc32(body, zlib.crc32(m)))
    n = 20 + len(m) + len(body)
    return head + m + body + bytes(-(-n // 8) * 8 - n) + buffers


class TestRoundTrip:
    @pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: f"{m.kind}")
    def test_every_kind(self, msg) -> None:
        data = encode(msg)
        assert isinstance(data, bytes)
        assert decode(data, type(msg)) == msg
        assert decode(data) == msg  # through the discriminated union
        assert peek_kind(data) == msg.kind

    def test_every_kind_is_sampled(self) -> None:
        assert {m.kind for m in SAMPLES} == set(KINDS)

    def test_arrays_are_raw_buffers_not_json(self) -> None:
        cloud = _cloud(300_000)
        data = encode(cloud)
        assert len(data) - cloud.points.nbytes < 1024
        meta, _, buffers, start = _frame(data)
        assert start % 8 == 0 and meta["arrays"][0] == ["<f4", [300_000, 3], 0, 3_600_000]
        assert buffers.startswith(cloud.points.tobytes())  # little-endian, C order, verbatim

    def test_decoded_arrays_are_readonly_views(self) -> None:
        data = encode(_cloud(1000))
        pts = decode(data, PointCloudMsg).points
        assert not pts.flags.writeable and pts.flags.c_contiguous
        assert pts.dtype == np.dtype("<f4") and pts.shape == (1000, 3)
        assert np.shares_memory(pts, np.frombuffer(data, dtype=np.uint8))  # no copy
        with pytest.raises(ValueError, match="read-only"):
            pts[0, 0] = 1.0

    def test_decode_accepts_zbytes_bytearray_memoryview(self) -> None:
        data = encode(SAMPLES[2])
        for wrapped in (zenoh.ZBytes(data), bytearray(data), memoryview(data)):
            assert decode(wrapped, RobotPoseMsg) == SAMPLES[2]

    def test_map_from_camera(self) -> None:
        cloud = _cloud(5)
        t = cloud.map_from_camera()
        expect = (Transform.from_pose2d(1.0, -2.0, 0.3, z_m=0.05)
                  @ Transform.from_xyz_rpy([0.2, 0.0, 0.4], [0.0, 0.6, 0.0]))
        np.testing.assert_allclose(t.rotation, expect.rotation)
        np.testing.assert_allclose(t.translation, expect.translation)

    def test_structure_graph_round_trip(self) -> None:
        msg = decode(encode(_structure()), StructureMsg)
        g = msg.to_graph()
        assert [e.length_m for e in g.edges] == [2.0, 1.5]
        assert StructureMsg.graph_fields(g)["edges"] == msg.edges

    def test_message_adapter_validates_python(self) -> None:
        d = SAMPLES[2].model_dump()
        assert MESSAGE_ADAPTER.validate_python(d) == SAMPLES[2]
        with pytest.raises(ValidationError, match=r"union_tag_invalid|does not match"):
            MESSAGE_ADAPTER.validate_python({**d, "kind": "nope"})

    def test_debug_json_renders_arrays_as_lists(self) -> None:
        j = json.loads(SAMPLES[5].model_dump_json())
        assert np.allclose(j["poses"], SAMPLES[5].poses)


class TestModels:
    def test_frozen(self) -> None:
        with pytest.raises(ValidationError, match="frozen"):
            SAMPLES[2].x_m = 5.0  # type: ignore[misc]

    def test_extra_field_forbidden(self) -> None:
        with pytest.raises(ValidationError, match="Extra inputs are not permitted"):
            RobotPoseMsg(header=_h("map"), x_m=0, y_m=0, yaw_rad=0, z_m=1.0)

    @pytest.mark.parametrize(("cls", "frame"), [
        (PointCloudMsg, "map"), (RobotPoseMsg, "camera"), (VelocityCommandMsg, "map"),
        (StructureMsg, "base_link"),
    ])
    def test_wrong_frame(self, cls, frame: str) -> None:
        sample = next(m for m in SAMPLES if type(m) is cls)
        d = {**sample.model_dump(), "header": {**sample.header.model_dump(), "frame_id": frame}}
        with pytest.raises(ValidationError, match=f"frame_id '{frame}' is not valid"):
            cls.model_validate(d)

    def test_header_rejects_unknown_version_and_frame(self) -> None:
        with pytest.raises(ValidationError, match="schema_version"):
            Header(stamp_ns=0, frame_id="map", schema_version=2)
        with pytest.raises(ValidationError, match="frame_id"):
            Header(stamp_ns=0, frame_id="world")
        with pytest.raises(ValidationError, match="greater than or equal"):
            Header(stamp_ns=-1, frame_id="map")

    def test_header_now(self) -> None:
        h = Header.now("map", seq=5)
        assert h.stamp_ns > 1_600_000_000 * 10**9 and h.seq == 5

    def test_points_dtype_is_cast_same_kind(self) -> None:
        cloud = PointCloudMsg.model_validate({**_cloud(3).model_dump(),
                                           "points": np.zeros((3, 3), np.float64)})
        assert cloud.points.dtype == np.float32

    def test_empty_list_is_an_empty_cloud(self) -> None:
        cloud = PointCloudMsg.model_validate({**_cloud(3).model_dump(), "points": []})
        assert cloud.points.shape == (0, 3)

    @pytest.mark.parametrize(("points", "match"), [
        (np.zeros((4, 2), np.float32), r"expected an array \(N, 3\) float32, got shape"),
        (np.zeros(4, np.float32), "got shape"),
        (np.array([["a", "b", "c"]]), "expected dtype float32"),
        ([[1, 2, 3], [4, 5]], "expected an array"),
        (np.zeros((2, 3), np.complex64), "expected dtype float32"),
    ])
    def test_bad_points(self, points, match: str) -> None:
        with pytest.raises(ValidationError, match=match):
            PointCloudMsg.model_validate({**_cloud(3).model_dump(), "points": points})

    def test_invalid_depth_pixels_travel_as_nan(self) -> None:
        pts = np.array([[0, 0, np.nan], [1, 2, 3], [np.inf, 0, 0]], np.float32)
        cloud = PointCloudMsg.model_validate({**_cloud(3).model_dump(), "points": pts})
        back = decode(encode(cloud), PointCloudMsg)
        assert back.points.tobytes() == pts.tobytes()  # bit for bit; preprocess drops them

    @pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
    def test_poses_must_be_finite(self, bad: float) -> None:
        poses = np.zeros((5000, 3))
        poses[4321, 2] = bad  # past the size where the fast sum-of-squares check applies
        with pytest.raises(ValidationError, match="NaN or Inf"):
            PathMsg(header=_h("map"), plan_id=0, poses=poses, length_m=1.0)
        with pytest.raises(ValidationError, match="NaN or Inf"):
            PathMsg(header=_h("map"), plan_id=0, poses=poses[4000:], length_m=1.0)

    def test_huge_finite_values_are_finite(self) -> None:
        poses = np.full((5000, 3), 1e300)  # the sum of squares overflows: decided exactly
        assert PathMsg(header=_h("map"), plan_id=0, poses=poses, length_m=1.0).poses[0, 0] == 1e300

    def test_arrays_are_readonly_after_validation(self) -> None:
        pts = np.zeros((3, 3), np.float32)
        cloud = PointCloudMsg.model_validate({**_cloud(3).model_dump(), "points": pts})
        assert not cloud.points.flags.writeable
        assert pts.flags.writeable  # the caller's array is left alone

    def test_non_contiguous_input_is_made_contiguous(self) -> None:
        pts = np.zeros((3, 6), np.float32)[:, ::2]
        cloud = PointCloudMsg.model_validate({**_cloud(3).model_dump(), "points": pts})
        assert cloud.points.flags.c_contiguous
        assert decode(encode(cloud), PointCloudMsg) == cloud

    def test_big_endian_input_travels_little_endian(self) -> None:
        pts = np.arange(9, dtype=">f4").reshape(3, 3)
        cloud = PointCloudMsg.model_validate({**_cloud(3).model_dump(), "points": pts})
        assert cloud.points.dtype.str == "<f4"
        np.testing.assert_array_equal(decode(encode(cloud), PointCloudMsg).points, pts)

    def test_improper_rotation(self) -> None:
        with pytest.raises(ValidationError, match="proper rotation"):
            RigidTransformMsg(rotation=np.diag([1.0, 1.0, -1.0]), translation_m=np.zeros(3))
        with pytest.raises(ValidationError, match="proper rotation"):
            RigidTransformMsg(rotation=np.eye(3) * 2, translation_m=np.zeros(3))

    def test_polygon_needs_three_vertices(self) -> None:
        with pytest.raises(ValidationError, match="at least 3 rows"):
            ClusterMsg(id=0, kind="bar", polygon=[[0, 0], [1, 0]])

    @pytest.mark.parametrize(("change", "match"), [
        ({"edges": (GraphEdgeMsg(id=0, u=0, v=9, length_m=1.0),)}, "unknown vertex"),
        ({"edges": (GraphEdgeMsg(id=0, u=0, v=1, length_m=1.0, cluster=7),)}, "unknown cluster 7"),
        ({"vertices": (GraphVertexMsg(id=0, x_m=0, y_m=0, kind="end"),) * 2}, "duplicate vertex"),
    ])
    def test_structure_references(self, change: dict, match: str) -> None:
        with pytest.raises(ValidationError, match=match):
            StructureMsg(**{**dict(_structure()), **change})

    def test_route_walk_and_edges_agree(self) -> None:
        with pytest.raises(ValidationError, match="expected 2"):
            RouteMsg(header=_h("map"), plan_id=0, walk=(0, 1, 2), edge_walk=(0,), length_m=1,
                  deadhead_m=0, method="exact")
        with pytest.raises(ValidationError, match="deadhead_m exceeds"):
            RouteMsg(header=_h("map"), plan_id=0, walk=(0, 1), edge_walk=(0,), length_m=1,
                  deadhead_m=2, method="exact")

    def test_trajectory_time_never_decreases(self) -> None:
        s = np.zeros((3, 6))
        s[:, 0] = [0.0, 0.2, 0.1]
        with pytest.raises(ValidationError, match="never decrease"):
            TrajectoryMsg(header=_h("map"), plan_id=0, start_ns=0, samples=s)

    def test_command_expiry(self) -> None:
        with pytest.raises(ValidationError, match="expires_ns is before"):
            VelocityCommandMsg(header=_h("base_link"), v_mps=0, omega_radps=0, expires_ns=5)
        cmd = SAMPLES[7]
        assert cmd.is_fresh(cmd.expires_ns) and not cmd.is_fresh(cmd.expires_ns + 1)

    def test_status_bounds(self) -> None:
        with pytest.raises(ValidationError, match="less than or equal to 1"):
            MissionStatusMsg(header=_h("map"), state="done", progress=1.5)
        assert MissionStatusMsg(header=_h("map"), state="done").state is MissionState.DONE


class TestSteelMapMsg:
    def test_states_round_trip(self) -> None:
        msg = _steel_map()
        states = np.random.default_rng(RNG_SEED).integers(0, 3, (40, 70)).astype(np.uint8)
        np.testing.assert_array_equal(decode(encode(msg), SteelMapMsg).states(), states)

    @pytest.mark.parametrize(("cells", "rows", "match"), [
        (np.frombuffer(b"not zlib", np.uint8), 40, "zlib"),
        (SteelMapMsg.compress(np.zeros((2, 70), np.uint8)), 40, "expected rows x cols"),
        (SteelMapMsg.compress(np.full((40, 70), 3, np.uint8)), 40, "other than 0, 1, 2"),
    ])
    def test_bad_cells(self, cells, rows: int, match: str) -> None:
        with pytest.raises(ValidationError, match=match):
            SteelMapMsg(header=_h("map"), resolution_m=0.02, origin_x_m=0, origin_y_m=0,
                        rows=rows, cols=70, cells_zlib=cells)

    def test_frames(self) -> None:
        with pytest.raises(ValidationError, match="frame_id"):
            RobotPoseMsg(header=_h("camera"), x_m=0, y_m=0, yaw_rad=0)
        with pytest.raises(ValidationError, match="frame_id"):
            SteelMapMsg(**{**dict(_steel_map()), "header": _h("odom")})

    def test_map_from_camera_applies_map_from_odom(self) -> None:
        cloud = _cloud()
        t = Pose2DMsg(x_m=0.5, y_m=-0.2, yaw_rad=0.1)
        p = np.array([[1.0, 2.0, 3.0]])
        want = Transform.from_pose2d(0.5, -0.2, 0.1).apply(cloud.map_from_camera().apply(p))
        np.testing.assert_allclose(cloud.map_from_camera(t).apply(p), want)


class TestBadBytes:
    """Every malformed input raises CodecError, and nothing else, naming the problem."""

    data = encode(_cloud(50))

    @pytest.mark.parametrize("cut", [0, 3, 10, 19, 25, 300, -1, -200])
    def test_truncated(self, cut: int) -> None:
        with pytest.raises(CodecError, match=r"truncated|not a bridgenav frame"):
            decode(self.data[:cut], PointCloudMsg)

    def test_trailing_bytes(self) -> None:
        with pytest.raises(CodecError, match="trailing bytes"):
            decode(self.data + b"\0", PointCloudMsg)

    def test_not_a_frame(self) -> None:
        with pytest.raises(CodecError, match="not a bridgenav frame"):
            decode(b'{"kind": "point_cloud"}', PointCloudMsg)

    def test_corrupt_json_header(self) -> None:
        bad = bytearray(self.data)
        bad[24] ^= 0x20
        with pytest.raises(CodecError, match="checksum"):
            decode(bytes(bad))

    def test_wrong_kind(self) -> None:
        with pytest.raises(CodecError, match="expected 'robot_pose', got 'point_cloud'"):
            decode(self.data, RobotPoseMsg)

    def test_unknown_kind(self) -> None:
        meta, body, buffers, _ = _frame(self.data)
        with pytest.raises(CodecError, match="unknown message kind 'lidar'"):
            decode(_reframe({**meta, "kind": "lidar"}, body, buffers))

    def test_unknown_schema_version(self) -> None:
        meta, body, buffers, _ = _frame(self.data)
        with pytest.raises(CodecError, match="unknown schema version 2 of 'point_cloud'"):
            decode(_reframe({**meta, "version": 2}, body, buffers), PointCloudMsg)
        body2 = body.replace(b'"schema_version":1', b'"schema_version":2')
        with pytest.raises(CodecError, match="schema_version"):
            decode(_reframe(meta, body2, buffers), PointCloudMsg)

    def test_unknown_layout_and_flags(self) -> None:
        meta, body, buffers, _ = _frame(self.data)
        with pytest.raises(CodecError, match="unknown frame layout 9"):
            decode(_reframe(meta, body, buffers, layout=9))
        with pytest.raises(CodecError, match="unsupported frame flags"):
            decode(_reframe(meta, body, buffers, flags=1))

    def test_foreign_schema(self) -> None:
        meta, body, buffers, _ = _frame(self.data)
        with pytest.raises(CodecError, match="unknown schema 'ros2'"):
            decode(_reframe({**meta, "schema": "ros2"}, body, buffers))

    @pytest.mark.parametrize(("descr", "match"), [
        ([["<f4", [50, 3], 0, 599]], "claims 599 bytes"),
        ([[">f4", [50, 3], 0, 600]], "bad descriptor"),
        ([["<c8", [50, 3], 0, 600]], "bad descriptor"),
        ([["<f4", [50, 3], 0]], r"unreadable meta \(arrays.0.3: Field required"),
        ([["<f4", [-50, -3], 0, 600]], r"arrays.0.1.0: Input should be greater than"),
        ([["<f4", [50.0, 3], 0, 600]], r"unreadable meta \(arrays.0.1.0: Input should be a valid"),
        ("nope", r"unreadable meta \(arrays: Input should be a valid array"),
    ])
    def test_bad_array_descriptor(self, descr, match: str) -> None:
        meta, body, buffers, _ = _frame(self.data)
        arrays = meta["arrays"]
        table = descr if isinstance(descr, str) else [descr[0], *arrays[1:]]
        with pytest.raises(CodecError, match=match):
            decode(_reframe({**meta, "arrays": table}, body, buffers))

    def test_array_shape_against_model(self) -> None:
        meta, body, buffers, _ = _frame(self.data)
        arrays = [["<f4", [75, 2], 0, 600], *meta["arrays"][1:]]
        with pytest.raises(CodecError, match=r"points: Value error, expected an array \(N, 3\)"):
            decode(_reframe({**meta, "arrays": arrays}, body, buffers))

    def test_nan_in_buffer(self) -> None:
        path = next(m for m in SAMPLES if isinstance(m, PathMsg))
        meta, body, buffers, _ = _frame(encode(path))
        bad = np.frombuffer(buffers, np.float64).copy()
        bad[7] = np.nan
        with pytest.raises(CodecError, match=r"poses: Value error, array .* holds NaN or Inf"):
            decode(_reframe(meta, body, bad.tobytes()), PathMsg)

    def test_placeholder_out_of_range(self) -> None:
        meta, body, buffers, _ = _frame(self.data)
        with pytest.raises(CodecError, match="refers to no buffer"):
            decode(_reframe(meta, body.replace(b'{"$array":0}', b'{"$array":5}'), buffers))

    def test_not_bytes(self) -> None:
        with pytest.raises(CodecError, match="cannot decode an object of type str"):
            decode("BNAV")  # type: ignore[arg-type]

    def test_encode_non_message(self) -> None:
        with pytest.raises(CodecError, match="cannot encode an object of type Pose2DMsg"):
            encode(Pose2DMsg(x_m=0, y_m=0, yaw_rad=0))  # type: ignore[arg-type]

    def test_peek_kind_of_garbage(self) -> None:
        with pytest.raises(CodecError, match="not a readable"):
            peek_kind(b"xx")

    def test_codec_error_is_a_bridgenav_invalid_input(self) -> None:
        from bridgenav.errors import BridgenavError, InvalidInputError

        assert issubclass(CodecError, InvalidInputError)
        assert issubclass(CodecError, BridgenavError) and issubclass(CodecError, ValueError)


class TestHostileFrames:
    """Frames a correct checksum lets through to the parsers: each is refused, before any
    allocation it would cause, with CodecError naming the problem (issue 11's attacks)."""

    cloud = encode(_cloud(50))
    path = encode(next(m for m in SAMPLES if isinstance(m, PathMsg)))

    def _meta(self, change: dict, data: bytes | None = None) -> bytes:
        meta, body, buffers, _ = _frame(data or self.cloud)
        return _reframe({**meta, **change}, body, buffers)

    @pytest.mark.parametrize("token", [b"Infinity", b"NaN", b"-Infinity", b"1e400", b"1.0"])
    def test_non_integer_version(self, token: bytes) -> None:
        meta, body, buffers, _ = _frame(self.cloud)
        m = json.dumps(meta).encode().replace(b'"version": 1', b'"version": ' + token)
        with pytest.raises(CodecError, match=r"unreadable meta \(version"):
            decode(_raw(m, body, buffers), PointCloudMsg)

    @pytest.mark.parametrize("where", ["meta", "body"])
    def test_deep_nesting(self, where: str) -> None:
        meta, body, buffers, _ = _frame(self.cloud)
        deep = b"[" * 100_000 + b"]" * 100_000
        m = json.dumps(meta).encode()
        if where == "meta":
            m = m.replace(b'"arrays": [', b'"x": ' + deep + b', "arrays": [')
        else:
            body = body.replace(b'"base_z_m":', b'"x":' + deep + b',"base_z_m":')
        with pytest.raises(CodecError, match="recursion limit"):
            decode(_raw(m, body, buffers), PointCloudMsg)

    def test_65_dimensions(self) -> None:
        meta, _, _, _ = _frame(self.cloud)
        arrays = [["<f4", [1] * 65, 0, 4], *meta["arrays"][1:]]
        with pytest.raises(CodecError, match="at most 4 items"):
            decode(self._meta({"arrays": arrays}), PointCloudMsg)

    @pytest.mark.parametrize("shape", [[2**62, 0], [2**63 - 1, 3], [0, 2**62, 2**62]])
    def test_huge_dimension(self, shape: list[int]) -> None:
        meta, _, _, _ = _frame(self.cloud)
        arrays = [["<f4", shape, 0, 0], *meta["arrays"][1:]]
        with pytest.raises(CodecError, match="oversized array 0"):
            decode(self._meta({"arrays": arrays}), PointCloudMsg)

    def test_dimension_beyond_int64(self) -> None:
        meta, _, _, _ = _frame(self.cloud)
        arrays = [["<f4", [2**63, 0], 0, 0], *meta["arrays"][1:]]
        with pytest.raises(CodecError, match="less than or equal to 9223372036854775807"):
            decode(self._meta({"arrays": arrays}), PointCloudMsg)

    def test_element_cap_of_the_kind(self) -> None:
        n = PathMsg.max_array_elements // 3 + 1
        meta, body, _, _ = _frame(self.path)
        frame = _reframe({**meta, "arrays": [["<f8", [n, 3], 0, n * 24]]}, body,
                         bytes(n * 24))
        with pytest.raises(CodecError, match=r"more than the 600000-element cap of PathMsg"):
            decode(frame, PathMsg)

    def test_no_widening(self) -> None:
        meta, body, buffers, _ = _frame(self.path)
        n = len(buffers) // 8
        frame = _reframe({**meta, "arrays": [["|u1", [n // 3, 3], 0, n // 3 * 3]]}, body,
                         bytes(n // 3 * 3))
        with pytest.raises(CodecError, match=r"expected dtype float64 .* got a uint8 buffer"):
            decode(frame, PathMsg)

    def test_no_json_arrays(self) -> None:
        meta, body, _, _ = _frame(self.path)
        body = body.replace(b'{"$array":0}', b"[[0.0,0.0,0.0]]")
        with pytest.raises(CodecError, match="arrays travel as buffers"):
            decode(_reframe({**meta, "arrays": []}, body, b""), PathMsg)

    def test_buffers_referenced_once(self) -> None:
        meta, body, buffers, _ = _frame(self.path)
        nb = len(buffers)
        twice = [meta["arrays"][0], [meta["arrays"][0][0], meta["arrays"][0][1], nb, nb]]
        with pytest.raises(CodecError, match="1 of 2 array buffers are referenced by no field"):
            decode(_reframe({**meta, "arrays": twice}, body, buffers * 2), PathMsg)

    @pytest.mark.parametrize("field", [b'"stamp_ns":', b'"plan_id":'])
    def test_integers_within_int64(self, field: bytes) -> None:
        meta, body, buffers, _ = _frame(self.path)
        i = body.index(field) + len(field)
        j = i + len(body[i:].split(b",")[0])
        body = body[:i] + str(2**63).encode() + body[j:]
        with pytest.raises(CodecError, match="less than or equal to 9223372036854775807"):
            decode(_reframe(meta, body, buffers), PathMsg)

    def test_infinity_in_the_body(self) -> None:
        meta, body, buffers, _ = _frame(self.path)
        body = body.replace(b'"length_m":5.2', b'"length_m":Infinity')
        with pytest.raises(CodecError, match="length_m: Input should be a finite number"):
            decode(_reframe(meta, body, buffers), PathMsg)

    @pytest.mark.parametrize(("rows", "cols", "match"), [
        (1000, 1000, "holds more than cells"),  # a zlib bomb: 1 kB inflating to 10 MB
        (2**31, 2**31, "at most 64000000"),
    ])
    def test_steel_map_is_never_inflated_beyond_its_size(self, rows: int, cols: int,
                                                         match: str) -> None:
        bomb = zlib.compress(bytes(10_000_000), 9)
        assert len(bomb) < 20_000
        frame = encode(SteelMapMsg(header=_h("map"), resolution_m=0.02, origin_x_m=0.0,
                                   origin_y_m=0.0, rows=1, cols=1,
                                   cells_zlib=SteelMapMsg.compress(np.zeros((1, 1), np.uint8))))
        meta, body, _, _ = _frame(frame)
        body = body.replace(b'"rows":1', f'"rows":{rows}'.encode()).replace(
            b'"cols":1', f'"cols":{cols}'.encode())
        frame = _reframe({**meta, "arrays": [["|u1", [len(bomb)], 0, len(bomb)]]}, body, bomb)
        with pytest.raises(CodecError, match=match):
            decode(frame, SteelMapMsg)

    def test_oversized_header(self) -> None:
        head = struct.pack("<4sBBHIII", b"BNAV", 1, 0, 0, 2**31, 0, 0)
        with pytest.raises(CodecError, match="oversized frame header"):
            decode(head + bytes(64))


def _raw(meta: bytes, body: bytes, buffers: bytes) -> bytes:
    """A frame of already-serialised meta and body, lengths and checksum fixed."""
    head = struct.pack("<4sBBHIII", b"BNAV", 1, 0, 0, len(meta), len(body),
                       zlib.crc32(body, zlib.crc32(meta)))
    n = 20 + len(meta) + len(body)
    return head + meta + body + bytes(-(-n // 8) * 8 - n) + buffers


#: JSON fragments an attacker would try, spliced into the meta or the body.
_HOSTILE_TOKENS = (
    b"Infinity", b"-Infinity", b"NaN", b"1e400", b"-1", b"9223372036854775808",
    b"-9223372036854775809", b"1" * 40, b"0.5", b"null", b"true", b"[]", b"{}", b'""',
    b'"\\ud800"', b'{"$array":0}', b'{"$array":-1}', b'{"$array":99}', b"[" * 300,
    b"{\"a\":" * 300, b'"' + b"x" * 3000 + b'"', b"[1,2,3,4,5,6,7,8,9,10]",
    b'["|u1",[1],0,1]', b'["<f8",[1,1,1,1,1],0,8]', b'["<f4",[4611686018427387904,0],0,0]',
)


def _mutate_json(text: bytes, rng: random.Random) -> bytes:
    """One random edit of a JSON text: a token replaced, spliced, cut or duplicated."""
    n = len(text)
    op = rng.randrange(5)
    i = rng.randrange(n + 1)
    if op == 0:  # a number, string or literal replaced by a hostile token
        j = min(n, i + rng.randrange(1, 12))
        return text[:i] + rng.choice(_HOSTILE_TOKENS) + text[j:]
    if op == 1:  # a hostile token inserted
        return text[:i] + rng.choice(_HOSTILE_TOKENS) + text[i:]
    if op == 2:  # a span deleted
        return text[:i] + text[min(n, i + rng.randrange(1, 16)):]
    if op == 3:  # a span duplicated
        j = min(n, i + rng.randrange(1, 24))
        return text[:j] + text[i:j] + text[j:]
    out = bytearray(text)  # bytes flipped
    for _ in range(rng.randrange(1, 4)):
        if out:
            out[rng.randrange(len(out))] ^= rng.randrange(1, 256)
    return bytes(out)


def _mutate_frame(data: bytes, rng: random.Random) -> bytes:
    """A frame with its meta, body or buffers mutated and the checksum (and lengths) fixed,
    so the mutation reaches the parsers instead of stopping at the CRC."""
    meta, body, buffers, _ = _frame(data)
    m = json.dumps(meta, separators=(",", ":")).encode()
    target = rng.randrange(10)
    if target < 4:
        m = _mutate_json(m, rng)
    elif target < 8:
        body = _mutate_json(body, rng)
    elif target == 8:
        cut = rng.randrange(len(buffers) + 1)
        buffers = buffers[:cut] if rng.random() < 0.5 else buffers + bytes(rng.randrange(1, 64))
    else:
        m, body = _mutate_json(m, rng), _mutate_json(body, rng)
    return _raw(m, body, buffers)


class TestFuzz:
    """Seeded mutation fuzzing of every kind: only ever CodecError, or a valid message."""

    #: 20 800 mutated frames over all the samples (every kind), whatever their number
    N_PER_SAMPLE = -(-20_800 // len(SAMPLES))

    @pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: m.kind)
    def test_mutated_frames_only_ever_raise_codec_error(self, msg) -> None:
        rng = random.Random(f"{RNG_SEED}-{msg.kind}-{len(encode(msg))}")
        data = encode(msg)
        reached = 0  # refusals past the checksum: the mutation reached a parser
        decoded = 0
        for _ in range(self.N_PER_SAMPLE):
            frame = _mutate_frame(data, rng)
            try:
                out = decode(frame, type(msg))
            except CodecError as err:
                assert "checksum" not in str(err)
                reached += 1
                continue
            decoded += 1
            assert type(out) is type(msg)
        # Most mutations are refused; some (a duplicated digit, a flipped letter in a
        # message string) still make a valid message - but never one of another kind.
        assert reached > self.N_PER_SAMPLE * 0.5, (reached, decoded)

    def test_every_kind_is_fuzzed(self) -> None:
        assert {m.kind for m in SAMPLES} == set(KINDS)


class TestProperties:
    @settings(max_examples=60, deadline=None)
    @given(n=st.integers(0, 2000), seed=st.integers(0, 2**32 - 1))
    def test_cloud_round_trip_is_exact(self, n: int, seed: int) -> None:
        cloud = _cloud(n, seed)
        back = decode(encode(cloud), PointCloudMsg)
        assert back == cloud
        assert back.points.tobytes() == cloud.points.tobytes()

    @settings(max_examples=200, deadline=None)
    @given(msg=st.sampled_from(SAMPLES), data=st.data())
    def test_damage_only_ever_raises_codec_error(self, msg, data) -> None:
        frame = bytearray(encode(msg))
        action = data.draw(st.sampled_from(["cut", "flip", "insert"]))
        pos = data.draw(st.integers(0, len(frame) - 1))
        if action == "cut":
            frame = frame[:pos]
        elif action == "flip":
            frame[pos] ^= data.draw(st.integers(1, 255))
        else:
            frame[pos:pos] = data.draw(st.binary(min_size=1, max_size=8))
        try:
            out = decode(bytes(frame), type(msg))
        except CodecError:
            return
        assert type(out) is type(msg)  # a flip inside an array buffer still decodes


@pytest.mark.parametrize("module", ["bridgenav.msgs", "bridgenav.msgs.arrays",
                                    "bridgenav.msgs.codec", "bridgenav.msgs.keys"])
def test_docstring_examples(module: str) -> None:
    # msgs/ installs as bridgenav.msgs, outside pytest's doctest paths: run them here.
    result = doctest.testmod(importlib.import_module(module), optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
