"""bridgenav -> Foxglove conversions (bridgenav.msgs.foxglove): every output validates against
its Foxglove schema and carries the values of the message it came from."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _foxglove_schema import SchemaViolation, validate
from test_msgs import SAMPLES, _cloud, _h, _steel_map, _structure

from bridgenav.msgs import (
    ControlProgressMsg,
    ErrorEventMsg,
    LocalizationStatusMsg,
    MissionState,
    MissionStatusMsg,
    PathMsg,
    Pose2DMsg,
    RobotPoseMsg,
    RouteMsg,
    keys,
)
from bridgenav.msgs import foxglove as fx
from bridgenav.transform import Transform, rotation_from_rpy

RID = "ara1"
_KEY_OF_KIND = {kind: f"bridgenav/{RID}/{topic}" for topic, kind in reversed(keys.TOPICS.items())}


def key_of(msg) -> str:
    """The key a sample message is published on (the first topic of its kind)."""
    if msg.kind == "robot_pose" and msg.header.frame_id == "odom":
        return keys.odom(RID)
    if msg.kind == "error_event":
        return keys.events(RID, "perception")
    return _KEY_OF_KIND[msg.kind]


def decoded(out: fx.FoxgloveOut):
    schema = type(out.message).get_schema()
    assert schema.name == out.schema_name
    return validate(schema.name, schema.encoding, schema.data, out.message.encode())


def convert_all(msgs) -> list[fx.FoxgloveOut]:
    conv = fx.FoxgloveConverter(RID)
    return [o for m in msgs for o in conv.convert(key_of(m), m)]


class TestEveryOutputValidates:
    def test_samples(self) -> None:
        outs = convert_all(SAMPLES)
        topics = {o.topic for o in outs}
        conv = fx.FoxgloveConverter(RID)
        assert topics <= set(conv.channels())
        # every kind but the goal has a view (the goal is drawn as the route it gives)
        assert {"/ara1/cloud", "/ara1/pose", "/ara1/odometry", "/ara1/cmd_vel", "/ara1/path",
                "/ara1/trajectory", "/ara1/executed", "/ara1/structure", "/ara1/route",
                "/ara1/view", "/ara1/steel_map", "/ara1/log", "/tf"} == topics
        for o in outs:
            decoded(o)

    def test_the_validator_can_fail(self) -> None:
        out = fx.point_cloud(_cloud(10))
        schema = type(out).get_schema()
        with pytest.raises(SchemaViolation, match=r"parse|length"):
            validate(schema.name, schema.encoding, schema.data, out.encode()[:-3])
        bad = fx.fg.PointCloud(frame_id="map", point_stride=12, data=b"\0" * 13,
                               pose=fx.fg.Pose(orientation=fx.fg.Quaternion(w=1.0)))
        with pytest.raises(SchemaViolation, match="whole number"):
            validate(schema.name, schema.encoding, schema.data, bad.encode())
        q = fx.fg.FrameTransform(parent_frame_id="a", child_frame_id="b",
                                 rotation=fx.fg.Quaternion(w=2.0))
        s = fx.fg.FrameTransform.get_schema()
        with pytest.raises(SchemaViolation, match="norm"):
            validate(s.name, s.encoding, s.data, q.encode())

    def test_other_robots_and_unknown_keys_give_nothing(self) -> None:
        conv = fx.FoxgloveConverter(RID)
        pose = SAMPLES[2]
        assert conv.convert("bridgenav/ara2/state/pose", pose) == []
        assert conv.liveliness("bridgenav/ara2/health/perception", True, 1) == []
        assert conv.liveliness("bridgenav/ara1/state/pose", True, 1) == []


class TestQuaternion:
    @pytest.mark.parametrize("seed", range(20))
    def test_rotates_like_the_matrix(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        r = rotation_from_rpy(*rng.uniform(-math.pi, math.pi, 3))
        if seed == 0:
            r = rotation_from_rpy(0.0, 0.0, math.pi)  # the trace = -1 branch
        q = validate(*_schema(fx.fg.Quaternion), fx.quaternion(r).encode())
        x, y, z, w = q.x, q.y, q.z, q.w
        assert w >= 0
        expected = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])
        np.testing.assert_allclose(expected, r, atol=1e-12)


def _schema(cls) -> tuple[str, str, bytes]:
    s = cls.get_schema()
    return s.name, s.encoding, s.data


class TestConversions:
    def test_point_cloud_carries_the_points_and_the_capture_pose(self) -> None:
        msg = _cloud(500)
        m = validate(*_schema(fx.fg.PointCloud), fx.point_cloud(msg).encode())
        assert m.frame_id == "odom" and m.point_stride == 12
        assert [(f.name, f.offset) for f in m.fields] == [("x", 0), ("y", 4), ("z", 8)]
        pts = np.frombuffer(m.data, dtype="<f4").reshape(-1, 3)
        np.testing.assert_array_equal(pts, msg.points)
        t = msg.map_from_camera()
        np.testing.assert_allclose([m.pose.position.x, m.pose.position.y, m.pose.position.z],
                                   t.translation)
        assert (m.timestamp.seconds * 10**9 + m.timestamp.nanos) == msg.header.stamp_ns

    def test_nan_depth_pixels_are_kept(self) -> None:
        msg = _cloud(50)
        pts = np.array(msg.points)
        pts[3] = np.nan
        msg = msg.model_copy(update={"points": pts})
        m = validate(*_schema(fx.fg.PointCloud), fx.point_cloud(msg).encode())
        assert np.isnan(np.frombuffer(m.data, dtype="<f4").reshape(-1, 3)[3]).all()

    def test_pose_and_odometry(self) -> None:
        pose = RobotPoseMsg(header=_h("map"), x_m=1.5, y_m=-2.0, yaw_rad=2.5, v_mps=0.12,
                            omega_radps=-0.3)
        outs = fx.FoxgloveConverter(RID).convert(keys.pose(RID), pose)
        by_topic = {o.topic: decoded(o) for o in outs if o.topic != "/tf"}
        p = by_topic["/ara1/pose"].pose
        assert (p.position.x, p.position.y) == (1.5, -2.0)
        assert 2 * math.atan2(p.orientation.z, p.orientation.w) == pytest.approx(2.5)
        odo = by_topic["/ara1/odometry"]
        assert odo.linear_velocity.x == pytest.approx(0.12)
        assert odo.angular_velocity.z == pytest.approx(-0.3)
        assert odo.body_frame_id == "base_link"

    def test_frames_without_odometry_on_the_wire(self) -> None:
        pose = RobotPoseMsg(header=_h("map"), x_m=1.0, y_m=2.0, yaw_rad=0.5)
        tfs = [decoded(o) for o in fx.FoxgloveConverter(RID).convert(keys.pose(RID), pose)
               if o.topic == "/tf"]
        chain = {(t.parent_frame_id, t.child_frame_id): t for t in tfs}
        assert set(chain) == {("map", "odom"), ("odom", "base_link")}
        assert chain[("map", "odom")].rotation.w == 1.0
        assert chain[("odom", "base_link")].translation.y == 2.0

    def test_map_to_odom_from_the_latest_odometry_pose(self) -> None:
        conv = fx.FoxgloveConverter(RID)
        odom = RobotPoseMsg(header=_h("odom"), x_m=1.0, y_m=0.0, yaw_rad=0.0)
        (tf,) = conv.convert(keys.odom(RID), odom)
        assert (decoded(tf).parent_frame_id, decoded(tf).child_frame_id) == ("odom", "base_link")
        pose = RobotPoseMsg(header=_h("map"), x_m=3.0, y_m=1.0, yaw_rad=0.0)
        (map_odom,) = [decoded(o) for o in conv.convert(keys.pose(RID), pose) if o.topic == "/tf"]
        assert (map_odom.parent_frame_id, map_odom.child_frame_id) == ("map", "odom")
        assert (map_odom.translation.x, map_odom.translation.y) == (2.0, 1.0)

    def test_camera_frame_from_the_extrinsic(self) -> None:
        msg = _cloud(5)
        (tf,) = [decoded(o) for o in fx.FoxgloveConverter(RID).convert(keys.cloud(RID), msg)
                 if o.topic == "/tf"]
        assert (tf.parent_frame_id, tf.child_frame_id) == ("base_link", "camera")
        assert (tf.translation.x, tf.translation.z) == pytest.approx((0.2, 0.4))

    def test_path_poses(self) -> None:
        poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 1.2], [2.0, 1.0, -3.0]])
        msg = PathMsg(header=_h("map"), plan_id=1, poses=poses, length_m=2.3)
        m = validate(*_schema(fx.fg.PosesInFrame),
                     fx.poses_in_frame(msg.poses, 5, "map").encode())
        assert [(p.position.x, p.position.y) for p in m.poses] == [(0, 0), (1, 0.5), (2, 1)]
        yaws = [2 * math.atan2(p.orientation.z, p.orientation.w) for p in m.poses]
        assert [math.remainder(a - b, math.tau) for a, b in zip(yaws, poses[:, 2], strict=True)] \
            == pytest.approx([0, 0, 0], abs=1e-12)

    def test_structure_scene(self) -> None:
        msg = _structure()
        m = validate(*_schema(fx.fg.SceneUpdate), fx.structure_scene(msg).encode())
        (e,) = m.entities
        assert e.id == "structure" and e.frame_id == "map"
        loops = [ln for ln in e.lines if ln.type == 1]
        assert [len(ln.points) for ln in loops] == [len(c.polygon) for c in msg.clusters]
        (edges,) = [ln for ln in e.lines if ln.type == 2]
        assert len(edges.points) == 2 * len(msg.edges)
        assert len(e.spheres) == len(msg.vertices)
        assert sorted(t.text for t in e.texts) == sorted(str(v.id) for v in msg.vertices)

    def test_frontier_vertices_get_their_own_colour(self) -> None:
        msg = _structure()
        v0 = msg.vertices[0].model_construct(**{**msg.vertices[0].__dict__, "kind": "frontier"})
        frontier = msg.model_construct(**{**msg.__dict__, "vertices": (v0, *msg.vertices[1:])})
        m = validate(*_schema(fx.fg.SceneUpdate), fx.structure_scene(frontier).encode())
        colours = [(s.color.r, s.color.g, s.color.b) for s in m.entities[0].spheres]
        assert colours[0] != colours[1] and "frontier" in m.entities[0].metadata[0].value

    def test_the_bridge_graph_has_its_own_topic_and_carries_routes(self) -> None:
        s = _structure()
        conv = fx.FoxgloveConverter(RID)
        (out,) = conv.convert(keys.bridge(RID), s)
        assert out.topic == "/ara1/bridge" and decoded(out).entities[0].id == "bridge"
        route = RouteMsg(header=_h("map"), plan_id=1, walk=(0, 1), edge_walk=(0,),
                         length_m=2.0, deadhead_m=0.0, method="exact",
                         structure_stamp_ns=s.header.stamp_ns)
        (drawn,) = conv.convert(keys.route(RID), route)
        assert decoded(drawn).entities[0].id == "route"

    def test_route_is_drawn_on_its_structure(self) -> None:
        s = _structure()
        route = RouteMsg(header=_h("map"), plan_id=1, walk=(0, 1, 2), edge_walk=(0, 1),
                         length_m=3.5, deadhead_m=0.0, method="exact",
                         structure_stamp_ns=s.header.stamp_ns)
        conv = fx.FoxgloveConverter(RID)
        conv.convert(keys.structure(RID), s)
        (out,) = conv.convert(keys.route(RID), route)
        (e,) = decoded(out).entities
        assert [(p.x, p.y) for p in e.lines[0].points] == [(0, 0), (2, 0), (2, 1.5)]

    def test_route_without_its_structure_deletes_the_old_drawing(self) -> None:
        route = RouteMsg(header=_h("map"), plan_id=1, walk=(0, 1), edge_walk=(0,),
                         length_m=2.0, deadhead_m=0.0, method="exact", structure_stamp_ns=1)
        m = validate(*_schema(fx.fg.SceneUpdate), fx.route_scene(route, None).encode())
        assert not m.entities and [d.id for d in m.deletions] == ["route"]

    def test_logs_on_change_only(self) -> None:
        conv = fx.FoxgloveConverter(RID)
        st = MissionStatusMsg(header=_h("map"), state=MissionState.EXECUTING, progress=0.2)
        assert len(conv.convert(keys.status(RID), st)) == 1
        assert conv.convert(keys.status(RID), st.model_copy(update={"progress": 0.3})) == []
        failed = st.model_copy(update={"state": MissionState.FAILED, "message": "no path"})
        (out,) = conv.convert(keys.status(RID), failed)
        m = decoded(out)
        assert m.level == fx.fg.LogLevel.Error.value and "no path" in m.message
        prog = ControlProgressMsg(header=_h("map"), plan_id=1, state="tracking", elapsed_s=1,
                                  duration_s=9)
        assert len(conv.convert(keys.progress(RID), prog)) == 1
        assert conv.convert(keys.progress(RID), prog.model_copy(update={"elapsed_s": 2})) == []

    def test_error_events_and_liveliness_are_logged(self) -> None:
        conv = fx.FoxgloveConverter(RID)
        ev = ErrorEventMsg(header=_h("map"), service="perception", input_key="k",
                           error_type="NoPlaneError", message="no plane")
        (out,) = conv.convert(keys.events(RID, "perception"), ev)
        m = decoded(out)
        assert m.name == "perception" and "NoPlaneError" in m.message
        (gone,) = conv.liveliness(keys.health(RID, "perception"), False, 7)
        assert decoded(gone).level == fx.fg.LogLevel.Warning.value

    def test_executed_path_is_decimated_and_throttled(self) -> None:
        conv = fx.FoxgloveConverter(RID)
        sent = []
        for i in range(200):  # 4 s at 50 Hz and 0.1 m/s: 2 mm per pose, one kept in ~5
            pose = RobotPoseMsg(header=_h("map").model_copy(
                update={"stamp_ns": 10**18 + i * 20_000_000}), x_m=0.002 * i, y_m=0.0,
                yaw_rad=0.0)
            sent += [decoded(o) for o in conv.convert(keys.pose(RID), pose)
                     if o.topic == "/ara1/executed"]
        assert len(sent) == 8  # every 0.5 s
        last = np.array([p.position.x for p in sent[-1].poses])
        assert last[0] == 0.0 and 0.35 <= last[-1] < 0.4  # the 8th send, 3.5-4 s in
        steps = np.diff(last)
        assert np.all(steps >= 0.01 - 1e-12) and np.all(steps <= 0.012 + 1e-12)

    def test_steel_map_grid(self) -> None:
        msg = _steel_map()
        m = validate(*_schema(fx.fg.Grid), fx.steel_grid(msg).encode())
        assert m.frame_id == "map" and m.column_count == msg.cols
        assert (m.cell_size.x, m.pose.position.x, m.pose.position.y) == (0.02, -1.0, 0.4)
        assert [(f.name, f.offset, f.type) for f in m.fields] == [("state", 0, 1)]
        cells = np.frombuffer(m.data, dtype=np.uint8).reshape(-1, m.column_count)
        np.testing.assert_array_equal(cells, msg.states())

    def test_view_footprint(self) -> None:
        msg = next(s for s in SAMPLES if s.kind == "point_cloud" and s.view_xy is not None)
        m = validate(*_schema(fx.fg.SceneUpdate), fx.view_scene(msg).encode())
        (line,) = m.entities[0].lines
        assert m.entities[0].frame_id == "odom"
        assert [(p.x, p.y) for p in line.points] == [tuple(xy) for xy in msg.view_xy.tolist()]
        assert (line.pose.position.x, line.pose.position.y) == (msg.robot_pose.x_m,
                                                               msg.robot_pose.y_m)
        no_view = validate(*_schema(fx.fg.SceneUpdate), fx.view_scene(_cloud(3)).encode())
        assert [d.id for d in no_view.deletions] == ["view"]

    def test_localization_gives_map_to_odom(self) -> None:
        conv = fx.FoxgloveConverter(RID)
        loc = LocalizationStatusMsg(header=_h("map"), mode="dead_reckoning",
                                    map_from_odom=Pose2DMsg(x_m=0.5, y_m=-0.25, yaw_rad=0.1))
        outs = {o.topic: decoded(o) for o in conv.convert(keys.localization(RID), loc)}
        tf = outs["/tf"]
        assert (tf.parent_frame_id, tf.child_frame_id) == ("map", "odom")
        assert (tf.translation.x, tf.translation.y) == (0.5, -0.25)
        assert outs["/ara1/log"].level == fx.fg.LogLevel.Warning.value
        assert conv.convert(keys.localization(RID), loc)[1:] == []  # mode unchanged: no log
        odom = RobotPoseMsg(header=_h("odom"), x_m=1.0, y_m=0.0, yaw_rad=0.0)
        conv.convert(keys.odom(RID), odom)
        pose = RobotPoseMsg(header=_h("map"), x_m=1.5, y_m=-0.25, yaw_rad=0.1)
        assert not [o for o in conv.convert(keys.pose(RID), pose) if o.topic == "/tf"]

    def test_truth_pose_is_not_the_robot_pose(self) -> None:
        pose = RobotPoseMsg(header=_h("map"), x_m=1.0, y_m=2.0, yaw_rad=0.5)
        assert fx.FoxgloveConverter(RID).convert(f"bridgenav/{RID}/sim/truth_pose", pose) == []


def test_frame_transform_matches_the_transform() -> None:
    t = Transform(rotation_from_rpy(0.1, 0.2, 0.3), np.array([1.0, 2.0, 3.0]))
    m = validate(*_schema(fx.fg.FrameTransform), fx.frame_transform("p", "c", t, 9).encode())
    assert (m.translation.x, m.translation.y, m.translation.z) == (1.0, 2.0, 3.0)
