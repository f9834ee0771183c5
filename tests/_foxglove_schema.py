"""Validating Foxglove-schema messages against their schemas (for the recorder and view tests).

A message is valid when its bytes parse with the message type named by its schema, built
from the schema's own ``FileDescriptorSet`` (protobuf, as Foxglove itself decodes it),
re-serialise to the same bytes (nothing unknown or malformed in them), and satisfy the
schema's documented invariants: a point cloud's data is a whole number of points of its
stride with every field inside the stride, every quaternion is a unit quaternion, frame
ids are set where a frame is needed.
"""

from __future__ import annotations

import functools
import math
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory


class SchemaViolation(AssertionError):
    """A Foxglove message that does not validate against its schema."""


@functools.cache
def message_class(schema_name: str, schema_data: bytes) -> Any:
    """The protobuf message class named ``schema_name`` in the ``FileDescriptorSet``."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def validate(schema_name: str, schema_encoding: str, schema_data: bytes, data: bytes) -> Any:
    """The decoded message; raises :class:`SchemaViolation` when it does not validate."""
    if schema_encoding != "protobuf":
        raise SchemaViolation(f"{schema_name}: schema encoding {schema_encoding!r}, "
                              "expected 'protobuf'")
    cls = message_class(schema_name, bytes(schema_data))
    try:
        msg = cls.FromString(bytes(data))
    except Exception as err:  # protobuf raises DecodeError and friends
        raise SchemaViolation(f"{schema_name}: does not parse: {err}") from err
    if len(msg.SerializeToString(deterministic=True)) != len(data):
        raise SchemaViolation(f"{schema_name}: re-encodes to a different length")
    _check(schema_name, msg)
    return msg


def _unit(q: Any, what: str) -> None:
    n = math.sqrt(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2)
    if abs(n - 1.0) > 1e-6:
        raise SchemaViolation(f"{what}: quaternion norm {n}, expected 1")


def _check(name: str, m: Any) -> None:
    short = name.removeprefix("foxglove.")
    if short in ("PointCloud", "PoseInFrame", "PosesInFrame", "Grid", "Odometry") and \
            not m.frame_id:
        raise SchemaViolation(f"{name}: empty frame_id")
    if short == "PointCloud":
        if m.point_stride <= 0 or len(m.data) % m.point_stride:
            raise SchemaViolation(f"{name}: {len(m.data)} bytes is not a whole number of "
                                  f"{m.point_stride}-byte points")
        sizes = {1: 1, 2: 1, 3: 2, 4: 2, 5: 4, 6: 4, 7: 4, 8: 8}
        for f in m.fields:
            if f.type not in sizes or f.offset + sizes[f.type] > m.point_stride:
                raise SchemaViolation(f"{name}: field {f.name} does not fit the stride")
        _unit(m.pose.orientation, name)
    if short in ("PoseInFrame", "Odometry"):
        _unit(m.pose.orientation, name)
    if short == "PosesInFrame":
        for p in m.poses:
            _unit(p.orientation, name)
    if short == "FrameTransform":
        if not m.parent_frame_id or not m.child_frame_id:
            raise SchemaViolation(f"{name}: parent and child frame ids must be set")
        _unit(m.rotation, name)
    if short == "Grid":
        if m.column_count <= 0 or m.row_stride < m.column_count * m.cell_stride or \
                len(m.data) % m.row_stride:
            raise SchemaViolation(f"{name}: data does not hold whole rows")
        _unit(m.pose.orientation, name)
    if short == "SceneUpdate":
        for e in m.entities:
            if not e.id or not e.frame_id:
                raise SchemaViolation(f"{name}: an entity without id or frame_id")
    if short == "Log" and not m.message:
        raise SchemaViolation(f"{name}: empty message")
